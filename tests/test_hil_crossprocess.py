"""HIL over the cross-process transport: hub thread + `drillbench emulate-drive` subprocess."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hil.hub import start_hub_thread
from hil.run import hil_run

REPO = Path(__file__).resolve().parents[1]


def drillbench(*args, **kw):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen([sys.executable, "-m", "bench.cli", *args], cwd=REPO, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kw)


@pytest.fixture
def loopback(tmp_path):
    hub = start_hub_thread()
    cfg = tmp_path / "bus.toml"
    cfg.write_text(f'[bus]\ninterface = "socketcand"\nchannel = "can0"\nhost = "127.0.0.1"\nport = {hub.port}\n')
    drive = drillbench("emulate-drive", "--bus", str(cfg), "--plant", "fmu", "--rocks", "1.2:granite")
    line = drive.stdout.readline()            # "... ready" once the node is on the bus
    assert "ready" in line, drive.stderr.read()
    yield cfg
    drive.send_signal(signal.SIGTERM)
    drive.communicate(timeout=10)
    hub.stop()


def test_run_over_the_loopback_hub_tracks_the_setpoint(loopback, tmp_path):
    summary = hil_run(bus=loopback, duration_s=2.0, out_dir=tmp_path / "run")
    assert not summary["emulated_drive"] and summary["stop"] is None
    assert summary["kpis"]["mean_abs_speed_error_rad_s"] < 0.5
    tm = summary["timing"]
    assert tm["cycles"] + tm["skipped_cycles"] == 200
    assert tm["missed_feedback"] <= 0.05 * tm["cycles"]


def test_sigint_to_drillbench_hil_quick_stops_and_keeps_the_log(loopback, tmp_path):
    out = tmp_path / "run"
    hil = drillbench("hil", "--bus", str(loopback), "--duration", "30", "--out", str(out), "--json")
    log = out / "cycles.csv"
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and (not log.exists() or log.read_text().count("\n") < 30):
        time.sleep(0.05)
    hil.send_signal(signal.SIGINT)
    stdout, stderr = hil.communicate(timeout=15)
    assert hil.returncode == 130, stderr
    summary = json.loads(stdout)
    assert summary["interrupted"] and summary["stop"]["reason"] == "interrupted"
    assert summary["stop"]["drive_state_after"] == "QUICK STOP ACTIVE"
    rows = log.read_text().splitlines()
    assert ",stop: interrupted: Ctrl-C / SIGTERM," in rows[-1]
    assert len(rows) - 2 == summary["timing"]["cycles"] >= 29    # header + cycles + stop row
    assert json.loads((out / "summary.json").read_text()) == summary
