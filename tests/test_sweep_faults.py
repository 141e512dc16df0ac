"""Sweeps on a cluster that loses a part of itself mid-sweep, and the cluster kept alive across sweeps.

A real ``dask scheduler`` and ``dask worker`` processes are started here (on 127.0.0.1, killed in the
fixture's ``finally``); the sweep runs through the command line in this process, and a hook on the result
store kills a worker or the scheduler with SIGKILL right after the first results arrive, while the other
tasks run. The expectation is independent of the engine: a fresh sweep of the same spec on a LocalCluster,
compared per case id, bit for bit.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq
import pytest
from test_sweep_safety import BASE as SAFETY_BASE

from bench.batch import cluster as cluster_mod
from bench.batch import results as results_mod
from bench.batch.run_case import resolve_cases
from bench.batch.spec import load_spec
from bench.cli import main

REPO = Path(__file__).resolve().parents[1]
START_TIMEOUT_S = 180.0   # a fresh interpreter importing distributed, on a loaded 2-core machine

# Cases of a few tenths of a second (a 120 s run of the soft string): a task of the default batching holds
# two of them, so a worker killed after the first results is in the middle of one.
BASE = (SAFETY_BASE.format(kind="pi").replace('name = "short-soft"', 'name = "long-soft"')
        .replace("duration = 3.0", "duration = 120.0"))

SPEC = """
scenario = "base.toml"
[grid]
"controller.kind" = ["pi", "adaptive"]
"setpoint.change[0].value" = [1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5]
"""


def env():
    return {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}


@pytest.fixture(scope="module")
def spec_path(tmp_path_factory):
    folder = tmp_path_factory.mktemp("spec")
    (folder / "base.toml").write_text(BASE)
    (folder / "spec.toml").write_text(SPEC)
    return folder / "spec.toml"


@pytest.fixture(scope="module")
def fresh(spec_path, tmp_path_factory):
    """The reference: the same spec swept on a fresh LocalCluster, indexed by case id."""
    out = tmp_path_factory.mktemp("fresh") / "out"
    assert main(["sweep", str(spec_path), "--out", str(out), "--workers", "2", "--quiet"]) == 0
    return pd.read_parquet(out / "cases.parquet").set_index("case_id").sort_index()


def case_ids(spec_path) -> set:
    spec = load_spec(spec_path)
    return {c.case_id for c in resolve_cases(spec.scenario, spec.cases())}


class Cluster:
    """A ``dask scheduler`` and ``n`` single-threaded ``dask worker`` processes without nannies (a killed
    worker stays dead), all on 127.0.0.1; ``kill_all`` ends every one of them."""

    def __init__(self, folder: Path, n: int, scheduler_env=None):
        self.file = folder / "scheduler.json"
        self.processes: list = []
        self.scheduler = self._start([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                                      "--port", "0", "--no-dashboard", "--scheduler-file", str(self.file)],
                                     scheduler_env)
        deadline = time.monotonic() + START_TIMEOUT_S
        while not self.file.is_file() or not self.file.read_text().strip().endswith("}"):
            assert self.scheduler.poll() is None, "the scheduler exited while starting"
            assert time.monotonic() < deadline, "the scheduler wrote no scheduler file"
            time.sleep(0.05)
        self.address = json.loads(self.file.read_text())["address"]
        self.workers = [self._start([sys.executable, "-m", "distributed.cli.dask_worker", "--scheduler-file",
                                     str(self.file), "--nworkers", "1", "--nthreads", "1", "--no-nanny",
                                     "--host", "127.0.0.1", "--no-dashboard"]) for _ in range(n)]
        from distributed import Client
        self.client = Client(self.address, timeout=START_TIMEOUT_S, set_as_default=False)
        self.client.wait_for_workers(n, timeout=START_TIMEOUT_S)
        self.pid_of = self.client.run(os.getpid)   # worker address -> its process id

    def _start(self, cmd, extra_env=None):
        process = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                   env={**env(), **(extra_env or {})})
        self.processes.append(process)
        return process

    def busy_worker(self):
        """(address, Popen) of a worker that is running a task now."""
        pids = {p.pid: p for p in self.workers}
        for address, keys in self.client.processing().items():
            if keys and self.pid_of.get(address) in pids:
                return address, pids[self.pid_of[address]]
        raise AssertionError("no worker is running a task")

    def kill_all(self):
        try:
            self.client.close(timeout=5)
        except Exception:  # noqa: BLE001 - a scheduler killed by the test: nothing to close cleanly
            pass
        for process in self.processes:
            if process.poll() is None:
                process.kill()
        for process in self.processes:
            process.wait(timeout=60)


@pytest.fixture
def make_cluster(tmp_path):
    started = []

    def make(n, name="cluster", scheduler_env=None):
        folder = tmp_path / f"{name}-{len(started)}"
        folder.mkdir()
        c = Cluster.__new__(Cluster)
        started.append(c)
        c.processes = []
        try:
            Cluster.__init__(c, folder, n, scheduler_env)
        except BaseException:
            c.kill_all()
            raise
        return c

    try:
        yield make
    finally:
        for c in started:
            c.kill_all()


def on_first_results(monkeypatch, action):
    """Call ``action()`` once, right after the first results of the sweep reach the result store."""
    original = results_mod.ResultStore.add
    calls = []

    def add(self, results):
        original(self, results)
        if not calls:
            calls.append(len(results))
            action()

    monkeypatch.setattr(results_mod.ResultStore, "add", add)
    return calls


def assert_equal_per_case(frame: pd.DataFrame, fresh: pd.DataFrame):
    mine = frame.set_index("case_id").sort_index()
    pd.testing.assert_frame_equal(mine, fresh.loc[mine.index], check_exact=True)


def test_a_worker_killed_mid_sweep_its_cases_run_elsewhere_once_each(spec_path, fresh, make_cluster, tmp_path,
                                                                     monkeypatch, capsys):
    cluster = make_cluster(2)
    killed = []

    def kill_a_busy_worker():
        address, process = cluster.busy_worker()
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=60)
        killed.append(address)

    calls = on_first_results(monkeypatch, kill_a_busy_worker)
    out = tmp_path / "out"
    assert main(["sweep", str(spec_path), "--scheduler-file", str(cluster.file), "--out", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert calls and killed, "the hook did not run"
    assert "1 Dask worker(s) left the cluster during the sweep (1 unexpectedly)" in err, err
    engine = json.loads((out / "sweep.json").read_text())["engine"]
    assert engine["workers_lost"] == 1 and engine["workers_lost_unexpectedly"] == 1
    assert engine["tasks_rerun"] >= 1   # the killed worker was running a task when it died
    assert f"{engine['tasks_rerun']} task(s) they held ran again on other workers" in err
    frame = pd.read_parquet(out / "cases.parquet")
    assert frame["case_id"].is_unique
    assert set(frame["case_id"]) == case_ids(spec_path)
    assert (frame["status"] == "ok").all()
    assert_equal_per_case(frame, fresh)


def test_on_the_local_cluster_a_killed_worker_is_replaced_and_its_cases_run_once(spec_path, fresh, tmp_path,
                                                                                monkeypatch, capsys):
    from distributed import default_client

    killed = []

    def kill_a_busy_worker():   # the sweep's own client: the LocalCluster's, this process's default
        client = default_client()
        pids = client.run(os.getpid)
        address = next(a for a, keys in client.processing().items() if keys)
        os.kill(pids[address], signal.SIGKILL)   # the worker process; its nanny starts a new one
        killed.append(address)

    on_first_results(monkeypatch, kill_a_busy_worker)
    out = tmp_path / "out"
    assert main(["sweep", str(spec_path), "--workers", "2", "--out", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert killed and "1 Dask worker(s) left the cluster during the sweep (1 unexpectedly)" in err, err
    frame = pd.read_parquet(out / "cases.parquet")
    assert frame["case_id"].is_unique and set(frame["case_id"]) == case_ids(spec_path)
    assert_equal_per_case(frame, fresh)


def test_a_task_whose_workers_die_more_often_than_allowed_fails_naming_it_and_the_rest_run_once(
        spec_path, fresh, make_cluster, tmp_path, monkeypatch, capsys):
    # allowed-failures = 0: the first worker that dies under a task fails that task (KilledWorker)
    cluster = make_cluster(2, scheduler_env={"DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0"})
    held = []

    def kill_a_busy_worker():
        address, process = cluster.busy_worker()
        held.extend(cluster.client.processing()[address])
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=60)

    on_first_results(monkeypatch, kill_a_busy_worker)
    out = tmp_path / "out"
    assert main(["sweep", str(spec_path), "--scheduler-file", str(cluster.file), "--out", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "1 Dask worker(s) left the cluster during the sweep (1 unexpectedly)" in err, err
    frame = pd.read_parquet(out / "cases.parquet")
    assert frame["case_id"].is_unique and set(frame["case_id"]) == case_ids(spec_path)
    failed = frame[frame["status"] == "failed"]
    assert len(failed) >= 1 and failed["error"].str.contains("KilledWorker").all()
    # the killed worker's tasks: the one it was running failed; any others it held ran elsewhere
    assert len(failed) <= 2 * len(held)
    assert_equal_per_case(frame[frame["status"] == "ok"], fresh)


def test_a_lost_scheduler_keeps_the_finished_cases_and_resume_on_a_new_one_completes_them(
        spec_path, fresh, make_cluster, tmp_path, monkeypatch, capfd):
    # capfd, not capsys: distributed logs to the stderr it found at import, which capsys does not see
    capsys = capfd
    first = make_cluster(2, "first")
    first.client.close()   # the test's own client would log its reconnect attempts on the stderr checked here

    def kill_the_scheduler():
        first.scheduler.send_signal(signal.SIGKILL)
        first.scheduler.wait(timeout=60)

    calls = on_first_results(monkeypatch, kill_the_scheduler)
    out = tmp_path / "out"
    assert main(["sweep", str(spec_path), "--scheduler-file", str(first.file), "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert calls, "the hook did not run"
    lines = [line for line in err.strip().splitlines() if line.startswith("drillbench")]
    assert "Traceback" not in err and len(lines) == 1, err
    line = lines[0]
    assert line.startswith(f"drillbench sweep: error: lost the Dask scheduler at {first.address}"), line
    assert "--resume" in line and str(out / "cases.parquet") in line
    # the finished cases are on disk, in a valid file, and they are the fresh sweep's numbers
    partial = pd.read_parquet(out / "cases.parquet")
    assert calls[0] <= len(partial) < len(case_ids(spec_path))
    assert partial["case_id"].is_unique and (partial["status"] == "ok").all()
    assert_equal_per_case(partial, fresh)
    assert pq.read_schema(out / "cases.parquet").metadata[results_mod.CODE_KEY]
    summary = json.loads((out / "sweep.json").read_text())
    assert summary["engine"]["scheduler_lost"] is True and summary["counts"]["done"] == len(partial)
    first.kill_all()

    monkeypatch.undo()
    second = make_cluster(2, "second")
    assert main(["sweep", str(spec_path), "--scheduler-file", str(second.file), "--out", str(out), "--resume",
                 "--quiet"]) == 0
    assert f"{len(partial)} already in {out}" in capsys.readouterr().err
    frame = pd.read_parquet(out / "cases.parquet")
    assert frame["case_id"].is_unique and set(frame["case_id"]) == case_ids(spec_path)
    assert_equal_per_case(frame, fresh)
    assert len(frame) == len(fresh)


# --- the cluster kept alive --------------------------------------------------------------------------------

def _alive(pid) -> bool:
    try:
        return bool(Path(f"/proc/{pid}/cmdline").read_bytes())   # a zombie's is empty
    except OSError:
        return False


@pytest.fixture
def cluster_dir(tmp_path, monkeypatch):
    """A private default cluster folder; every process a `cluster start` in it left is killed at the end."""
    folder = tmp_path / "state"
    monkeypatch.setenv(cluster_mod.CLUSTER_DIR_ENV, str(folder))
    try:
        yield folder
    finally:
        state = cluster_mod._read_state(folder) or {}
        for pid in (state.get("pids") or {}).values():
            if isinstance(pid, int) and _alive(pid):
                try:
                    os.killpg(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass


def http_servers(client) -> list:
    """(host, port) of the HTTP server of the client's scheduler and of each of its workers."""
    def http_server(dask_scheduler=None, dask_worker=None):    # local: sent to the processes by value
        server = (dask_scheduler or dask_worker).http_server
        return server.address, server.port

    return [client.run_on_scheduler(http_server), *client.run(http_server).values()]


# the pages a Dask scheduler or worker serves by default, dashboard or not
DASK_PAGES = ("/info/main/workers.html", "/json/identity.json", "/health", "/metrics", "/statics/dask-logo.svg",
              "/proxy/8786/127.0.0.1/status")


def assert_no_http_pages(servers):
    """Every (host, port) listens on the loopback interface only and answers every default page with 404."""
    import urllib.error
    import urllib.request

    assert servers
    for host, port in servers:
        assert host == "127.0.0.1", (host, port)
        for page in DASK_PAGES:
            with pytest.raises(urllib.error.HTTPError) as refused:
                urllib.request.urlopen(f"http://127.0.0.1:{port}{page}", timeout=10)
            refused.value.close()                  # the error holds the response open
            assert refused.value.code == 404, (port, page, refused.value.code)


def test_a_sweeps_local_cluster_serves_no_http_page_and_keeps_off_port_8787():
    # a web page in the user's browser could read a Dask scheduler's info and JSON pages through DNS
    # rebinding; the sweeps need only its TCP protocol. 8787 held by someone else: no warning, no conflict
    import socket
    import warnings

    from bench.batch.engine import dask_client

    with socket.socket() as other, warnings.catch_warnings():
        warnings.simplefilter("error")             # "Port 8787 is already in use" would be one
        try:
            other.bind(("127.0.0.1", 8787))
            other.listen()
        except OSError:
            pass                                   # already taken by something else: the same situation
        with dask_client(workers=1) as (client, info):
            assert info["local_cluster"]
            http = http_servers(client)
            assert http[0][1] != 8787
            assert_no_http_pages(http)


def test_a_worker_that_does_not_start_in_time_is_an_error_and_leaves_no_process(monkeypatch):
    # a worker process that hangs while it starts (see bench.batch.engine.worker_start_method) ends the
    # cluster start with one error after the timeout, instead of a sweep that waits for ever
    import multiprocessing

    from bench.batch import engine

    monkeypatch.setattr(engine, "WORKER_START_TIMEOUT_SECONDS", 0.001)     # no worker starts that fast
    with pytest.raises(engine.EngineError, match=r"a worker process did not start within 0\.001 s"):
        with engine.dask_client(workers=1):
            pass
    deadline = time.monotonic() + 30
    while multiprocessing.active_children() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not multiprocessing.active_children()


def test_cluster_start_status_stop_and_sweeps_on_it(spec_path, fresh, cluster_dir, tmp_path, capsys):
    assert main(["cluster", "status"]) == 1
    assert "no cluster" in capsys.readouterr().out
    assert main(["cluster", "start", "--workers", "2"]) == 0
    out = capsys.readouterr().out
    default = cluster_dir / "scheduler.json"
    address = json.loads(default.read_text())["address"]
    assert address.startswith("tcp://127.0.0.1:") and address in out and str(default) in out
    assert (cluster_dir.stat().st_mode & 0o777) == 0o700
    state = json.loads((cluster_dir / "cluster.json").read_text())
    pids = [state["pids"]["scheduler"], state["pids"]["workers"]]
    assert all(_alive(p) for p in pids)
    # the scheduler and the workers listen on the loopback interface only
    from distributed import Client
    with Client(address, timeout=30, set_as_default=False) as client:
        workers = client.scheduler_info()["workers"]
        http = http_servers(client)
    assert len(workers) == 2 and all(w.startswith("tcp://127.0.0.1:") for w in workers)
    assert_no_http_pages(http)

    assert main(["cluster", "start"]) == 2   # one cluster per scheduler file
    assert "already running" in capsys.readouterr().err
    assert main(["cluster", "status"]) == 0
    assert f"running: scheduler {address}, 2 worker(s)" in capsys.readouterr().out

    # two sweeps on it without naming it: the default file is used, and said so; the same workers serve both
    for name in ("one", "two"):
        assert main(["sweep", str(spec_path), "--out", str(tmp_path / name), "--quiet"]) == 0
        assert f"on the kept-alive cluster at {address}" in capsys.readouterr().err
        summary = json.loads((tmp_path / name / "sweep.json").read_text())
        assert summary["engine"]["scheduler"] == address and summary["engine"]["local_cluster"] is False
        assert_equal_per_case(pd.read_parquet(tmp_path / name / "cases.parquet"), fresh)
    assert main(["check", str(REPO / "data" / "scenarios" / "stick-slip.toml"), "--scheduler-file", str(default)]) == 0
    # --workers asks for a fresh local cluster
    assert main(["sweep", str(spec_path), "--out", str(tmp_path / "local"), "--workers", "1", "--quiet"]) == 0
    assert "kept-alive" not in capsys.readouterr().err
    assert json.loads((tmp_path / "local" / "sweep.json").read_text())["engine"]["local_cluster"] is True

    assert main(["cluster", "stop"]) == 0
    assert "cluster stopped" in capsys.readouterr().out
    assert not default.exists() and not (cluster_dir / "cluster.json").exists()
    deadline = time.monotonic() + 60
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(_alive(p) for p in pids)
    assert main(["cluster", "stop"]) == 2
    assert "no cluster to stop" in capsys.readouterr().err


def test_a_stale_scheduler_file_is_an_error_when_named_and_a_note_when_it_is_the_default(spec_path, cluster_dir,
                                                                                          tmp_path, capsys):
    import socket
    with socket.socket() as s:   # a port where nothing listens once the socket is closed
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cluster_dir.mkdir(mode=0o700)
    stale = cluster_dir / "scheduler.json"
    stale.write_text(json.dumps({"address": f"tcp://127.0.0.1:{port}"}))
    capsys.readouterr()
    assert main(["sweep", str(spec_path), "--scheduler-file", str(stale), "--out", str(tmp_path / "a"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"scheduler file {stale} names tcp://127.0.0.1:{port}, where no Dask scheduler answers" in err
    assert not (tmp_path / "a").exists()
    # the default file: a note, then a fresh local cluster
    assert main(["sweep", str(spec_path), "--out", str(tmp_path / "b"), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert f"scheduler file {stale} names tcp://127.0.0.1:{port}, where no scheduler answers" in err
    assert "running on a local cluster" in err
    assert main(["cluster", "status"]) == 1
    assert "not running" in capsys.readouterr().out
    assert main(["cluster", "stop"]) == 0 and not stale.exists()
    assert main(["sweep", str(spec_path), "--scheduler", "tcp://127.0.0.1:1", "--scheduler-file", str(stale),
                 "--out", str(tmp_path / "c"), "--quiet"]) == 2
    assert "not both" in capsys.readouterr().err
