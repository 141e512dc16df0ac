"""Every example script of examples/ runs, in a fast form, from an empty folder, and shows what it says.

Each example is run as a user runs it (``python examples/NAME.py``, a fresh process, the current folder a
temporary one) and its outputs are checked against an independent expectation: the physics the example
demonstrates (the state controller keeps the bit free where a stiff PI sticks and slips), or the rock the
rig logs were generated from.
"""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def run_example(name: str, cwd: Path, *args: str, timeout: float = 300) -> str:
    """Run ``examples/name`` with ``args`` in ``cwd``; returns its standard output (fails on exit != 0)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])),
               MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, str(EXAMPLES / name), *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout)
    assert proc.returncode == 0, f"{name} exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}"
    return proc.stdout


def test_compare_controllers_shows_the_state_controller_free_where_the_plain_pi_sticks(tmp_path):
    out = run_example("compare_controllers.py", tmp_path, "--out", "cmp")
    kpis = json.loads((tmp_path / "cmp" / "kpis.json").read_text())
    assert set(kpis) == {"adaptive", "plain PI", "SoftTorque"}
    # stick-slip scenario: sandstone's slope at 2 rad/s is positive, the engagement triggers the limit cycle
    assert kpis["adaptive"]["max_stick_slip_severity"] < 0.05
    assert kpis["adaptive"]["stuck_fraction"] == 0
    assert kpis["plain PI"]["max_stick_slip_severity"] > 0.5          # a full limit cycle, severity ~1
    assert kpis["plain PI"]["stuck_fraction"] > 0.1
    assert (tmp_path / "cmp" / "speed_response.png").stat().st_size > 10_000
    assert "plain PI" in out and "severity" in out


def test_fit_rock_recovers_the_rock_the_rig_logs_were_made_from(tmp_path):
    out = run_example("fit_rock.py", tmp_path, "--rock", "granite", "--hold", "1.0", "--out", "logs")
    fit = json.loads((tmp_path / "logs" / "fit.json").read_text())
    from bench.model.rocks import load_database
    granite = load_database()["granite"]                              # the rock under the simulated bit
    for name, tolerance in (("T_S", 0.02), ("T_C", 0.05), ("omega_S", 0.05)):
        assert fit[name]["database"] == pytest.approx(getattr(granite, name))
        assert fit[name]["fitted"] == pytest.approx(getattr(granite, name), rel=tolerance), name
        low, high = fit[name]["ci95"]
        assert low < fit[name]["fitted"] < high
    assert (tmp_path / "logs" / "granite.csv").is_file() and (tmp_path / "logs" / "granite-noload.csv").is_file()
    assert "T_S" in out


@pytest.mark.slow
def test_sweep_map_separates_the_stiff_pi_stick_slip_at_low_speed_from_the_free_state_controller(tmp_path):
    out = run_example("sweep_map.py", tmp_path, "--speeds", "1,4", "--scales", "0.5,2", "--out", "map")
    cases = pd.read_parquet(tmp_path / "map" / "cases.parquet")
    assert len(cases) == 2 * 2 * 2 and (cases["status"] == "ok").all()
    severity = cases.set_index(["controller.kind", "setpoint.change[0].value", "rocks.friction_scale"])[
        "max_stick_slip_severity"]
    assert (severity.loc["adaptive"] < 0.05).all()                   # the full-state controller: always free
    assert (severity.loc[("stiff-pi", 1.0)] > 0.5).all()             # a stiff PI sticks and slips at 1 rad/s
    assert (severity.loc[("stiff-pi", 4.0)] < 0.1).all()             # and runs free at 4 rad/s
    assert (tmp_path / "map" / "map_max_stick_slip_severity.png").stat().st_size > 10_000
    assert "map:" in out


@pytest.mark.realtime
def test_hil_emulated_identifies_the_rock_over_can_and_writes_the_run_folder(tmp_path):
    duration_s, period_s = 5.0, 0.01
    out = run_example("hil_emulated.py", tmp_path, "--duration", str(duration_s), "--contact", "2.5",
                      "--out", "hil")
    summary = json.loads((tmp_path / "hil" / "summary.json").read_text())
    assert summary["status"] == "ok"
    # SYNC-paced: one control cycle per period of the run (a loaded host may skip a few, never add)
    assert 0.9 * duration_s / period_s <= summary["timing"]["cycles"] <= duration_s / period_s + 1
    (change,) = summary["kpis"]["layer_changes"]
    assert (change["from"], change["to"]) == ("none", "granite")
    # the drive is SYNC-clocked: the bit meets the rock at its 250th SYNC of the run, which is run time 2.5 s
    # plus a period for every deadline the loop skipped before it (no SYNC was sent for those)
    skipped = summary["timing"]["skipped_cycles"]
    assert 2.5 - 1e-9 <= change["time"] <= 2.5 + skipped * period_s + 1e-9, (change, skipped)
    assert summary["kpis"]["layers_identified"] == 1
    assert 0 < change["identification_delay"] < 1.0
    assert {"cycles.csv", "results.parquet", "summary.json"} <= set(summary["files"])
    assert "rock identified" in out


def test_controller_fmu_gives_the_pi_kinds_run(tmp_path):
    out = run_example("controller-fmu/run.py", tmp_path, "--duration", "15")
    assert (tmp_path / "controller-fmu" / "SpeedPI.fmu").is_file()
    gap = float(out.split("largest bit-speed difference over the run:")[1].split()[0])
    assert gap < 1e-9, out                          # the same law: the same run, to rounding
    dips = [float(x) for x in re.findall(r"speed dip ([0-9.]+) rad/s", out)]
    assert len(dips) == 2 and dips[0] == dips[1] > 0.0
