"""HIL over the cross-process transport: hub thread + `drillbench emulate-drive` subprocess."""

import json
import os
import signal
import struct
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

from bench.sim.scenario import Layer, load_scenario
from hil.hub import start_hub_thread
from hil.run import hil_run

REPO = Path(__file__).resolve().parents[1]
# paper-hil compressed further (step at 0.5 s, a layer per second) to keep the test short; the
# drive process gets the same schedule on its command line
ROCKS = "1.5:granite,2.5:sandstone,3.5:marble"
PAPER_HIL = load_scenario("paper-hil")
SHORT = PAPER_HIL.replace(
    duration=4.5, setpoint=(replace(PAPER_HIL.setpoint[0], time=0.5),),
    formation=tuple(Layer(start=float(t), rock=r) for t, r in (x.split(":") for x in ROCKS.split(","))))


def _default_sigint():
    # a test runner started in the background by a non-interactive shell ignores SIGINT, and a child
    # started with SIGINT ignored keeps ignoring it (bench.util.signals, as POSIX shells expect); a user's
    # Ctrl-C reaches a foreground process whose SIGINT is at its default, so that is what the child gets
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def drillbench(*args, **kw):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen([sys.executable, "-m", "bench.cli", *args], cwd=REPO, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, preexec_fn=_default_sigint, **kw)


# bounds with a margin for a loaded 2-core machine: the stop sequence is bounded by the drive's quick stop
# (the rig's 0x6085 ramp from the speed limit, plus settling) and takes milliseconds from standstill; the
# post-processing (results, KPIs, plots) of a run takes seconds and is not what these tests time
STOP_ROW_S = 30.0
POST_PROCESSING_S = 240.0


def wait_for_log(out, lines, proc, timeout=120.0):
    """Wait until ``out``/cycles.csv has ``lines`` lines (the loop runs) or ``proc`` ended; its path."""
    log, deadline = out / "cycles.csv", time.monotonic() + timeout
    while not (log.is_file() and log.read_text().count("\n") >= lines):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, f"no {lines} lines of cycle log within {timeout:g} s"
        time.sleep(0.02)
    return log


def last_row(log) -> str:
    lines = log.read_text().splitlines()
    return lines[-1] if lines else ""


def wait_for_stop_row(log, timeout=STOP_ROW_S) -> float:
    """Seconds until the stop row is the cycle log's last line (the stop sequence is done)."""
    t0 = time.monotonic()
    while ",stop: " not in last_row(log):
        assert time.monotonic() - t0 < timeout, f"no stop row {timeout:g} s after the signal"
        time.sleep(0.005)
    return time.monotonic() - t0


@pytest.fixture
def loopback(tmp_path):
    hub = start_hub_thread()
    cfg = tmp_path / "bus.toml"
    cfg.write_text(f'[bus]\ninterface = "socketcand"\nchannel = "can0"\nhost = "127.0.0.1"\nport = {hub.port}\n')
    drive = drillbench("emulate-drive", "--bus", str(cfg), "--plant", "fmu", "--rocks", ROCKS)
    line = drive.stdout.readline()            # "... ready" once the node is on the bus
    assert "ready" in line, drive.stderr.read()
    yield cfg
    drive.send_signal(signal.SIGTERM)
    drive.communicate(timeout=10)
    hub.stop()


@pytest.mark.slow
@pytest.mark.realtime
def test_run_over_the_loopback_hub_tracks_the_setpoint_and_identifies_the_rocks(loopback, tmp_path):
    samples = []          # every TPDO1 (the drive's sample) the master receives from the enable on

    def count_samples(drive, emulated):
        drive.network.subscribe(0x180 + drive.rig.drive.node_id, lambda can_id, data, t: samples.append(t))

    summary = hil_run(scenario=SHORT, bus=loopback, out_dir=tmp_path / "run", make_plots=False,
                      on_ready=count_samples)
    assert not summary["setup"]["emulated_drive"] and summary["setup"]["stop"] is None
    tm = summary["timing"]
    assert tm["cycles"] + tm["skipped_cycles"] == 450
    # the guard against a loop that loses its feedback (a wrong COB-ID, a dropped PDO): every SYNC of the
    # loop got its sample on the bus. How many came later than the loop waits for them (0.6 periods) and
    # count as missed is the host's: three processes and the hub share it, and under the suite's load a
    # run here missed 121 of 450 in a burst of 2 s while other tests ran. The KPIs below must hold anyway.
    assert len(samples) >= 0.99 * tm["cycles"], (len(samples), tm)
    k = summary["kpis"]
    assert k["median_abs_speed_error_rad_s"] < 0.05
    # the drive process is SYNC-clocked (its rocks change on its SYNC count), while the truth of an
    # external drive is the formation on the master's deadline grid: every deadline the master skipped
    # under load froze the drive's clock one period, so a layer change reached the bit that much later;
    # and every cycle without a sample is a step the observer did not take (it steps once per sample)
    assert k["layers_identified"] == 3
    assert k["max_identification_delay"] < 0.5 + (tm["skipped_cycles"] + tm["missed_feedback"]) \
        * PAPER_HIL.controller_period, tm


@pytest.mark.slow
@pytest.mark.realtime
@pytest.mark.parametrize("sig, detail", [(signal.SIGINT, "Ctrl-C (SIGINT)"), (signal.SIGTERM, "SIGTERM")])
def test_sigint_to_drillbench_hil_quick_stops_and_keeps_the_log(loopback, tmp_path, sig, detail):
    out = tmp_path / "run"
    hil = drillbench("hil", "--bus", str(loopback), "--duration", "30", "--out", str(out), "--json")
    try:
        log = wait_for_log(out, 30, hil)
        # while running, the log is in the run folder, whose status marker says "running"
        assert json.loads((out / ".drillbench-run.json").read_text())["status"] == "running"
        hil.send_signal(sig)
        wait_for_stop_row(log)
        stdout, stderr = hil.communicate(timeout=POST_PROCESSING_S)
    finally:
        if hil.poll() is None:
            hil.kill()
    assert hil.returncode == 130, stderr
    summary = json.loads(stdout)
    assert summary["setup"]["interrupted"] and summary["setup"]["stop"]["reason"] == "interrupted"
    assert summary["setup"]["stop"]["drive_state_after_quick_stop"] == "QUICK STOP ACTIVE"
    assert summary["setup"]["stop"]["drive_state_after"] == "SWITCH ON DISABLED"
    rows = log.read_text().splitlines()
    assert f",stop: interrupted: {detail}," in rows[-1] and summary["setup"]["signals_received"] == [sig.name]
    assert len(rows) - 2 == summary["timing"]["cycles"] >= 29    # header + cycles + stop row
    assert json.loads((out / "summary.json").read_text()) == summary
    assert not list(tmp_path.glob(".*"))                       # no hidden temporary sibling
    assert json.loads((out / ".drillbench-run.json").read_text())["status"] == "interrupted"


def state_of(statusword: int) -> str:
    from canopen.profiles.p402 import State402

    return next((state for state, (mask, bits) in State402.SW_MASK.items() if statusword & mask == bits), "UNKNOWN")


def test_three_sigints_within_50_ms_and_one_in_the_post_processing_disable_the_drive_and_keep_the_record(
        loopback, tmp_path):
    # the case: Ctrl-C three times 20 ms apart while the rotor turns (the second and third land in
    # the quick stop ramp), a fourth once the stop row is written (the post-processing). Expected: the
    # master's stop sequence runs to its end (quick stop until standstill, then disable voltage: the
    # drive is SWITCH ON DISABLED, not left in QUICK STOP ACTIVE), and the whole record is written
    import can
    import pandas as pd
    from hil_helpers import FrameRecorder

    from hil.bus import open_bus
    from hil.cia402 import STANDSTILL_RAD_S
    from hil.rig import load_rig

    rig = load_rig("paper-rig")
    bus = open_bus(loopback)                 # hears every frame of the master and of the drive process
    recorder = FrameRecorder()
    notifier = can.Notifier(bus, [recorder], timeout=0.05)   # stop() waits for a receive timeout
    out = tmp_path / "run"
    hil = drillbench("hil", "--bus", str(loopback), "--duration", "30", "--out", str(out), "--json")
    try:
        log = wait_for_log(out, 30, hil)
        header = log.read_text().splitlines()[0].split(",")
        deadline = time.monotonic() + 120
        while True:                          # until the rotor turns after the setpoint step
            row = last_row(log).split(",")
            if len(row) == len(header) and row[header.index("omega_1")] and \
                    float(row[header.index("omega_1")]) > 10.0:
                break
            assert hil.poll() is None and time.monotonic() < deadline, "the rotor did not reach 10 rad/s"
            time.sleep(0.01)
        for _ in range(3):
            hil.send_signal(signal.SIGINT)
            time.sleep(0.02)
        wait_for_stop_row(log)
        hil.send_signal(signal.SIGINT)       # during the post-processing (results, KPIs, plots)
        stdout, stderr = hil.communicate(timeout=POST_PROCESSING_S)
    finally:
        if hil.poll() is None:
            hil.kill()
        notifier.stop()
        bus.shutdown()
    assert hil.returncode == 130, stderr
    assert "Traceback" not in stderr
    summary = json.loads(stdout)
    stop = summary["setup"]["stop"]
    assert stop["reason"] == "interrupted" and stop["detail"] == "Ctrl-C (SIGINT)"
    received = summary["setup"]["signals_received"]
    assert received[:3] == ["SIGINT"] * 3 and len(received) <= 4
    noted = stop.get("signals_noted", [])
    assert len(noted) <= 2                   # the obeyed one is not among them
    rows = log.read_text().splitlines()
    assert rows[-1].count(",stop: interrupted: Ctrl-C (SIGINT)") == 1
    assert (f"{len(noted)} signal" in rows[-1]) == bool(noted)
    # the complete record: summary.json as printed, results.parquet of every controller cycle
    assert json.loads((out / "summary.json").read_text()) == summary
    results = pd.read_parquet(out / "results.parquet")
    ran = [r for r in rows[1:-1] if r.split(",")[header.index("compute_s")]]
    assert len(results) == len(ran) > 30
    assert json.loads((out / ".drillbench-run.json").read_text())["status"] == "interrupted"
    # the drive, from the frames on the bus: quick stop until standstill, then disable voltage, last
    # state SWITCH ON DISABLED
    master = [(i, int.from_bytes(d[:2], "little")) for i, (cid, d) in enumerate(recorder.frames)
              if cid == 0x200 + rig.drive.node_id]
    tpdo = [(i, *struct.unpack("<Hhi", d)) for i, (cid, d) in enumerate(recorder.frames)
            if cid == 0x180 + rig.drive.node_id and len(d) == 8]
    first_quick_stop = next(i for i, cw in master if cw == 0x0002)
    first_disable = next(i for i, cw in master if i > first_quick_stop and cw == 0x0000)
    assert master[-1][1] == 0x0000                            # the master's last controlword: disable voltage
    assert all(cw in (0x0002, 0x0000) for i, cw in master if i > first_quick_stop)   # nothing else after
    before = [v for i, sw, tq, v in tpdo if i < first_disable]
    assert abs(before[-1] * rig.drive.velocity_unit_rad_s) <= STANDSTILL_RAD_S         # disabled at standstill
    assert max(abs(v) for i, sw, tq, v in tpdo if first_quick_stop < i < first_disable) \
        * rig.drive.velocity_unit_rad_s > 1.0                                        # it did ramp down from speed
    assert state_of(tpdo[-1][1]) == "SWITCH ON DISABLED"
