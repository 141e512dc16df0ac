"""The real-time loop and the safety layer end to end against the emulated drive (virtual bus)."""

import csv
import uuid
from dataclasses import replace
from pathlib import Path

import pandas as pd
import pytest
from hil_helpers import hold_the_gil

from bench.errors import DatabaseError
from bench.sim import master
from bench.sim.kpi import summary_kpis
from bench.sim.scenario import load_scenario
from hil.bus import open_bus
from hil.cia402 import CiA402Drive
from hil.errors import SafetyStop
from hil.rig import load_rig
from hil.run import hil_run, make_controller
from hil.safety import Safety, TorqueLimiter, Watchdog

REPO = Path(__file__).resolve().parents[1]
RIG = load_rig("paper-rig")
RPDO1 = 0x200 + RIG.drive.node_id


def rpdos(recorder):
    """(index in the frame list, controlword, target torque per mille) of every RPDO1 frame."""
    return [(i, int.from_bytes(d[:2], "little"), int.from_bytes(d[2:4], "little", signed=True))
            for i, (cid, d) in enumerate(recorder.frames) if cid == RPDO1]


def syncs_between(recorder, start, stop):
    return sum(1 for cid, _ in recorder.frames[start:stop] if cid == 0x80)


def read_log(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_torque_limiter_never_exceeds_clamp_or_rate():
    limiter = TorqueLimiter(0.8, 20.0)
    dt = 0.01
    requests = [8.0, -8.0, float("nan"), float("inf"), 0.3, -0.05, 1e9, -float("inf")] * 5
    previous = 0.0
    for r in requests:
        out = limiter(r, dt)
        assert abs(out) <= 0.8 and abs(out - previous) <= 20.0 * dt + 1e-12
        previous = out
    assert limiter(float("nan"), dt) == pytest.approx(max(0.0, previous - 0.2))   # NaN pulls toward zero


def test_watchdog_trips_exactly_after_the_configured_missed_cycles():
    wd = Watchdog(3)
    assert [wd.update(g) for g in (False, False, True, False, False, False)] == [False] * 5 + [True]


def test_safety_needs_a_rig_profile_and_a_missing_profile_is_reported():
    with pytest.raises(DatabaseError, match="no-such-rig.*does not exist"):
        load_rig("no-such-rig")
    with pytest.raises(DatabaseError, match="rig profile"):
        Safety(drive=None, rig=None)


def test_refuses_to_start_when_drive_not_enabled(recorded_bus):
    cfg, _ = recorded_bus
    master = CiA402Drive(open_bus(cfg), RIG)      # never enabled: no status yet
    try:
        with pytest.raises(SafetyStop, match="refusing to start: drive is in UNKNOWN"):
            Safety(master, RIG).check_ready()
    finally:
        master.close()


@pytest.mark.realtime
def test_ten_times_rated_torque_from_the_real_controller_never_reaches_the_bus(recorded_bus, tmp_path):
    cfg, recorder = recorded_bus
    # the scenario's controller with a bug that multiplies its request by 10; step at 0.05 s so it pushes
    # at once (0.25 s: at full torque the free rig passes its 60 rad/s speed limit after about 0.35 s)
    scenario = load_scenario("paper-hil")
    scenario = scenario.replace(setpoint=(replace(scenario.setpoint[0], time=0.05),))
    controller = make_controller(scenario, RIG)
    controller.request_gain = 10.0
    summary = hil_run(scenario=scenario, bus=cfg, duration_s=0.25, out_dir=tmp_path / "run", plant="fmu",
                      controller=controller, make_plots=False)
    log = read_log(summary["setup"]["log"])
    assert max(float(r["T_request"]) for r in log if r["T_request"]) >= 5 * RIG.rated_torque_Nm   # it did ask
    limit = round(1000 * RIG.max_torque_Nm / RIG.rated_torque_Nm)
    commands = [tq for _, _, tq in rpdos(recorder)]
    assert max(commands) == limit                # the clamp was reached ...
    assert max(abs(c) for c in commands) <= limit  # ... and never passed
    assert max(float(r["torque"]) for r in log if r["torque"]) <= RIG.max_torque_Nm + 1e-3
    assert summary["setup"]["stop"] is None and summary["setup"]["final"]["reason"] == "end of run"


@pytest.mark.realtime
def test_cut_feedback_trips_watchdog_and_commands_zero_torque_within_the_cycles(recorded_bus, tmp_path):
    cfg, recorder = recorded_bus
    cycles = 4
    state = {}

    def controller(t, fb):
        if t >= 0.3 and "cut" not in state:
            state["cut"] = True
            state["emulated"].cut_feedback()
        return 0.05

    summary = hil_run(bus=cfg, duration_s=2.0, out_dir=tmp_path, plant="fmu", controller=controller,
                      watchdog_cycles=cycles, on_ready=lambda d, e: state.update(emulated=e))
    assert summary["setup"]["stop"]["reason"] == "watchdog"
    assert summary["timing"]["missed_feedback"] == cycles
    # where the cut shows on the bus: the first SYNC of the run not answered by a TPDO1
    frames = recorder.frames
    sync_at = [i for i, (cid, _) in enumerate(frames) if cid == 0x80]
    cut_at = next(a for a, b in zip(sync_at, sync_at[1:])
                  if a > rpdos(recorder)[0][0] and not any(cid == 0x181 for cid, _ in frames[a:b]))
    after = [(i, cw, tq) for i, cw, tq in rpdos(recorder) if i > cut_at]
    first_zero = next(i for i, cw, tq in after if tq == 0)
    assert syncs_between(recorder, cut_at, first_zero) <= cycles + 1
    assert all(tq == 0 for i, cw, tq in after if i >= first_zero)      # and it stays zero
    assert any(cw == 0x0002 for i, cw, tq in after)                       # quick stop was commanded
    log = read_log(summary["setup"]["log"])
    assert sum(r["feedback"] == "0" for r in log) == cycles
    assert log[-2]["event"].startswith("trip: watchdog") and log[-1]["event"].startswith("stop: watchdog")


@pytest.mark.realtime
def test_drive_fault_ends_in_quick_stop_with_log_intact(recorded_bus, tmp_path):
    cfg, recorder = recorded_bus
    state = {}

    def controller(t, fb):
        if t >= 0.3 and "faulted" not in state:
            state["faulted"] = t
            state["emulated"].inject_fault("test over-temperature", code=0x4310)
        return 0.05

    def on_ready(drive, emulated):
        state.update(emulated=emulated)
        drive.node.sdo[0x605E].raw = 0      # fault reaction "disable drive function": torque off at once

    summary = hil_run(bus=cfg, duration_s=2.0, out_dir=tmp_path, plant="fmu", controller=controller,
                      on_ready=on_ready)
    assert summary["setup"]["stop"]["reason"] in ("drive fault", "drive state")
    assert "FAULT" in summary["setup"]["stop"]["detail"] or "0x4310" in summary["setup"]["stop"]["detail"]
    assert state["emulated"].torque_ref == 0.0 and state["emulated"].state == "FAULT"
    log = read_log(summary["setup"]["log"])
    cycles = [int(r["cycle"]) for r in log[:-1]]
    assert cycles == list(range(len(cycles))) and summary["timing"]["cycles"] == len(cycles)
    assert float(log[-2]["t_s"]) >= 0.3 and log[-1]["event"].startswith("stop: drive")


@pytest.mark.realtime
def test_ctrl_c_ends_in_quick_stop_then_disable_with_log_intact(recorded_bus, tmp_path):
    cfg, recorder = recorded_bus

    def controller(t, fb):
        if t >= 0.3:
            raise KeyboardInterrupt
        return 0.05

    summary = hil_run(bus=cfg, duration_s=2.0, out_dir=tmp_path, plant="fmu", controller=controller)
    assert summary["setup"]["interrupted"] and summary["setup"]["stop"]["reason"] == "interrupted"
    controlwords = [cw for _, cw, _ in rpdos(recorder)]
    last_enabled = max(i for i, cw in enumerate(controlwords) if cw == 0x000F)
    after = controlwords[last_enabled + 1:]
    assert after and after[0] == 0x0002 and 0x0000 in after      # quick stop first, then disable voltage
    assert set(after) == {0x0002, 0x0000} and after.index(0x0000) > after.count(0x0002) - 1
    stop = summary["setup"]["stop"]
    assert stop["drive_state_after_quick_stop"] == "QUICK STOP ACTIVE"      # the state once the quick stop returned
    assert stop["drive_state_after"] == "SWITCH ON DISABLED"               # and after the disable
    log = read_log(summary["setup"]["log"])
    assert log[-1]["event"] == "stop: interrupted: Ctrl-C / SIGTERM"
    assert len(log) - 1 == summary["timing"]["cycles"] == 30   # cycles 0..29, t < 0.3 s


@pytest.mark.realtime
def test_a_monitor_that_reports_its_work_done_ends_the_run_normally_before_the_duration(recorded_bus, tmp_path):
    # a campaign's programme: run_complete() ends the loop the normal way, not as an interruption
    cfg, recorder = recorded_bus
    seen = []

    class Done:
        def publish(self, record):
            seen.append(record["cycle"])

        def stop_requested(self):
            return None

        def run_complete(self):
            return "programme complete" if len(seen) >= 25 else None

        def finish(self, report):
            seen.append(report)

    summary = hil_run(bus=cfg, duration_s=2.0, out_dir=tmp_path, plant="fmu", controller=lambda t, fb: 0.05,
                      monitor=Done(), make_plots=False)
    assert not summary["setup"]["interrupted"] and summary["setup"]["stop"] is None
    assert summary["timing"]["cycles"] == 25 and seen[:25] == list(range(25))
    assert seen[-1]["reason"] == "end of run" and seen[-1]["detail"] == "programme complete"
    log = read_log(summary["setup"]["log"])
    assert log[-1]["event"] == "stop: end of run: programme complete" and len(log) - 1 == 25
    controlwords = [cw for _, cw, _ in rpdos(recorder)]
    assert controlwords[-1] == 0x0000                             # and the drive was still disabled


def test_paper_hil_run_tracks_the_setpoint_and_identifies_every_rock(tmp_path):
    """The time-scaled paper scenario (16 s) on the emulated drive, on quantised measured signals only.

    On the free-running virtual clock (the checks are of control and identification, not of timing): the
    same frames, plant and files as on the rig's period, with every cycle run. The wall-clock loop over
    CAN is ``test_hil_crossprocess``'s and ``test_examples``' HIL run."""
    scenario = load_scenario("paper-hil")
    summary = hil_run(scenario=scenario, out_dir=tmp_path / "run", plant="fmu", virtual_clock=True,
                      bus={"interface": "virtual", "channel": f"t-{uuid.uuid4().hex}"})
    assert summary["setup"]["stop"] is None and summary["setup"]["delay_predictor"]
    assert summary["setup"]["clock"] == "free-running virtual"
    tm = summary["timing"]
    assert tm["cycles"] == 1600 and tm["skipped_cycles"] == 0      # a virtual deadline is never missed
    # a guard against a loop that loses its feedback systematically (a wrong COB-ID misses every cycle): a
    # sample is awaited up to the drive's own timeout, which a host stall can still exceed now and then
    assert tm["missed_feedback"] <= 0.05 * tm["cycles"]
    assert tm["feedback_latency_s"]["p50"] < RIG.period_s           # median only: these hosts are noisy
    k = summary["kpis"]
    assert k["median_abs_speed_error_rad_s"] < 0.05                  # 30 rad/s setpoint, from 2 s on
    assert k["layers_identified"] == k["layers"] == 3
    assert [c["to"] for c in k["layer_changes"]] == ["granite", "sandstone", "marble"]
    # generous (offline it is 0.2 s with the steady-load gate), plus a period per cycle without a sample:
    # a step the observer did not take (on the virtual clock no deadline is skipped)
    assert k["max_identification_delay"] < 0.5 + tm["missed_feedback"] * RIG.period_s
    frame = pd.read_parquet(tmp_path / "run" / "results.parquet")
    contact = frame["rock_true"].astype(str) != "none"
    agree = (frame["rock_identified"].astype(str) == frame["rock_true"].astype(str))[contact]
    # the steady-load gate of the tracker costs about 0.2 s per layer change (3 in 12 s of contact)
    assert agree.mean() > 0.9
    assert frame["T_command"].abs().max() <= RIG.max_torque_Nm + 1e-12
    # against the offline master on the same scenario (simulation scale, no command delay)
    offline = summary_kpis(master.run(scenario, progress=False).frame, scenario)
    for hil_change, off_change in zip(k["layer_changes"], offline["layer_changes"]):
        assert hil_change["speed_dip"] < 2 * off_change["speed_dip"] + 0.05
    assert set(summary["files"]) >= {"cycles.csv", "results.parquet", "summary.json", "fig7_speed_response.png",
                                     "fig9_feedback_vector.png"}
    assert all((tmp_path / "run" / f).is_file() for f in summary["files"])


def test_drillbench_hil_on_the_virtual_clock_runs_every_cycle_and_repeats_itself(tmp_path):
    # the command line's --virtual-clock: no deadline to miss, so every cycle of the programme runs, and the
    # run is a function of its inputs alone: a second run gives the same command in every cycle
    import json

    from bench.cli import main as cli_main

    frames, missed = [], []
    for name in ("a", "b"):
        out = tmp_path / name
        code = cli_main(["hil", "--virtual-clock", "--duration", "1.5", "--plant", "rigid", "--rocks", "0.5:granite",
                         "--no-plots", "--out", str(out)])
        assert code == 0
        summary = json.loads((out / "summary.json").read_text())
        assert summary["setup"]["clock"] == "free-running virtual"
        assert summary["timing"]["cycles"] == 150 and summary["timing"]["skipped_cycles"] == 0
        missed.append(summary["timing"]["missed_feedback"])
        frames.append(pd.read_parquet(out / "results.parquet"))
    assert len(frames[0]) == 150
    # a sample is awaited up to the drive's own timeout (wall time): a host stall beyond it is the one
    # thing that makes two runs differ, and then the comparison has nothing to say
    if missed == [0, 0]:
        pd.testing.assert_frame_equal(frames[0][["omega_1", "T_command"]], frames[1][["omega_1", "T_command"]])


def test_a_stall_of_the_process_after_the_enable_does_not_stop_the_run_and_is_recorded(tmp_path):
    # master and emulated drive share this process: a stall of it (as a full collection holding the GIL)
    # takes the master's heartbeat and SYNC, and the drive's supervisor, with it. Longer than the drive's
    # heartbeat consumer and SYNC timeout (250 ms, EDS defaults): the drive rides out its own stall (no
    # EMCY 0x8130 / SYNC lost), and the run's record says how long the emulator stood. The drive's own
    # heartbeat every 20 ms here keeps the master's watch of it (350 ms) clear of the stall.
    text = (REPO / "data/rigs/paper-rig.toml").read_text()
    assert "\nheartbeat_ms = 100 " in text
    rig = tmp_path / "rig-20ms.toml"
    rig.write_text(text.replace("\nheartbeat_ms = 100 ", "\nheartbeat_ms = 20 "))
    stall_s = 0.28
    summary = hil_run(rig=rig, duration_s=1.0, out_dir=tmp_path / "run", plant="rigid", virtual_clock=True,
                      bus={"interface": "virtual", "channel": f"t-{uuid.uuid4().hex}"}, make_plots=False,
                      on_ready=lambda drive, emulated: hold_the_gil(stall_s))
    assert summary["status"] == "ok" and summary["setup"]["stop"] is None, summary["error"]
    stalls = summary["setup"]["emulator_stalls"]
    assert stalls["count"] >= 1 and stall_s - 0.05 < stalls["longest_s"] <= stalls["total_s"]
