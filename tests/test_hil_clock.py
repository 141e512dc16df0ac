"""The HIL loop on a free-running virtual clock (hil.clock): cycles back to back, never a sleep, the same
cycle sequence (SYNC, sample, command) as on the wall clock, against a SYNC-clocked drive; and the
emulated drives' record of their own stalls (hil.clock.EmulatorStalls)."""

import csv

import pytest

from hil import realtime
from hil.clock import EmulatorStalls, FreeRunningClock
from hil.drive import Feedback
from hil.realtime import run_loop
from hil.rig import load_rig
from hil.safety import Safety

RIG = load_rig("paper-rig")
J = 0.005                # kg m^2, the fake drive's rigid inertia (about the paper rig's)
H = RIG.period_s


class SyncClockedDrive:
    """A duck-typed hil.drive.Drive whose plant (a rigid inertia, no friction) steps one rig period per
    SYNC with the torque commanded before that SYNC; the sample answers the SYNC at once."""

    max_torque_Nm = RIG.max_torque_Nm
    clocks_loop = False          # the master's deadlines start each cycle
    fault = None
    bus_error = None

    def __init__(self):
        self.state, self.omega, self.torque, self.syncs, self.events = "OPERATION ENABLED", 0.0, 0.0, 0, []

    @property
    def operating(self):
        return self.state == "OPERATION ENABLED"

    def start_cycle(self):
        self.syncs += 1
        self.omega += H * self.torque / J
        self.events.append("sync")
        return 123.0                 # a wall-clock stamp the virtual clock must not use

    def read_feedback(self, timeout_s):
        return Feedback(omega_1=self.omega, torque=self.torque, current=0.0, status=0x27,
                        state=self.state, operating=self.state == "OPERATION ENABLED", timestamp=123.0, cycle=self.syncs)

    def set_torque(self, torque_Nm):
        self.torque = torque_Nm
        self.events.append("command")

    def quick_stop(self):
        self.torque, self.state = 0.0, "QUICK STOP ACTIVE"

    def disable(self):
        self.state = "SWITCH ON DISABLED"


def test_free_running_clock_jumps_to_each_deadline_and_never_back():
    clock = FreeRunningClock()
    assert clock.now() == 0.0
    clock.sleep_until(0.25)
    assert clock.now() == 0.25 and clock.stamp(99.0) == 0.25
    clock.sleep_until(0.1)                       # a deadline already past: no change
    assert clock.now() == 0.25


def test_the_loop_on_the_virtual_clock_never_sleeps_and_runs_the_same_cycles(tmp_path, monkeypatch):
    def no_sleep(_):
        raise AssertionError("the free-running loop slept")

    monkeypatch.setattr(realtime.time, "sleep", no_sleep)
    drive, clock = SyncClockedDrive(), FreeRunningClock()
    omega_ref, k_p = 2.0, 0.05                   # P speed loop [rad/s], [Nm per rad/s]: time constant 0.1 s
    result = run_loop(drive, lambda t, fb: k_p * (omega_ref - fb.omega_1), Safety(drive, RIG), period_s=H,
                      duration_s=1.0, log_path=tmp_path / "cycles.csv", clock=clock)
    assert result.stop is None and not result.interrupted
    assert result.cycles == drive.syncs == 100 and result.skipped_cycles == result.missed_feedback == 0
    assert clock.now() == pytest.approx(100 * H)          # cycle 99's deadline: t0 = one period in
    assert drive.events[:6] == ["sync", "command"] * 3    # one SYNC, one command per cycle, in that order
    assert result.timing()["cycle_lateness_s"]["max"] == 0.0    # stamped on the virtual clock
    # the recorded speeds are the SYNC-clocked recursion with the (rate-limited) commands the loop sent
    with open(tmp_path / "cycles.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["t_s"]]
    assert [float(r["t_s"]) for r in rows] == pytest.approx([k * H for k in range(100)])
    omega = 0.0
    for r in rows:
        assert float(r["omega_1"]) == pytest.approx(omega, rel=1e-5, abs=1e-9)
        omega += H * float(r["T_command"]) / J
    assert abs(omega - omega_ref) < 0.1 * omega_ref          # and the loop did its work


def test_emulator_stalls_count_only_the_lateness_beyond_the_period_and_the_jitter():
    stalls = EmulatorStalls(threshold_s=0.025)
    period = 0.01
    passes = [0.0, 0.010, 0.031, 0.041, 0.441, 0.451, 0.4635]   # jitter 11 ms, a 390 ms stall, 2.5 ms late
    ended = [stalls.passed(t, period) for t in passes]
    assert ended == pytest.approx([0.0, 0.0, 0.0, 0.0, 0.39, 0.0, 0.0])
    assert stalls.as_dict() == {"count": 1, "longest_s": pytest.approx(0.39), "total_s": pytest.approx(0.39)}
    # a time-compressed tick (2.5 ms): the same gap is judged against that tick's period
    compressed = EmulatorStalls(threshold_s=0.025)
    assert [compressed.passed(t, 0.0025) for t in (1.0, 1.03)] == pytest.approx([0.0, 0.0275])
    # a last-seen time moves on by the stall, never past the present; nothing seen stays nothing
    assert EmulatorStalls.moved_on(10.0, 0.39, 10.5) == pytest.approx(10.39)
    assert EmulatorStalls.moved_on(10.4, 0.39, 10.5) == 10.5
    assert EmulatorStalls.moved_on(None, 0.39, 10.5) is None
