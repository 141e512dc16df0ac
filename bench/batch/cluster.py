"""A local Dask cluster kept alive across sweeps: ``drillbench cluster start|status|stop`` (bench/cli/cluster.py).

``start_cluster`` launches a ``dask scheduler`` and a ``dask worker`` process (``--nworkers N``, one
thread each) as detached sessions of their own, so they outlive the command; they listen on 127.0.0.1
only. The scheduler writes Dask's scheduler file (``scheduler.json``, its address; usable by ``dask
worker --scheduler-file`` and ``Client(scheduler_file=)``); beside it ``cluster.json`` records the two
process ids, the worker count, the start time and the log file, which ``cluster_status`` and
``stop_cluster`` read. Both files live in the cluster folder (``cluster_dir``), private to the user
(mode 0700).

``sweep`` and ``check`` run on that cluster when given ``--scheduler-file``, and by default when the
default folder's scheduler answers (``resolve_scheduler``); a scheduler file whose scheduler is gone is
an error when named, and a note plus the local cluster when it is only the default.

Security: a Dask scheduler runs whatever a connected client submits, without authentication. Bound to
127.0.0.1, only processes on this machine can reach it, but every local user can; on a shared machine
the kept-alive cluster is as open to them as the user's own shell (docs/sweeps.md).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from ..errors import DrillbenchError
from ..util.atomic import write_json

__all__ = ["ClusterError", "cluster_dir", "cluster_status", "default_scheduler_file", "resolve_scheduler",
           "scheduler_address", "start_cluster", "stop_cluster"]

CLUSTER_DIR_ENV = "DRILLBENCH_CLUSTER_DIR"
SCHEDULER_FILE = "scheduler.json"
STATE_FILE = "cluster.json"
LOG_FILE = "cluster.log"
HOST = "127.0.0.1"
# Seconds for the scheduler to write its file and for the workers to register: each is a fresh interpreter
# importing distributed (and the workers the simulation path), seconds on a loaded 2-core machine.
START_TIMEOUT_SECONDS = 120.0
# Seconds a worker whose scheduler is gone waits for it before it exits (dask worker --death-timeout): an
# orphaned worker does not linger after its scheduler was killed.
WORKER_DEATH_TIMEOUT_SECONDS = 60
STOP_TIMEOUT_SECONDS = 30.0


class ClusterError(DrillbenchError):
    """A kept-alive cluster could not be started, found or stopped."""


def cluster_dir() -> Path:
    """Where the kept-alive cluster's files live: ``$DRILLBENCH_CLUSTER_DIR``, else
    ``$XDG_RUNTIME_DIR/drillbench`` (per-user, in memory, emptied at logout), else
    ``$XDG_STATE_HOME/drillbench`` (default ``~/.local/state/drillbench``)."""
    if os.environ.get(CLUSTER_DIR_ENV):
        return Path(os.environ[CLUSTER_DIR_ENV])
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    if runtime and Path(runtime).is_dir():
        return Path(runtime) / "drillbench"
    state = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(state) / "drillbench"


def default_scheduler_file() -> Path:
    """The scheduler file ``drillbench cluster start`` writes by default (``cluster_dir() / scheduler.json``)."""
    return cluster_dir() / SCHEDULER_FILE


def scheduler_address(scheduler_file: Path) -> str:
    """The address in a Dask scheduler file (``ClusterError`` naming the file when it has none)."""
    path = Path(scheduler_file)
    try:
        address = json.loads(path.read_text(encoding="utf-8")).get("address")
    except FileNotFoundError:
        raise ClusterError(f"scheduler file {path} does not exist (start a cluster with `drillbench cluster "
                           "start`)") from None
    except (OSError, ValueError, AttributeError) as exc:
        raise ClusterError(f"scheduler file {path} is not a Dask scheduler file ({type(exc).__name__}: {exc})"
                           ) from None
    if not isinstance(address, str) or not address:
        raise ClusterError(f"scheduler file {path} names no scheduler address")
    return address


def _alive(address: str) -> bool:
    from .engine import EngineError, probe_scheduler
    try:
        probe_scheduler(address)
    except EngineError:
        return False
    return True


def resolve_scheduler(scheduler: str | None, scheduler_file, workers: int | None, note=None) -> str | None:
    """The scheduler address a sweep or check runs on; None for a fresh local cluster.

    - ``scheduler`` (``--scheduler``): that address; with ``scheduler_file`` too it is an error.
    - ``scheduler_file`` (``--scheduler-file``): the address in it, which must answer (an error naming the
      file otherwise).
    - neither, and no ``workers`` (``--workers`` asks for a local cluster): the default scheduler file's
      address when that file exists and its scheduler answers (``note`` says so); a default file whose
      scheduler is gone is reported by ``note`` and the local cluster is used.
    """
    note = note or (lambda text: None)
    if scheduler and scheduler_file:
        raise ClusterError("give --scheduler or --scheduler-file, not both")
    if scheduler:
        return scheduler
    if scheduler_file:
        address = scheduler_address(Path(scheduler_file))
        if not _alive(address):
            raise ClusterError(f"scheduler file {scheduler_file} names {address}, where no Dask scheduler answers "
                               "(stopped or killed?); `drillbench cluster start` starts one")
        return address
    if workers is not None:
        return None
    default = default_scheduler_file()
    if not default.is_file():
        return None
    try:
        address = scheduler_address(default)
    except ClusterError as exc:
        note(f"{exc}; running on a local cluster")
        return None
    if not _alive(address):
        note(f"the kept-alive cluster's scheduler file {default} names {address}, where no scheduler answers "
             "(`drillbench cluster stop` removes the file); running on a local cluster")
        return None
    note(f"on the kept-alive cluster at {address} (scheduler file {default}; --workers N runs a local "
         "cluster instead, `drillbench cluster stop` ends it)")
    return address


def _read_state(folder: Path) -> dict | None:
    try:
        state = json.loads((folder / STATE_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return state if isinstance(state, dict) else None


def _ours(pid, scheduler_file: Path) -> bool:
    """Whether process ``pid`` still is one this cluster started: alive and naming its scheduler file on
    its command line (a recycled pid belongs to some other program and is never signalled)."""
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return False
    return os.fsencode(str(scheduler_file)) in cmdline


def _private_dir(folder: Path) -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    except OSError as exc:
        raise ClusterError(f"cannot create the cluster folder {folder}: {exc.strerror or exc}") from None
    info = folder.stat()
    if info.st_uid != os.getuid():
        raise ClusterError(f"the cluster folder {folder} belongs to another user (uid {info.st_uid})")


def start_cluster(workers: int | None = None, scheduler_file=None, timeout_s: float = START_TIMEOUT_SECONDS) -> dict:
    """Start a detached local scheduler and ``workers`` single-threaded worker processes.

    Parameters
    ----------
    workers : int, optional
        Worker processes (default: the core count).
    scheduler_file : path, optional
        Where the scheduler writes its address (default: ``default_scheduler_file()``); ``cluster.json``
        and ``cluster.log`` go beside it.
    timeout_s : float
        Seconds to wait for the scheduler file and for every worker to register.

    Returns
    -------
    dict
        What ``cluster.json`` holds: address, scheduler_file, pids, workers, started, log.

    Raises
    ------
    ClusterError
        A live cluster already uses that scheduler file, or the processes did not come up in time (they
        are then stopped; their log names why).
    """
    from .engine import default_workers

    n = default_workers() if workers is None else workers
    if n < 1:
        raise ClusterError(f"--workers must be at least 1 (got {n})")
    path = Path(scheduler_file) if scheduler_file else default_scheduler_file()
    path = path.absolute()
    folder = path.parent
    _private_dir(folder)
    if path.exists():
        status = cluster_status(path)
        if status["alive"]:
            raise ClusterError(f"a cluster is already running at {status['address']} (scheduler file {path}); "
                               "`drillbench cluster stop` ends it")
        _remove(path, folder)
    log_path = folder / LOG_FILE
    from .engine import NO_HTTP_ROUTES_ENV

    env = {**os.environ, "PYTHONUNBUFFERED": "1", **NO_HTTP_ROUTES_ENV}
    with open(log_path, "ab") as log:
        os.chmod(log_path, 0o600)

        def detached(cmd):  # a session of its own: no terminal's Ctrl-C, its pid is its process group's id
            return subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=log, env=env,
                                    start_new_session=True, close_fds=True)

        scheduler = detached([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", HOST, "--port", "0",
                              "--no-dashboard", "--dashboard-address", f"{HOST}:0", "--scheduler-file", str(path)])
        state = {"scheduler_file": str(path), "address": None, "workers": n, "log": str(log_path),
                 "pids": {"scheduler": scheduler.pid, "workers": None}, "started": time.time()}
        write_json(folder / STATE_FILE, state)
        try:
            address = _wait_for_file(path, scheduler, timeout_s, log_path)
            worker = detached([sys.executable, "-m", "distributed.cli.dask_worker", "--scheduler-file", str(path),
                               "--nworkers", str(n), "--nthreads", "1", "--host", HOST, "--no-dashboard",
                               "--dashboard-address", f"{HOST}:0",
                               "--death-timeout", str(WORKER_DEATH_TIMEOUT_SECONDS),
                               "--preload", "bench.batch.worker_setup"])
            state.update(address=address, pids={"scheduler": scheduler.pid, "workers": worker.pid})
            write_json(folder / STATE_FILE, state)
            _wait_for_workers(address, n, worker, timeout_s, log_path)
        except BaseException:
            stop_cluster(path)
            raise
    return state


def _wait_for_file(path: Path, process, timeout_s: float, log_path: Path) -> str:
    """The scheduler's address once it has written its file (polled: a file written by another process)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise ClusterError(f"the scheduler exited with status {process.returncode} while starting (log: {log_path})")
        if path.is_file():
            try:
                return scheduler_address(path)
            except ClusterError:  # being written
                pass
        time.sleep(0.05)
    raise ClusterError(f"the scheduler wrote no scheduler file {path} within {timeout_s:g} s (log: {log_path})")


def _wait_for_workers(address: str, n: int, process, timeout_s: float, log_path: Path) -> None:
    from distributed import Client

    with Client(address, timeout=timeout_s) as client:
        deadline = time.monotonic() + timeout_s
        while len(client.nthreads()) < n:
            if process.poll() is not None:
                raise ClusterError(f"the workers exited with status {process.returncode} while starting "
                                   f"(log: {log_path})")
            if time.monotonic() > deadline:
                raise ClusterError(f"{len(client.nthreads())} of {n} workers registered within {timeout_s:g} s "
                                   f"(log: {log_path})")
            try:
                client.wait_for_workers(n, timeout=1.0)
            except TimeoutError:
                continue


def cluster_status(scheduler_file=None) -> dict:
    """What is known of the cluster of ``scheduler_file`` (default: the default one).

    Returns
    -------
    dict
        ``scheduler_file``, ``exists`` (the file is there), ``address``, ``alive`` (a scheduler answers
        there), ``workers`` and ``threads`` (registered now; None when not alive), ``pids``, ``started``
        (epoch seconds) and ``log`` from ``cluster.json`` when it was started by ``start_cluster``.
    """
    path = (Path(scheduler_file) if scheduler_file else default_scheduler_file()).absolute()
    state = _read_state(path.parent) or {}
    if state.get("scheduler_file") != str(path):
        state = {}
    out: dict = {"scheduler_file": str(path), "exists": path.is_file(), "address": None, "alive": False,
           "workers": None, "threads": None, "pids": state.get("pids"), "started": state.get("started"),
           "log": state.get("log")}
    if not out["exists"]:
        return out
    try:
        out["address"] = scheduler_address(path)
    except ClusterError:
        return out
    out["alive"] = _alive(out["address"])
    if out["alive"]:
        from distributed import Client
        try:
            with Client(out["address"], timeout=5) as client:
                nthreads = client.nthreads()
            out["workers"], out["threads"] = len(nthreads), sum(nthreads.values())
        except (OSError, TimeoutError):
            out["alive"] = False
    return out


def stop_cluster(scheduler_file=None, timeout_s: float = STOP_TIMEOUT_SECONDS) -> dict:
    """Stop the cluster of ``scheduler_file`` (default: the default one) and remove its files.

    The scheduler is asked to shut down (it closes its workers); the process groups of the processes
    recorded in ``cluster.json`` (a worker process and the worker processes it spawned) that still exist
    after ``timeout_s`` get SIGTERM, then after as long again SIGKILL. Only groups whose leader still
    named this scheduler file on its command line when the stop began are waited for and signalled; the
    call returns when they are all gone.

    Returns
    -------
    dict
        ``cluster_status`` before the stop, plus ``killed`` (process ids that had to be signalled).

    Raises
    ------
    ClusterError
        Neither a scheduler file nor a recorded process: nothing to stop.
    """
    path = (Path(scheduler_file) if scheduler_file else default_scheduler_file()).absolute()
    status = cluster_status(path)
    pids = status.get("pids") or {}
    recorded = [p for p in (pids.get("workers"), pids.get("scheduler")) if isinstance(p, int) and _ours(p, path)]
    if not status["exists"] and not recorded:
        raise ClusterError(f"no cluster to stop: {path} does not exist")
    if status["alive"]:
        from distributed import Client
        try:
            with Client(status["address"], timeout=5) as client:
                client.shutdown()
        except Exception:  # noqa: BLE001 - a scheduler that went away meanwhile: the signals below
            pass
    # each recorded process leads its own process group (start_new_session), and a group id is not reused
    # while any member lives: a group that still exists after its leader was verified is this cluster's
    # (a worker process, its spawned worker children, their resource tracker)
    killed: list = []
    for sig in (None, signal.SIGTERM, signal.SIGKILL):
        if sig is not None:
            for pgid in recorded:
                try:
                    os.killpg(pgid, sig)
                except ProcessLookupError:
                    continue
                if pgid not in killed:
                    killed.append(pgid)
        deadline = time.monotonic() + timeout_s
        while any(map(_group_exists, recorded)) and time.monotonic() < deadline:
            time.sleep(0.05)
        if not any(map(_group_exists, recorded)):
            break
    _remove(path, path.parent)
    return {**status, "killed": killed}


def _group_exists(pgid: int) -> bool:
    """Whether process group ``pgid`` has a member; its leader is reaped first when it is a child of this
    process (a cluster started and stopped in one process), so an exited leader does not linger as a zombie."""
    try:
        os.waitpid(pgid, os.WNOHANG)
    except ChildProcessError:  # not this process's child (the usual case: `cluster start` has exited)
        pass
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # cannot be ours
        return False
    return True


def _remove(path: Path, folder: Path) -> None:
    path.unlink(missing_ok=True)
    state = _read_state(folder)
    if state is not None and state.get("scheduler_file") == str(path):
        (folder / STATE_FILE).unlink(missing_ok=True)
