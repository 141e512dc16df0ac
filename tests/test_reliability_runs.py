"""Run folders under concurrency, --force, hostile names, interruptions and size limits (issue 16,
items 1, 3, 5, 6, 7 and the --out traceback cases), exercised through the CLI as a user would."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from reliability_helpers import SHORT_SCENARIO, assert_one_line_error, call, cli_env, run_cli, start_cli

MARKER = ".drillbench-run.json"


def scenario_file(tmp_path, text=SHORT_SCENARIO, name="short.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def status(folder: Path) -> dict:
    return json.loads((folder / MARKER).read_text())


def no_hidden_leftovers(folder: Path):
    return [p.name for p in folder.iterdir() if p.name.startswith(".") and p.name != MARKER]


# ---------------------------------------------------------------- item 1: same-second default folders

@pytest.mark.slow
def test_two_runs_started_in_the_same_second_get_two_complete_folders(tmp_path):
    scen = scenario_file(tmp_path)
    # the same second for sure: both runs get the same timestamp (test hook); both processes import
    # everything first and say so, then both are released at once so their runs overlap
    code = textwrap.dedent(f"""
        import sys
        import bench.cli, bench.cli.simulate
        print("ready", flush=True)
        sys.stdin.readline()
        sys.exit(bench.cli.main(["simulate", {str(scen)!r}, "--no-plots", "--quiet"]))
    """)
    env = cli_env(DRILLBENCH_TEST_RUN_STAMP="20260101-120000")
    procs = [subprocess.Popen([sys.executable, "-c", code], cwd=tmp_path, env=env, text=True,
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
             for _ in range(2)]
    for p in procs:                       # blocks until the child has imported everything (or died)
        assert p.stdout.readline() == "ready\n", p.communicate(timeout=60)
    for p in procs:
        p.stdin.write("go\n")
        p.stdin.flush()
    outs = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    folders = [Path(tmp_path, o.strip().splitlines()[-1]) for o, _ in outs]
    assert sorted(f.name for f in folders) == ["short-20260101-120000", "short-20260101-120000-2"]
    for folder in folders:
        assert status(folder)["status"] == "complete"
        assert json.loads((folder / "summary.json").read_text())["status"] == "ok"
        assert pd.read_parquet(folder / "results.parquet")["time"].iloc[-1] == pytest.approx(1.0)
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == sorted(f.name for f in folders)


# ---------------------------------------------------------------- item 3: --force only replaces a run

def test_force_refuses_a_folder_that_is_not_a_previous_run(tmp_path, capsys, monkeypatch):
    scen = scenario_file(tmp_path)
    user = tmp_path / "existing"
    user.mkdir()
    (user / "mydata.txt").write_text("precious")
    proc = call(["simulate", scen, "--out", user, "--force", "--no-plots"], capsys)
    assert_one_line_error(proc, str(user), "--force")
    assert (user / "mydata.txt").read_text() == "precious"
    assert sorted(p.name for p in user.iterdir()) == ["mydata.txt"]


def test_force_replaces_a_previous_run(tmp_path, capsys, monkeypatch):
    scen = scenario_file(tmp_path)
    out = tmp_path / "run"
    assert call(["simulate", scen, "--out", out, "--no-plots"], capsys).returncode == 0
    first = status(out)
    refused = call(["simulate", scen, "--out", out, "--no-plots"], capsys)
    assert_one_line_error(refused, str(out), "--force")
    assert call(["simulate", scen, "--out", out, "--no-plots", "--force"], capsys).returncode == 0
    assert status(out)["status"] == "complete" and status(out)["started"] >= first["started"]
    assert no_hidden_leftovers(tmp_path) == [] and no_hidden_leftovers(out) == []


def test_force_on_the_current_folder_is_refused(tmp_path, capsys, monkeypatch):
    scen = scenario_file(tmp_path)
    (tmp_path / "notes.txt").write_text("keep")
    monkeypatch.chdir(tmp_path)
    proc = call(["simulate", scen, "--out", ".", "--force", "--no-plots"], capsys)
    assert_one_line_error(proc, "--out")
    assert (tmp_path / "notes.txt").read_text() == "keep"


# ---------------------------------------------------------------- --out tracebacks

@pytest.mark.parametrize("case", ["file", "file/sub", "/proc/drillbench-x"])
def test_bad_out_is_one_line(tmp_path, case, capsys, monkeypatch):
    scen = scenario_file(tmp_path)
    (tmp_path / "file").write_text("a file")
    out = case if case.startswith("/") else str(tmp_path / case)
    proc = call(["simulate", scen, "--out", out, "--no-plots"], capsys)
    assert_one_line_error(proc, "--out", out)
    assert (tmp_path / "file").read_text() == "a file"


# ---------------------------------------------------------------- item 5: names stay under runs/

def test_a_hostile_scenario_name_stays_under_runs(tmp_path, capsys, monkeypatch):
    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    scen = scenario_file(tmp_path, 'name = "../../etc/evil"\n' + SHORT_SCENARIO)
    monkeypatch.chdir(work)
    proc = call(["simulate", scen, "--no-plots", "--quiet"], capsys)
    assert proc.returncode == 0, proc.stderr
    folder = (work / proc.stdout.strip().splitlines()[-1]).resolve()
    assert folder.parent == (work / "runs").resolve()
    assert status(folder)["status"] == "complete"
    assert not (tmp_path / "etc").exists() and not (work.parent / "etc").exists()
    assert sorted(p.name for p in work.iterdir()) == ["runs"]


# ---------------------------------------------------------------- item 6: interrupted and killed runs

SLOW = """
duration = 4000.0
estimation = "measured-only"
[setpoint]
[[setpoint.change]]
time = 0.1
value = 20.0
"""


def _wait_running(out: Path, proc, timeout=90.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if (out / MARKER).is_file() and status(out)["status"] == "running":
            return
        if proc.poll() is not None:
            raise AssertionError(proc.communicate())
        time.sleep(0.05)
    raise AssertionError("the run never started")


def _wait_in_loop(proc, timeout=90.0) -> list:
    """Read the child's stderr until its progress bar shows (the bar appears after 1 s in the loop)."""
    chunks = []

    def reader():
        for ch in iter(lambda: proc.stderr.read(1), ""):
            chunks.append(ch)

    thread = threading.Thread(target=reader, daemon=True)
    thread.start()
    t0 = time.monotonic()
    while "tick" not in "".join(chunks):
        if time.monotonic() - t0 > timeout or proc.poll() is not None:
            raise AssertionError("".join(chunks))
        time.sleep(0.05)
    return chunks, thread


#: one state of tqdm's progress bar as the child writes it ("slow:  82%|####  | 328000/400000 [00:03<00:00,
#: 92026.61tick/s]"), which another line of stderr may follow on the same line (no newline after a bar)
PROGRESS_BAR = re.compile(r"[^\n]*?\d+%\|[^|\n]*\| *\d+/\d+ \[[^\]\n]*tick/s\]")


def stderr_without_progress(chunks, reader) -> str:
    """The child's whole stderr (once ``reader`` has read it to the end) without the progress bar's states."""
    reader.join(timeout=60)
    assert not reader.is_alive(), "the child's stderr did not end"
    return PROGRESS_BAR.sub("", "".join(chunks).replace("\r", "\n"))


@pytest.mark.slow
@pytest.mark.parametrize("sig, name", [(signal.SIGINT, "SIGINT"), (signal.SIGTERM, "SIGTERM")])
def test_an_interrupted_run_says_so_and_keeps_its_results(tmp_path, sig, name):
    scen = scenario_file(tmp_path, SLOW)
    out = tmp_path / "run"
    proc = start_cli(["simulate", scen, "--out", out, "--no-plots"])
    chunks, reader = _wait_in_loop(proc)
    proc.send_signal(sig)
    proc.wait(timeout=60)
    err = stderr_without_progress(chunks, reader)
    # 130, or -2 when the interpreter re-raises SIGINT on its way out (both: ended by the signal)
    assert proc.returncode in (130, -sig), repr("".join(chunks))
    assert err.strip(), repr("".join(chunks))
    assert_one_line_error(err, "interrupted", name, code=None)
    st = status(out)
    assert st["status"] == "interrupted" and name in st["cause"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    partial = pd.read_parquet(out / "results.parquet")
    assert 0 < partial["time"].iloc[-1] < 4000.0
    assert no_hidden_leftovers(out) == [] and not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    # the interrupted folder is recognisably a run: --force replaces it
    short = scenario_file(tmp_path, SHORT_SCENARIO, "short.toml")
    assert run_cli(["simulate", short, "--out", out, "--no-plots", "--force"]).returncode == 0
    assert status(out)["status"] == "complete"


@pytest.mark.slow
def test_three_sigints_20_ms_apart_still_write_the_partial_record(tmp_path):
    # the first SIGINT stops the loop; the second and third arrive while the partial results are
    # written, and are noted instead of cutting that write short (before: no results.parquet)
    scen = scenario_file(tmp_path, SLOW)
    out = tmp_path / "run"
    proc = start_cli(["simulate", scen, "--out", out, "--no-plots"])
    chunks, reader = _wait_in_loop(proc)
    for _ in range(3):
        proc.send_signal(signal.SIGINT)
        time.sleep(0.02)
    proc.wait(timeout=120)
    err = stderr_without_progress(chunks, reader)
    assert proc.returncode == 130, repr("".join(chunks))
    assert err.strip(), repr("".join(chunks))
    line = assert_one_line_error(err, "interrupted", "SIGINT", code=None)
    noted = int(line.split("(")[1].split()[0]) if "noted, not obeyed" in line else 0
    assert 0 <= noted <= 2
    st = status(out)
    assert st["status"] == "interrupted" and "SIGINT" in st["cause"]
    assert json.loads((out / "summary.json").read_text())["status"] == "interrupted"
    partial = pd.read_parquet(out / "results.parquet")
    assert 0 < partial["time"].iloc[-1] < 4000.0 and partial["time"].is_monotonic_increasing
    assert no_hidden_leftovers(out) == []


def test_signals_during_the_write_of_a_finished_run_leave_a_complete_record_and_a_marker_that_agrees(
        tmp_path, monkeypatch, capsys):
    # the run ends normally; three signals arrive while its record is written (before, between and
    # after the files). The write is shielded: the record is whole, the summary says ok, and the marker
    # agrees with it (complete, the stop request noted) instead of saying interrupted; the command still
    # ends as interrupted (exit 130). SIGTERM: this process may have SIGINT ignored (a background job)
    import os

    from bench import cli
    from bench.sim.record import RunRecord

    real_write = RunRecord.write
    sent = []

    def write_under_signals(self, folder, *args, **kwargs):
        sent.append(self.status)
        os.kill(os.getpid(), signal.SIGTERM)
        os.kill(os.getpid(), signal.SIGTERM)
        summary = real_write(self, folder, *args, **kwargs)
        os.kill(os.getpid(), signal.SIGTERM)
        return summary

    monkeypatch.setattr(RunRecord, "write", write_under_signals)
    out = tmp_path / "run"
    code = cli.main(["simulate", str(scenario_file(tmp_path)), "--out", str(out), "--no-plots"])
    assert code == 130 and sent == ["ok"]          # the one write, of the finished run's record
    line = assert_one_line_error(capsys.readouterr().err, "interrupted by SIGTERM while the record was written",
                                 "the record is complete", "2 further signals noted, not obeyed", code=None)
    assert str(out) in line
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "ok" and summary["error"] is None
    st = status(out)
    assert st["status"] == "complete" and "cause" not in st
    assert st["stop_request"] == "SIGTERM while the record was written (noted; the record is complete)"
    results = pd.read_parquet(out / "results.parquet")
    assert results["time"].iloc[-1] == pytest.approx(1.0)           # the scenario's duration: all of it
    assert sorted(summary["files"]) == sorted(p.name for p in out.iterdir() if not p.name.startswith("."))
    assert no_hidden_leftovers(out) == []


@pytest.mark.slow
def test_a_killed_run_leaves_a_marked_folder_and_no_hidden_copy(tmp_path):
    scen = scenario_file(tmp_path, SLOW)
    out = tmp_path / "run"
    proc = start_cli(["simulate", scen, "--out", out, "--no-plots"])
    _wait_running(out, proc)
    proc.kill()
    proc.communicate(timeout=30)
    st = status(out)
    assert st["status"] == "running" and st["pid"] == proc.pid  # a dead pid: a later reader knows
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    from bench.sim.runfolder import read_status
    assert read_status(out)["status"] == "killed"
    # recognisably a (dead) run of this tool: --force may replace it
    done = run_cli(["simulate", scenario_file(tmp_path), "--out", out, "--no-plots", "--force"])
    assert done.returncode == 0, done.stderr
    assert status(out)["status"] == "complete"


def test_a_memory_error_mid_run_keeps_what_was_computed_and_marks_the_run_failed(tmp_path, monkeypatch, capsys):
    from bench import cli
    from bench.control.stack import ControlStack

    real_step = ControlStack.step
    calls = [0]

    def step_until_out_of_memory(self, *args, **kwargs):
        calls[0] += 1
        if calls[0] > 40:                       # 40 controller periods done, then the allocator gives up
            raise MemoryError()
        return real_step(self, *args, **kwargs)

    monkeypatch.setattr(ControlStack, "step", step_until_out_of_memory)
    out = tmp_path / "run"
    code = cli.main(["simulate", str(scenario_file(tmp_path)), "--out", str(out), "--no-plots"])
    line = assert_one_line_error(capsys.readouterr().err, "MemoryError", code=None)
    Path(line.split("traceback in ")[1].split()[0].rstrip(")")).unlink()
    assert code == 1 and status(out)["status"] == "failed" and "MemoryError" in status(out)["cause"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and "MemoryError" in summary["error"]
    partial = pd.read_parquet(out / "results.parquet")
    # the 40 periods the controller ran, and the sample at which the 41st failed
    assert len(partial) == 41 and partial["time"].iloc[-1] == pytest.approx(0.40)
    assert np.isfinite(partial["omega_1"]).all()


def test_an_unexpected_error_marks_the_run_failed_and_names_the_log(tmp_path, monkeypatch, capsys):
    from bench import cli
    from bench.sim import master

    def out_of_memory(*args, **kwargs):
        raise MemoryError()

    monkeypatch.setattr(master, "run", out_of_memory)
    out = tmp_path / "run"
    code = cli.main(["simulate", str(scenario_file(tmp_path)), "--out", str(out), "--no-plots"])
    err = capsys.readouterr().err
    assert code == 1
    line = assert_one_line_error(err, "MemoryError", code=None)
    log = Path(line.split("traceback in ")[1].split()[0].rstrip(")"))
    assert log.is_file() and "MemoryError" in log.read_text()
    log.unlink()
    assert status(out)["status"] == "failed" and "MemoryError" in status(out)["cause"]
    assert json.loads((out / "summary.json").read_text())["status"] == "failed"


# ---------------------------------------------------------------- item 7: up-front size estimate

@pytest.mark.parametrize("text, field", [
    ("duration = 1e7\n", "duration"),
    ("duration = 50.0\nplant_step = 1e-7\n", "plant_step"),
])
def test_an_oversized_run_is_refused_up_front(tmp_path, text, field, capsys, monkeypatch):
    out = tmp_path / "run"
    proc = call(["simulate", scenario_file(tmp_path, text), "--out", out, "--no-plots"], capsys)
    assert_one_line_error(proc, field, "--max-memory-mb", "DRILLBENCH_MAX_MEMORY_MB")
    assert not out.exists()


def test_the_size_limit_is_overridable(tmp_path, capsys, monkeypatch):
    scen = scenario_file(tmp_path)
    out = tmp_path / "run"
    monkeypatch.setenv("DRILLBENCH_MAX_MEMORY_MB", "0.01")  # 10 kB: even the 1 s run is above it
    assert_one_line_error(call(["simulate", scen, "--out", out, "--no-plots"], capsys), "MB")
    assert not out.exists()
    proc = call(["simulate", scen, "--out", out, "--no-plots", "--max-memory-mb", "100"], capsys)
    assert proc.returncode == 0, proc.stderr
    assert status(out)["status"] == "complete"


def test_rig_sim_refuses_an_oversized_campaign(tmp_path, capsys, monkeypatch):
    out = tmp_path / "runs"
    proc = call(["rig-sim", "granite", "--out", out, "--hold", "1e6"], capsys)
    assert_one_line_error(proc, "--hold", "--max-memory-mb")
    assert not out.exists()


def test_compare_refuses_an_oversized_scenario(tmp_path, capsys):
    proc = call(["compare", scenario_file(tmp_path, "duration = 1e7\n"), "--out", tmp_path / "cmp"], capsys)
    assert_one_line_error(proc, "duration", "--max-memory-mb", "DRILLBENCH_MAX_MEMORY_MB")
    assert not (tmp_path / "cmp").exists()
    # the option sets the limit as for simulate: 10 kB refuses even the 1 s scenario
    proc = call(["compare", scenario_file(tmp_path), "--out", tmp_path / "cmp", "--max-memory-mb", "0.01"], capsys)
    assert_one_line_error(proc, "duration", "MB")
    assert not (tmp_path / "cmp").exists()


# ---------------------------------------------------------------- unique folders, stale temporaries

def test_default_folders_are_unique_across_threads(tmp_path):
    """The hil and compare commands share default_run_dir with simulate: many claims, all distinct."""
    from concurrent.futures import ThreadPoolExecutor

    from bench.sim.runfolder import default_run_dir

    with ThreadPoolExecutor(8) as pool:
        folders = list(pool.map(lambda _: default_run_dir("hil-x", tmp_path / "hil-runs"), range(32)))
    assert len(set(folders)) == 32 and all(f.is_dir() and f.parent == tmp_path / "hil-runs" for f in folders)


def test_stale_temporaries_of_dead_processes_are_cleaned(tmp_path, capsys):
    """A writer killed mid-write leaves .drillbench-tmp-PID-...; the next writer there removes it, but not
    the temporaries of a process that is still alive."""
    import os
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f".drillbench-tmp-{dead.pid}-rocks.toml.abc.tmp"
    stale.write_text("half a database")
    stale_dir = tmp_path / f".drillbench-tmp-{dead.pid}-replaced-run"
    stale_dir.mkdir()
    alive = tmp_path / f".drillbench-tmp-{os.getppid()}-rocks.toml.def.tmp"
    alive.write_text("someone else's write in progress")
    user = tmp_path / ".drillbench-notes"
    user.write_text("not ours")
    assert call(["simulate", scenario_file(tmp_path), "--out", tmp_path / "run", "--no-plots"], capsys).returncode == 0
    assert not stale.exists() and not stale_dir.exists()
    assert alive.exists() and user.exists()


@pytest.mark.parametrize("record_status, marker_status", [("ok", "complete"), ("stopped", "complete"),
                                                          ("failed", "failed"), ("interrupted", "interrupted")])
def test_the_marker_of_a_run_record_folder_follows_the_record_status(tmp_path, record_status, marker_status):
    """Every command writes through RunRecord.write inside runfolder.run_folder: the marker says how it ended."""
    from bench.sim.record import RunRecord
    from bench.sim.runfolder import run_folder
    from bench.sim.scenario import parse_scenario

    scenario = parse_scenario({"duration": 1.0})
    out = tmp_path / "run"
    with run_folder(out) as folder:
        assert status(folder)["status"] == "running"
        RunRecord(scenario=scenario, status=record_status, error=None if record_status == "ok" else "why",
                  setup={"mode": "hil"}).write(folder, make_plots=False)
    st = status(out)
    assert st["status"] == marker_status
    assert st.get("cause") == ("why" if marker_status != "complete" else None)


def test_a_simulation_error_from_inside_the_stack_closes_the_fmu_and_keeps_the_computed_part(monkeypatch):
    # not one of the master's own checks: an error the control stack raises mid-run
    from bench.control.stack import ControlStack
    from bench.errors import SimulationError
    from bench.fmu import runtime
    from bench.sim import master
    from bench.sim.scenario import load_scenario

    real_step, calls, slaves = ControlStack.step, [0], []
    real_init = runtime.Slave.__init__

    def step(self, *args, **kwargs):
        calls[0] += 1
        if calls[0] > 30:
            raise SimulationError("observer: estimate went non-finite")
        return real_step(self, *args, **kwargs)

    def init(self, *args, **kwargs):
        real_init(self, *args, **kwargs)
        slaves.append(self)

    monkeypatch.setattr(ControlStack, "step", step)
    monkeypatch.setattr(runtime.Slave, "__init__", init)
    with pytest.raises(SimulationError, match="non-finite") as info:
        master.run(load_scenario("paper"), progress=False)
    assert slaves and slaves[0]._component is None            # the FMU instance was freed
    assert info.value.has_partial and len(info.value.partial) == 31
