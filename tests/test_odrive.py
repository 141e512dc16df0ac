"""Conformance of the emulated ODrive and the CAN Simple master with ODrive's documented protocol.

Raw frames are built and decoded here with ``struct`` from the documentation's layout (id = node_id << 5
| cmd_id, little endian, float32 positions in turns and speeds in turns/s), not with hil.odrive's own
codec, so a wrong id or layout in the module fails these tests.
"""

import math
import struct
import threading
import time

import can
import pytest
from hil_helpers import hold_the_gil

from bench.model.rocks import NO_CONTACT
from hil.bus import open_bus
from hil.drive import drive_class, open_drive
from hil.emulated_odrive import EmulatedODrive
from hil.emulator_plant import RigidPlant
from hil.errors import DriveError
from hil.rig import load_rig

RIG = load_rig("paper-rig-odrive")
NODE = RIG.drive.node_id
K_T = RIG.torque_constant_Nm_per_A
J = RIG.plant.J_M + RIG.plant.J_L
H = RIG.period_s
# the documented command ids
HEARTBEAT, ESTOP, GET_ERROR, RX_SDO, TX_SDO, SET_AXIS_STATE = 0x01, 0x02, 0x03, 0x04, 0x05, 0x07
GET_ENCODER, SET_MODE, SET_TORQUE, SET_LIMITS, GET_IQ, CLEAR_ERRORS = 0x09, 0x0B, 0x0E, 0x0F, 0x14, 0x18
IDLE, CLOSED_LOOP = 1, 8
WATCHDOG_TIMER_EXPIRED, ESTOP_REQUESTED, VELOCITY_LIMIT_VIOLATION = 0x1000000, 0x2000000, 0x8000


class Raw:
    """A raw CAN Simple peer on the bus: sends commands, collects every frame of the node."""

    def __init__(self, bus):
        self.bus = bus
        self.frames = []
        self.notifier = can.Notifier(bus, [self._on], timeout=0.05)

    def _on(self, msg):
        if msg.arbitration_id >> 5 == NODE and not msg.is_remote_frame:
            self.frames.append((time.monotonic(), msg.arbitration_id & 0x1F, bytes(msg.data)))

    def send(self, cmd, data=b"", rtr=False):
        self.bus.send(can.Message(arbitration_id=(NODE << 5) | cmd, data=data, is_extended_id=False,
                                  is_remote_frame=rtr, dlc=8 if rtr else len(data)))

    def last(self, cmd, after=0.0, timeout=1.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            found = [f for f in self.frames if f[1] == cmd and f[0] > after]
            if found:
                return found[-1][2]
            time.sleep(0.005)
        return None

    def heartbeat(self, after=None, timeout=1.0):
        data = self.last(HEARTBEAT, time.monotonic() if after is None else after, timeout)
        assert data is not None, "no heartbeat"
        error, state, result, done = struct.unpack("<IBBB", data[:7])
        return error, state

    def close(self):
        self.notifier.stop()
        self.bus.shutdown()


@pytest.fixture
def odrive():
    drive = EmulatedODrive(open_bus("virtual"), RIG, plant=RigidPlant(RIG.plant, NO_CONTACT)).start()
    raw = Raw(open_bus("virtual"))
    yield drive, raw
    raw.close()
    drive.close()


def closed_loop(raw):
    raw.send(SET_MODE, struct.pack("<II", 1, 1))            # TORQUE_CONTROL, PASSTHROUGH
    raw.send(SET_AXIS_STATE, struct.pack("<I", CLOSED_LOOP))
    error, state = raw.heartbeat(timeout=0.5)
    assert (error, state) == (0, CLOSED_LOOP)


def test_ids_payloads_and_units_of_the_cyclic_messages(odrive):
    drive, raw = odrive
    closed_loop(raw)
    t0 = time.monotonic()
    torque = 0.2
    while time.monotonic() - t0 < 0.4:                      # constant torque, fed every period
        raw.send(SET_TORQUE, struct.pack("<f", torque))
        time.sleep(H)
    with drive._lock:                       # the drive ticks no more: its last frames are of this state
        omega_1, phi_1 = drive.omega_1, drive.phi_1
        time.sleep(0.05)                    # for the peer to receive them
        pos_turn, vel_turn_s = struct.unpack("<ff", raw.last(GET_ENCODER, after=0.0))
        iq_set, iq_meas = struct.unpack("<ff", raw.last(GET_IQ, after=0.0))
    # units: turns and turns/s on the wire, the plant's rad and rad/s behind them
    assert vel_turn_s * 2 * math.pi == pytest.approx(omega_1, rel=1e-6)
    assert pos_turn * 2 * math.pi == pytest.approx(phi_1, rel=1e-6)
    # the current is the torque over k_t: set point exactly, measured after the converter lag
    assert iq_set == pytest.approx(torque / K_T, rel=1e-6)
    assert iq_meas == pytest.approx(torque / K_T, rel=0.02)
    # no friction: the speed grows as T / J (the lag tau_pc delays it by about tau_pc)
    elapsed = drive.ticks * H                                 # plant time runs by ticks
    assert drive.omega_1 > 0 and drive.omega_1 < torque / J * elapsed
    # the frame ids are node_id << 5 | cmd_id and every frame is an 11-bit data frame of 8 bytes
    cmds = {cmd for _, cmd, data in raw.frames}
    assert {HEARTBEAT, GET_ENCODER, GET_IQ} <= cmds
    assert all(len(data) == 8 for _, cmd, data in raw.frames if cmd in (GET_ENCODER, GET_IQ, HEARTBEAT))


@pytest.mark.realtime
def test_cyclic_rates_follow_the_configuration(odrive):
    drive, raw = odrive
    time.sleep(1.0)
    t = [f[0] for f in raw.frames if f[1] == GET_ENCODER]
    beats = [f[0] for f in raw.frames if f[1] == HEARTBEAT]
    span = t[-1] - t[0]
    # medians and counts only (shared machine, docs/hil.md)
    spacing = sorted(b - a for a, b in zip(t, t[1:]))[len(t) // 2]
    assert spacing == pytest.approx(RIG.drive.encoder_rate_ms / 1000, rel=0.3)
    assert len(t) >= 0.6 * span / (RIG.drive.encoder_rate_ms / 1000)
    assert 0.5 * span / (RIG.drive.heartbeat_rate_ms / 1000) <= len(beats) <= 1.5 * span / (
        RIG.drive.heartbeat_rate_ms / 1000) + 1


def test_state_transitions_and_the_torque_clamp(odrive):
    drive, raw = odrive
    assert raw.heartbeat()[1] == IDLE                         # power-on state
    raw.send(SET_TORQUE, struct.pack("<f", 0.5))
    time.sleep(3 * H)
    assert drive.torque_ref == 0.0                            # IDLE: input ignored
    closed_loop(raw)
    for _ in range(10):
        raw.send(SET_TORQUE, struct.pack("<f", 50.0))        # far above the current limit
        time.sleep(H)
    _, iq_meas = struct.unpack("<ff", raw.last(GET_IQ, time.monotonic()))
    assert abs(drive.torque_ref) == pytest.approx(RIG.current_limit_A * K_T)
    assert iq_meas <= RIG.current_limit_A * (1 + 1e-6)
    # Set_Limits lowers the current limit (never above the hardware's)
    raw.send(SET_LIMITS, struct.pack("<ff", 10.0, 2.0))
    raw.send(SET_TORQUE, struct.pack("<f", 50.0))
    time.sleep(3 * H)
    assert drive.torque_ref == pytest.approx(2.0 * K_T)
    raw.send(SET_AXIS_STATE, struct.pack("<I", IDLE))
    assert raw.heartbeat(timeout=0.5)[1] == IDLE
    assert drive.torque_ref == 0.0


def test_estop_get_error_and_clear_errors(odrive):
    drive, raw = odrive
    closed_loop(raw)
    raw.send(ESTOP)
    error, state = raw.heartbeat(timeout=0.5)
    assert state == IDLE and error & ESTOP_REQUESTED
    t = time.monotonic()
    raw.send(GET_ERROR, rtr=True)
    active, disarm = struct.unpack("<II", raw.last(GET_ERROR, t))
    assert active & ESTOP_REQUESTED and disarm == ESTOP_REQUESTED
    raw.send(SET_AXIS_STATE, struct.pack("<I", CLOSED_LOOP))   # refused while the error is active
    assert raw.heartbeat(timeout=0.5) == (ESTOP_REQUESTED, IDLE)
    raw.send(CLEAR_ERRORS, bytes([0]))
    assert raw.heartbeat(timeout=0.5) == (0, IDLE)
    closed_loop(raw)


def test_an_injected_fault_stays_until_its_cause_is_gone(odrive):
    drive, raw = odrive
    closed_loop(raw)
    drive.inject_fault()
    error, state = raw.heartbeat(timeout=0.5)
    assert state == IDLE and error
    raw.send(CLEAR_ERRORS, bytes([0]))
    assert raw.heartbeat(timeout=0.5)[0] == error           # cause present: not cleared
    drive.clear_fault_cause()
    raw.send(CLEAR_ERRORS, bytes([0]))
    assert raw.heartbeat(timeout=0.5) == (0, IDLE)


def test_velocity_limit_violation_disarms(odrive):
    drive, raw = odrive
    closed_loop(raw)
    raw.send(SET_LIMITS, struct.pack("<ff", 0.5, RIG.current_limit_A))   # 0.5 turn/s = 3.14 rad/s
    for _ in range(100):
        raw.send(SET_TORQUE, struct.pack("<f", 0.3))
        time.sleep(H)
        if drive.axis_state == IDLE:
            break
    error, state = raw.heartbeat(timeout=0.5)
    assert state == IDLE and error & VELOCITY_LIMIT_VIOLATION
    # it disarmed only beyond the tolerance: vel_limit_tolerance * 3.14 rad/s
    assert drive.omega_1 > RIG.drive.vel_limit_tolerance * 0.5 * 2 * math.pi * 0.95


@pytest.mark.realtime
def test_watchdog_idles_the_motor_of_a_lost_master(odrive):
    drive, raw = odrive
    closed_loop(raw)
    for _ in range(20):
        time.sleep(H)
        raw.send(SET_TORQUE, struct.pack("<f", 0.1))
    lost_at = time.monotonic()                               # the master goes silent
    timeout = RIG.drive.watchdog_timeout_s
    time.sleep(0.5 * timeout)
    assert drive.axis_state == CLOSED_LOOP                   # not before the timeout
    while drive.axis_state == CLOSED_LOOP and time.monotonic() - lost_at < 3 * timeout:
        time.sleep(0.005)
    idle_after = time.monotonic() - lost_at
    assert drive.axis_state == IDLE and drive.torque_ref == 0.0
    assert timeout <= idle_after < timeout + 0.2              # tick granularity plus host pauses
    error, state = raw.heartbeat(timeout=0.5)
    assert state == IDLE and error & WATCHDOG_TIMER_EXPIRED



@pytest.mark.realtime
def test_under_time_compression_the_watchdog_keeps_its_wall_clock_timeout(odrive):
    # a time-compressed drive (the campaign's) ticks 4 times faster, but its watchdog is wall-clock, as the
    # real ODrive's: a silent master still idles the motor, after watchdog_timeout_s of wall time and not
    # before (divided by the compression it faulted compressed campaigns on a host stall: docs/hil.md)
    drive, raw = odrive
    compression = 4.0
    drive.time_compression = compression
    closed_loop(raw)
    for _ in range(20):
        time.sleep(H / compression)
        raw.send(SET_TORQUE, struct.pack("<f", 0.05))
    lost_at, ticks0 = time.monotonic(), drive.ticks
    timeout = RIG.drive.watchdog_timeout_s
    time.sleep(0.6 * timeout)                                # beyond the compressed timeout (timeout / 4)
    assert drive.axis_state == CLOSED_LOOP
    while drive.axis_state == CLOSED_LOOP and time.monotonic() - lost_at < 3 * timeout:
        time.sleep(0.002)
    idle_after = time.monotonic() - lost_at
    assert drive.axis_state == IDLE and drive.torque_ref == 0.0
    assert timeout <= idle_after < timeout + 0.2              # tick granularity plus host pauses
    assert drive.ticks - ticks0 > 1.5 * timeout / H           # the drive did run compressed meanwhile
    error, state = raw.heartbeat(timeout=0.5)
    assert state == IDLE and error & WATCHDOG_TIMER_EXPIRED


def test_a_stall_of_the_process_does_not_expire_the_watchdog(odrive):
    # master and emulated drive in one process: a stall of it (a garbage collection holding the GIL) stops
    # the master's commands and the drive's tick alike; the drive judges the master over its own running
    # time (the lost-master tests above: a master silent while the drive runs still idles the motor)
    drive, raw = odrive
    closed_loop(raw)
    for _ in range(10):                      # the drive has taken the last command before the stall
        raw.send(SET_TORQUE, struct.pack("<f", 0.05))
        time.sleep(H)
    stall_s = RIG.drive.watchdog_timeout_s + 0.15
    hold_the_gil(stall_s)
    for _ in range(10):                      # the drive's next tick comes first, then the commands again
        time.sleep(H)
        raw.send(SET_TORQUE, struct.pack("<f", 0.05))
    assert drive.stalls.count >= 1 and drive.stalls.longest_s > stall_s - 0.05, drive.stalls.as_dict()
    assert drive.axis_state == CLOSED_LOOP
    assert raw.heartbeat(timeout=0.5) == (0, CLOSED_LOOP)


def test_sample_lift_by_rx_sdo(odrive):
    drive, raw = odrive
    seen = []
    drive.on_sample_engaged(seen.append)
    endpoint = RIG.drive.sample_lift_endpoint
    t = time.monotonic()
    raw.send(RX_SDO, struct.pack("<BHxI", 1, endpoint, 0))
    reply = raw.last(TX_SDO, t)
    assert reply is not None and struct.unpack("<xHxI", reply) == (endpoint, 0) and seen == [False]


# ------------------------------------------------------------------ the master (hil.odrive) on the emulator


def test_master_brings_the_axis_up_commands_torque_and_stops_it(odrive):
    drive, raw = odrive
    assert drive_class("odrive-cansimple").clocks_loop
    master = open_drive(open_bus("virtual"), RIG)
    try:
        master.wait_ready()
        master.enable()
        assert master.operating and master.fault is None and master.state == "CLOSED_LOOP_CONTROL"
        # the master configured the drive the documented way
        cmds = [cmd for _, cmd, _ in raw.frames]
        assert drive.control_mode == 1 and drive.input_mode == 1
        assert drive.current_limit_A == pytest.approx(RIG.current_limit_A)
        assert drive.vel_limit_rad_s == pytest.approx(RIG.drive.velocity_limit_rad_s, rel=1e-6)
        # the torque of cycle k goes out with the sample of cycle k+1 (one period of transport delay)
        samples = []
        for k in range(30):
            master.start_cycle()
            fb = master.read_feedback(H)
            if fb is not None:                               # a host pause may cost a sample (docs/hil.md)
                assert fb.operating
                samples.append(fb)
            master.set_torque(0.1 if k < 20 else 0.0)
        assert len(samples) >= 25
        assert all(b.cycle > a.cycle for a, b in zip(samples, samples[1:]))
        assert samples[-1].omega_1 > 0 and samples[-1].omega_1 == pytest.approx(drive.omega_1, abs=0.2)
        assert master.max_torque_Nm <= RIG.max_torque_Nm
        # quick stop from speed: the drive's speed loop ramps the rotor down at vel_ramp_rate, then IDLE
        for _ in range(40):
            master.start_cycle()
            master.read_feedback(H)
            master.set_torque(0.3)
        omega0 = drive.omega_1
        ticks0 = drive.ticks
        assert omega0 > 5.0
        master.quick_stop()
        assert master.state == "IDLE" and not master.operating and drive.axis_state == IDLE
        assert abs(drive.omega_1) <= 0.1
        ramp_s = (drive.ticks - ticks0) * H                   # plant time of the stop (plus the IDLE handshake)
        assert ramp_s >= 0.9 * omega0 / RIG.drive.vel_ramp_rate_rad_s2
        assert cmds is not None
    finally:
        master.disable()
        master.close()


def test_master_names_the_fault_and_its_cause(odrive):
    drive, raw = odrive
    master = open_drive(open_bus("virtual"), RIG)
    try:
        master.enable()
        drive.inject_fault()
        deadline = time.monotonic() + 1.0
        while master.fault is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert "SYSTEM_LEVEL" in master.fault
        master.quick_stop()
        # the cause is still present: a new bring-up is refused, naming the active errors and the reason
        with pytest.raises(DriveError, match="active errors: SYSTEM_LEVEL, disarm reason: SYSTEM_LEVEL"):
            master.enable()
    finally:
        master.close()


def test_master_without_a_drive_on_the_bus_is_refused():
    master = open_drive(open_bus("virtual"), RIG)
    try:
        with pytest.raises(DriveError, match="no heartbeat from ODrive node 1"):
            master.wait_ready(0.3)
    finally:
        master.close()


def test_odrive_profile_table_is_validated_by_the_protocol(tmp_path):
    from bench.errors import DatabaseError
    from bench.util.tomlio import read_toml
    from hil.rig import parse_rig

    doc = read_toml(RIG.path, "rig profile", DatabaseError)
    doc["drive"]["iq_rate_ms"] = 20
    with pytest.raises(DatabaseError, match=r"'drive.iq_rate_ms' must equal encoder_rate_ms"):
        parse_rig(doc, "x", "x.toml")
    doc["drive"]["iq_rate_ms"] = 10
    doc["drive"]["node_id"] = 63
    with pytest.raises(DatabaseError, match=r"'drive.node_id' must lie in \[0, 62\], got 63"):
        parse_rig(doc, "x", "x.toml")
    doc["drive"]["node_id"] = 1
    doc["drive"]["eds"] = "x.eds"                            # a CiA 402 field is not an ODrive field
    with pytest.raises(DatabaseError, match=r"'drive.eds' is not a known field"):
        parse_rig(doc, "x", "x.toml")


# ------------------------------------------------------------------ the unchanged commands against the emulated ODrive


def test_hil_run_on_the_odrive_rig_matches_the_cia402_behaviour(tmp_path):
    """The shortened paper-hil run: the same controller and safety, the ODrive clocking the loop."""
    from test_hil_crossprocess import SHORT

    from hil.run import hil_run

    summary = hil_run(scenario=SHORT, rig="paper-rig-odrive", out_dir=tmp_path / "run", make_plots=False)
    setup, tm, k = summary["setup"], summary["timing"], summary["kpis"]
    assert setup["stop"] is None and setup["final"]["reason"] == "end of run"
    assert setup["final"]["drive_state_after"] == "IDLE"
    # a guard against a loop that loses its samples systematically, not a timing bound (a loaded host's
    # stalls cost a few); the KPIs below are what must hold despite them
    assert tm["missed_feedback"] <= 0.25 * tm["cycles"], tm
    # drive-clocked: the sample starts the cycle, its latency is minus its wait for the master
    assert tm["feedback_latency_s"]["p50"] == pytest.approx(-tm["cycle_lateness_s"]["p50"], abs=1e-3)
    assert tm["feedback_latency_s"]["max"] <= 0.0
    assert k["median_abs_speed_error_rad_s"] < 0.05
    assert k["layers_identified"] == 3
    assert k["max_abs_T_ref"] <= RIG.max_torque_Nm + 1e-9


@pytest.mark.slow
@pytest.mark.realtime
def test_campaign_on_the_odrive_rig_at_time_compression_4_recovers_the_hidden_rock(tmp_path, monkeypatch):
    # the command line with the reviewer's setting (FMU plant, the default; compression 4) and the test's
    # short programme. It used to stop with WATCHDOG_TIMER_EXPIRED at the start of the loaded run: a full
    # garbage collection just after the enable held the GIL longer than the compressed watchdog
    # (docs/hil.md). The patched enable makes that collection happen there every time (it happened there by
    # chance), as an automatic one would.
    import gc
    import json

    from test_campaign import HIDDEN, HOLD_S, rock_file

    from bench.cli import main
    from bench.ingest.fit import fit_run, read_samples
    from hil.odrive import ODriveDrive

    real_enable = ODriveDrive.enable

    def enable_then_full_collection(self):
        real_enable(self)
        gc.collect()

    monkeypatch.setattr(ODriveDrive, "enable", enable_then_full_collection)
    speeds = "2.5,1.2,0.7,0.45,0.3,0.15,0.08"          # the hidden rock's Stribeck region and beyond
    out, database = tmp_path / "basalt", tmp_path / "rocks.toml"
    database.write_text((RIG.path.parents[1] / "rocks.toml").read_text())
    code = main(["campaign", "basalt", "--rig", "paper-rig-odrive", "--emulate-rock", str(rock_file(tmp_path)),
                 "--speeds", speeds, "--plateau-seconds", str(HOLD_S), "--time-compression", "4",
                 "--out", str(out), "--database", str(database), "--json"])
    assert code == 0
    summary = json.loads((out / "campaign.json").read_text())
    assert summary["status"] == "complete"
    assert [summary["runs"][k]["plateaus_complete"] for k in ("no-load", "loaded")] == [14, 14]
    fit = fit_run(out / "basalt.csv").fit
    assert fit.T_S == pytest.approx(HIDDEN.T_S, rel=0.02)
    assert fit.T_C == pytest.approx(HIDDEN.T_C, rel=0.05)
    assert fit.omega_S == pytest.approx(HIDDEN.omega_S, rel=0.05)
    # the raw traffic is CAN Simple: a Set_Input_Torque per recorded sample, all within the clamp
    samples = read_samples(out / "basalt.csv")
    frames = list(can.ASCReader(str(out / "basalt.asc")))
    torques = [struct.unpack("<f", bytes(f.data[:4]))[0] for f in frames
               if f.arbitration_id == (NODE << 5) | SET_TORQUE]
    assert len(torques) >= 0.95 * samples["time_s"].size
    assert max(abs(t) for t in torques) <= RIG.max_torque_Nm + 1e-6
    assert not [f for f in frames if f.arbitration_id in (0x080, 0x000)]      # no SYNC, no NMT
    # the sample lift went over RxSdo: lifted for the no-load run, engaged for the loaded one
    lifts = [struct.unpack("<BHxI", bytes(f.data))[2] for f in frames if f.arbitration_id == (NODE << 5) | RX_SDO]
    assert lifts == [1]
    no_load = list(can.ASCReader(str(out / "basalt-noload.asc")))
    assert [struct.unpack("<BHxI", bytes(f.data))[2] for f in no_load
            if f.arbitration_id == (NODE << 5) | RX_SDO] == [0]


@pytest.fixture
def odrive_process(tmp_path):
    from test_hil_crossprocess import ROCKS, drillbench

    from hil.hub import start_hub_thread

    hub = start_hub_thread()
    cfg = tmp_path / "bus.toml"
    cfg.write_text(f'[bus]\ninterface = "socketcand"\nchannel = "can0"\nhost = "127.0.0.1"\nport = {hub.port}\n')
    drive = drillbench("emulate-drive", "--protocol", "odrive-cansimple", "--bus", str(cfg), "--plant", "rigid",
                       "--rocks", ROCKS)
    line = drive.stdout.readline()
    assert "odrive-cansimple node 1" in line and "ready" in line, drive.stderr.read()
    yield cfg, drive
    if drive.poll() is None:
        import signal

        drive.send_signal(signal.SIGTERM)
        drive.communicate(timeout=10)
    hub.stop()


def test_across_processes_hil_runs_and_a_lost_master_idles_the_drive(odrive_process, tmp_path):
    from test_hil_crossprocess import SHORT

    from hil.run import hil_run

    cfg, process = odrive_process
    summary = hil_run(scenario=SHORT.replace(duration=2.0, formation=()), bus=cfg, rig="paper-rig-odrive",
                      out_dir=tmp_path / "run", make_plots=False)
    assert not summary["setup"]["emulated_drive"] and summary["setup"]["stop"] is None
    assert summary["kpis"]["median_abs_speed_error_rad_s"] < 0.1
    # a master that enables the axis and then goes silent: the drive's watchdog idles the motor
    raw = Raw(open_bus(cfg))
    try:
        raw.heartbeat(timeout=1.0)
        closed_loop(raw)
        raw.send(SET_TORQUE, struct.pack("<f", 0.05))
        silent_at = time.monotonic()
        error, state = raw.heartbeat(after=silent_at + RIG.drive.watchdog_timeout_s + 0.05, timeout=1.5)
        assert state == IDLE and error & WATCHDOG_TIMER_EXPIRED
    finally:
        raw.close()


# ------------------------------------------------------------------ every stop path leaves its record (as test_hil_stops)


class _StopAfter:
    """A loop monitor pressing stop after ``n`` cycles (the live view's stop button = Ctrl-C)."""

    def __init__(self, n):
        self.n, self.meta = n, {}

    def publish(self, record):
        self.n -= 1

    def stop_requested(self):
        return "operator stop" if self.n <= 0 else None

    def finish(self, report):
        self.report = report


def _after(seconds, action):
    def on_ready(drive, emulated):
        threading.Timer(seconds, action, args=(emulated,)).start()
    return on_ready


@pytest.mark.parametrize("case", ["overspeed", "drive fault", "watchdog", "interrupted"])
def test_every_stop_on_the_odrive_rig_leaves_the_full_record(tmp_path, case):
    from test_hil_stops import assert_ends_with_a_full_record, fast_setpoint_scenario

    from hil.run import hil_run

    out = tmp_path / "run"
    kwargs = dict(rig="paper-rig-odrive", out_dir=out, duration_s=4.0, make_plots=True)
    if case == "overspeed":
        summary = hil_run(scenario=fast_setpoint_scenario(tmp_path), **kwargs)
        reasons = ("overspeed",)
    elif case == "drive fault":
        summary = hil_run(on_ready=_after(1.5, lambda e: e.inject_fault()), **kwargs)
        reasons = ("drive fault",)
    elif case == "watchdog":
        summary = hil_run(on_ready=_after(1.5, lambda e: e.cut_feedback()), **kwargs)
        reasons = ("watchdog",)
    else:
        summary = hil_run(monitor=_StopAfter(150), **kwargs)
        reasons = ("interrupted",)
    log, results = assert_ends_with_a_full_record(summary, out, reasons)
    stop = summary["setup"]["stop"]
    assert stop["drive_state_after"] == "IDLE"                 # quick stop and disable reached the drive
    trip = [r for r in log if r["event"].startswith("trip:")]
    if case == "overspeed":
        assert abs(float(trip[0]["omega_1"])) > RIG.max_speed_rad_s
    if case == "drive fault":
        assert "SYSTEM_LEVEL" in stop["detail"]
    if case == "watchdog":
        assert trip and trip[0]["feedback"] == "0"
    if case == "interrupted":
        assert summary["setup"]["interrupted"] and not trip


def test_no_path_commands_more_torque_than_the_profile_allows(tmp_path):
    """A controller asking far too much: every Set_Input_Torque on the bus within the clamp and the rate limit."""
    from hil.run import hil_run

    raw = Raw(open_bus("virtual"))
    try:
        summary = hil_run(rig="paper-rig-odrive", controller=lambda t, fb: 10 * RIG.max_torque_Nm * math.cos(40 * t),
                          duration_s=1.0, out_dir=tmp_path / "run", make_plots=False)
    finally:
        raw.close()
    torques = [struct.unpack("<f", data[:4])[0] for _, cmd, data in raw.frames if cmd == SET_TORQUE]
    assert len(torques) > 50
    assert max(abs(t) for t in torques) <= RIG.max_torque_Nm * (1 + 1e-6)
    loop = torques[:max(i for i, t in enumerate(torques) if t != 0.0) + 1]    # the stop path zeroes at once
    steps = [abs(b - a) for a, b in zip(loop, loop[1:])]
    assert max(steps) <= RIG.max_torque_rate_Nm_per_s * RIG.period_s * (1 + 1e-5) + 1e-7
    assert summary["setup"]["torque_commands_clamped"] > 0


def test_drillbench_hil_with_the_live_view_on_the_odrive_rig_stops_like_ctrl_c(tmp_path):
    import json
    import subprocess
    import sys

    from hil_helpers import live_view_url
    from test_liveview import ROOT, get, post

    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "bench.cli", "hil", "--rig", "paper-rig-odrive", "--duration", "6",
                             "--view", "--no-plots", "--plant", "rigid", "--json", "--out", str(out)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url = live_view_url(proc, "hil")
        cycle = None
        for _ in range(200):
            cycle = json.loads(get(url + "state.json")[2])["cycle"]
            if cycle is not None and cycle > 20:
                break
            threading.Event().wait(0.05)
        assert cycle is not None and cycle > 20
        assert post(url + "stop", {"X-Drillbench": "stop"})[0] == 202
        stdout, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130
    summary = json.loads(stdout)
    assert summary["setup"]["rig"] == "paper-rig-odrive" and summary["setup"]["interrupted"]
    assert summary["setup"]["stop"]["drive_state_after"] == "IDLE"
