"""Running cases on Dask distributed: a LocalCluster of worker processes by default, or an existing cluster.

Cases go to the workers in batches (one task runs several cases in a row), so the engine's fixed cost per
task (docs/results.md) stays small against the cases it runs. Results come back as the batches finish and are
handed to ``on_results`` at once, so a caller can store them incrementally; Ctrl-C cancels what is still
queued and leaves every finished case with the caller.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import sys
import time

from ..errors import DrillbenchError
from .run_case import run_batch


class EngineError(DrillbenchError, RuntimeError):
    """The Dask cluster could not be started or reached."""


def default_workers() -> int:
    """The machine's core count (one single-threaded worker process per core)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


# Seconds to wait for an external scheduler to answer: distributed retries a refused or unanswered
# connection until its timeout, so this is how long a wrong --scheduler address takes to be reported.
CONNECT_TIMEOUT_SECONDS = 3.0
# Seconds to wait for the first worker of an external scheduler that has none yet.
WORKER_WAIT_SECONDS = 30.0


START_METHOD_KEY = "distributed.worker.multiprocessing-method"
#: seconds a LocalCluster worker process has to start (the nanny's ``death_timeout``) before the cluster
#: start fails with an EngineError, instead of waiting for ever on a worker that hangs while it starts
#: (a forked child can: see worker_start_method)
WORKER_START_TIMEOUT_SECONDS = 60.0


def worker_start_method() -> str:
    """How the LocalCluster starts its worker processes: ``fork`` on Linux, unless Dask is configured
    otherwise (``DASK_DISTRIBUTED__WORKER__MULTIPROCESSING_METHOD`` or a dask config file).

    Dask's default, ``spawn``, starts each worker as a fresh interpreter that imports distributed and
    the simulation path again: a cluster start takes several times as long as a forked one
    (docs/sweeps.md). A forked worker starts as a copy of this process with one thread;
    a case builds everything it runs (FMU instance, controller) inside the task, so whatever else this
    process holds (``drillbench sweep``: nothing but imported modules; a notebook: perhaps FMU instances
    of its own) is never touched by a worker. Off Linux (macOS and Windows spawn by default) Dask's
    setting is kept.

    A lock that another thread of this process holds at the fork stays held in the child: distributed
    forks from a helper thread while its event loop thread runs, and a child whose first write meets a
    stream's lock held that way hangs. The command line keeps distributed's logging silent while the
    cluster starts, so its threads do not write then; a process whose threads write to a stream during a
    cluster start (a notebook's, the test suite with distributed's logs on) can meet it, and the start
    then fails after ``WORKER_START_TIMEOUT_SECONDS`` instead of hanging (docs/sweeps.md).
    """
    import dask

    configured = dask.config.get(START_METHOD_KEY, "spawn")
    if configured != "spawn" or not sys.platform.startswith("linux"):
        return configured
    return "fork"


def _tcp_host_port(address: str):
    """(host, port) of a ``tcp://HOST:PORT`` or bare ``HOST:PORT`` address; None for other schemes
    (tls://, ucx://, inproc://: their handshakes are not plain bytes on a socket)."""
    text = address.strip()
    if "://" in text:
        scheme, _, text = text.partition("://")
        if scheme != "tcp":
            return None
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit():
        return None
    return host.strip("[]") or "127.0.0.1", int(port)


def probe_scheduler(address: str, timeout_s: float = CONNECT_TIMEOUT_SECONDS) -> None:
    """Refuse (``EngineError``) within ``timeout_s`` a TCP address where no Dask scheduler answers.

    A Dask listener writes its handshake as soon as it accepts a connection, before it reads anything
    (``distributed.comm.core.Listener.on_connection``), while distributed's client waits for that
    handshake without a time limit once the TCP connection stands. So a port that accepts connections and
    never answers (a stuck process, an HTTP server, a port forwarder with nothing behind it) would hold
    ``Client(...)`` for ever; here it is a connect plus one ``recv`` of the handshake's first bytes, both
    within ``timeout_s``. Nothing is sent, so the probe is harmless to whatever listens there.
    """
    import socket

    where = _tcp_host_port(address)
    if where is None:
        return
    deadline = time.monotonic() + timeout_s
    hint = "is a scheduler running there (`dask scheduler`)?"
    try:
        with socket.create_connection(where, timeout=timeout_s) as sock:
            sock.settimeout(max(0.05, deadline - time.monotonic()))
            first = sock.recv(1)
    except TimeoutError:
        raise EngineError(f"cannot reach the Dask scheduler at {address} within {timeout_s:g} s (the port accepts "
                          f"connections but sends no Dask handshake); {hint}") from None
    except OSError as exc:
        raise EngineError(f"cannot reach the Dask scheduler at {address} within {timeout_s:g} s "
                          f"({type(exc).__name__}: {exc.strerror or exc}); {hint}") from None
    if not first:
        raise EngineError(f"cannot reach the Dask scheduler at {address}: it closed the connection without a Dask "
                          f"handshake; {hint}")


#: Dask configuration of every cluster drillbench starts: its schedulers and workers serve no HTTP route.
#: A Dask scheduler runs an HTTP server even without its dashboard (cluster, task and log pages, a proxy to
#: the workers), which a web page in the user's browser could read through DNS rebinding; the sweeps talk
#: to the scheduler over its TCP protocol only.
NO_HTTP_ROUTES: dict[str, list[str]] = {"distributed.scheduler.http.routes": [], "distributed.worker.http.routes": []}
#: the same as environment variables, for the scheduler and worker processes of ``drillbench cluster``
NO_HTTP_ROUTES_ENV = {"DASK_DISTRIBUTED__SCHEDULER__HTTP__ROUTES": "[]", "DASK_DISTRIBUTED__WORKER__HTTP__ROUTES": "[]"}


@contextlib.contextmanager
def dask_client(workers: int | None = None, scheduler: str | None = None,
                connect_timeout: float = CONNECT_TIMEOUT_SECONDS):
    """A ``distributed.Client`` on a new LocalCluster or on an existing scheduler.

    One client can serve several ``run_cases`` calls (``client=``), e.g. a sweep and a check in one
    process, so the cluster start and the workers' imports are paid once.

    Parameters
    ----------
    workers : int, optional
        Single-threaded worker processes of the LocalCluster (default: the core count). Each imports the
        simulation path while the cluster starts (the ``bench.batch.worker_setup`` preload), all at once,
        so the first task does not pay it.
    scheduler : str, optional
        Address of a running scheduler (``tcp://HOST:PORT``); ``workers`` is then ignored.
    connect_timeout : float
        Seconds to wait for that scheduler before giving up with an ``EngineError``.

    Yields
    ------
    (distributed.Client, dict)
        The client and engine facts: scheduler address, local_cluster, workers, threads, start_seconds.
    """
    import dask
    from distributed import Client, LocalCluster

    t0 = time.perf_counter()
    cluster = None
    try:
        if scheduler:
            probe_scheduler(scheduler, connect_timeout)
            try:
                client = Client(scheduler, timeout=connect_timeout)
            except (OSError, TimeoutError, ValueError) as exc:
                raise EngineError(f"cannot reach the Dask scheduler at {scheduler} within {connect_timeout:g} s "
                                  f"({type(exc).__name__}: {exc}); is a scheduler running there (`dask scheduler`)?"
                                  ) from None
        else:
            n = default_workers() if workers is None else workers
            if n < 1:
                raise EngineError(f"--workers must be at least 1 (got {n})")
            method = worker_start_method()
            with dask.config.set({START_METHOD_KEY: method, **NO_HTTP_ROUTES}):
                if method == "fork":
                    # forked workers inherit what this process imported: import the simulation path
                    # here once instead of in every worker
                    from .worker_setup import import_simulation_path
                    import_simulation_path()
                # the scheduler's (route-less) HTTP server on a free loopback port, not on 8787 of every
                # interface: two sweeps at once do not compete for it
                cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                       dashboard_address=None, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                                       silence_logs=logging.ERROR, death_timeout=WORKER_START_TIMEOUT_SECONDS,
                                       preload=["bench.batch.worker_setup"])
            client = Client(cluster)
    except EngineError:
        raise
    except TimeoutError:
        raise EngineError(f"could not start a Dask cluster: a worker process did not start within "
                          f"{WORKER_START_TIMEOUT_SECONDS:g} s (bench.batch.engine.worker_start_method says why "
                          "a forked one can hang); run it again, or use another start method "
                          "(DASK_DISTRIBUTED__WORKER__MULTIPROCESSING_METHOD=spawn)") from None
    except Exception as exc:  # noqa: BLE001 - report what distributed said
        raise EngineError(f"could not start a Dask cluster: {type(exc).__name__}: {exc}") from None
    try:
        if scheduler and not client.nthreads():
            try:
                client.wait_for_workers(1, timeout=WORKER_WAIT_SECONDS)
            except TimeoutError:
                raise EngineError(f"the Dask scheduler at {scheduler} has no workers (waited "
                                  f"{WORKER_WAIT_SECONDS:g} s); start one with `dask worker {scheduler}`") from None
        yield client, {**client_info(client), "start_seconds": time.perf_counter() - t0}
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def client_info(client) -> dict:
    """Engine facts of a client handed to ``run_cases`` (as ``dask_client`` yields them; no start time)."""
    nthreads = client.nthreads()
    return {"scheduler": client.scheduler.address, "local_cluster": client.cluster is not None,
            "workers": len(nthreads), "threads": sum(nthreads.values()), "start_seconds": 0.0}


def _worker_code_fingerprint() -> str:
    from bench import paths  # resolved in the worker: its own installation's code
    return paths.code_fingerprint()


def check_worker_code(client) -> None:
    """Refuse (``EngineError``) to run on workers whose drillbench code differs from this process's.

    The workers of an external cluster run their own installation; results from other code would enter
    the same cases.parquet unnoticed (and be stamped with this process's fingerprint). A LocalCluster's
    forked or spawned workers run this installation, so for them this is one round trip (~ms).
    """
    from .. import paths
    mine = paths.code_fingerprint()
    try:
        theirs = client.run(_worker_code_fingerprint)
    except Exception as exc:  # noqa: BLE001 - a worker without drillbench cannot even unpickle the call
        raise EngineError(f"a Dask worker cannot run drillbench ({type(exc).__name__}: {exc}); install the same"
                          " drillbench on every worker and on the scheduler (docs/sweeps.md, On a cluster)") from None
    other = {address: code for address, code in theirs.items() if code != mine}
    if other:
        listing = ", ".join(f"{address} ({code})" for address, code in sorted(other.items()))
        raise EngineError(f"{len(other)} Dask worker(s) run other drillbench code than this process (code {mine}"
                          f" here): {listing}; install the same version on every worker (a cluster kept alive by `drillbench "
                          "cluster start` runs the code it was started with: `drillbench cluster stop`, then start it "
                          "again)")


def batches(cases: list, n_slots: int, batch_size: int | None = None) -> list:
    """Split ``cases`` into tasks, in order.

    With ``batch_size``: tasks of that many cases. By default *guided*: each task takes a 1/(4 n_slots)
    share of the cases not yet assigned (at most 50, so an interrupt loses little; at least a floor of
    n / (32 n_slots) cases). The tasks shrink towards the end, so the
    workers run out of work within about one small task of each other instead of one worker idling
    through the other's last big task; the big early tasks keep the engine's per-task cost small.
    """
    n, slots = len(cases), max(1, n_slots)
    if batch_size is not None:
        return [cases[i:i + batch_size] for i in range(0, n, batch_size)]
    floor = max(1, math.ceil(n / (32 * slots)))
    groups, i = [], 0
    while i < n:
        size = min(50, max(floor, math.ceil((n - i) / (4 * slots))))
        groups.append(cases[i:i + size])
        i += size
    return groups


class SchedulerLostError(EngineError):
    """The connection to the Dask scheduler was lost while cases ran.

    Every case delivered before the loss has been handed to ``on_results``; the others did not run to a
    result here (``info`` holds the engine facts up to the loss, ``delivered`` the cases handed over).
    """

    def __init__(self, message: str, info: dict, delivered: int):
        super().__init__(message)
        self.info = info
        self.delivered = delivered


class _BelowCritical(logging.Filter):
    def filter(self, record):
        return record.levelno >= logging.CRITICAL


@contextlib.contextmanager
def _client_errors_reported_here():
    """Keep ``distributed.client``'s error logs (with tracebacks) off stderr while ``run_cases`` runs: what
    they are about reaches the caller from here, as a failed case naming the error, a ``SchedulerLostError``
    or the lost-worker counts (its reconnect attempts to a scheduler that is gone log a traceback each)."""
    logger = logging.getLogger("distributed.client")
    quiet = _BelowCritical()
    logger.addFilter(quiet)
    try:
        yield
    finally:
        logger.removeFilter(quiet)


def _scheduler_lost(client, exc: BaseException) -> bool:
    """Whether ``exc`` (from a future's ``result``) means the client lost its scheduler: distributed cancels
    every future of a client whose connection to the scheduler closed (reason ``scheduler-connection-lost``)."""
    from concurrent.futures import CancelledError

    if not isinstance(exc, CancelledError):
        return False
    return getattr(exc, "reason", "") == "scheduler-connection-lost" or client.status != "running"


def _scheduler_time(client) -> float:
    """The scheduler's clock now [s since the epoch] (the time stamps of its event log); this process's
    clock when the scheduler cannot say (a few ms apart on one machine)."""
    try:
        return float(client.run_on_scheduler(time.time))
    except Exception:  # noqa: BLE001 - e.g. a scheduler that refuses to run functions
        return time.time()


def lost_workers(client, keys: set, since: float) -> dict:
    """What the scheduler's event log says about workers that left during a run: ``workers_lost`` (worker
    addresses removed at or after ``since``, scheduler clock [s since the epoch]), of them
    ``workers_lost_unexpectedly`` (not closed on request: killed, crashed, cut off), and ``tasks_rerun`` (of
    ``keys``, the tasks that were running on a lost worker, or had finished there and not yet been fetched,
    which the scheduler therefore ran again elsewhere).

    The scheduler logs each removal (``remove-worker`` on its ``all`` topic) with the keys it was processing
    and the computed keys it held; the log is a bounded deque (``distributed.admin.low-level-log-length``),
    so on a long-lived cluster with many removals the oldest can be gone: the counts are then a lower bound.
    """
    try:
        events = client.get_events("all")
    except Exception:  # noqa: BLE001 - a scheduler that went away as the run ended: nothing to report
        return {}
    removed, unexpected, rerun = set(), set(), set()
    for stamp, msg in events:
        if stamp < since or not isinstance(msg, dict) or msg.get("action") != "remove-worker":
            continue
        removed.add(msg.get("worker"))
        if not msg.get("expected"):
            unexpected.add(msg.get("worker"))
        rerun |= keys & (set(msg.get("processing-tasks", ())) | set(msg.get("lost-computed-tasks", ())))
    return {"workers_lost": len(removed), "workers_lost_unexpectedly": len(unexpected), "tasks_rerun": len(rerun)}


def run_cases(cases: list, on_results, workers: int | None = None, scheduler: str | None = None,
              batch_size: int | None = None, keep_traces: bool = False, progress: bool = True,
              label: str = "cases", client=None) -> dict:
    """Run ``cases`` (``run_case.Case``) on Dask; ``on_results(list of run_case results)`` per finished task.

    Parameters
    ----------
    cases : list of Case
        Resolved cases.
    on_results : callable
        Called in this process with the results of each finished batch, as they arrive.
    workers : int, optional
        LocalCluster worker processes (default: the core count); ignored with ``scheduler``.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://HOST:PORT``).
    batch_size : int, optional
        Cases per task (default: see ``batches``).
    keep_traces : bool
        Return each case's time series too.
    progress : bool
        Show a tqdm progress bar (on stderr).
    label : str
        The progress bar's description.
    client : distributed.Client, optional
        Run on this client (from ``dask_client``) instead of starting a cluster; ``workers`` and
        ``scheduler`` are then ignored and the cluster start counts as 0 s.

    Returns
    -------
    dict
        Engine facts for the record: scheduler address, workers, threads, batch size, tasks, cluster start
        and run wall seconds, ``interrupted`` (True after Ctrl-C: the finished cases were delivered),
        ``workers_lost``, ``workers_lost_unexpectedly`` and ``tasks_rerun`` (``lost_workers``).

    Raises
    ------
    SchedulerLostError
        The scheduler went away (or the connection to it) while cases ran; the cases delivered until then
        went to ``on_results``.

    Notes
    -----
    A worker that dies (killed, crashed, cut off) takes the tasks it was running and the results it held
    with it; the scheduler runs them again on the other workers (a task whose workers died more than
    ``distributed.scheduler.allowed-failures`` times fails with ``KilledWorker``: its cases are recorded
    as failed, naming it). Each task's future completes once, so each case reaches ``on_results`` once;
    a future is dropped as soon as its results are delivered, so the scheduler forgets that task and a
    later lost worker makes it recompute only what is still undelivered.
    """
    from distributed import as_completed
    from tqdm import tqdm

    if not cases:
        return {"tasks": 0, "interrupted": False, "run_seconds": 0.0}
    context: contextlib.AbstractContextManager
    if client is not None:
        context = contextlib.nullcontext((client, client_info(client)))
    else:
        context = dask_client(workers, scheduler)
    with _client_errors_reported_here(), context as (client, info):
        check_worker_code(client)
        groups = batches(cases, info["threads"], batch_size)
        info.update(batch_size=len(groups[0]), tasks=len(groups), interrupted=False)
        bar = tqdm(total=len(cases), unit="case", desc=label, disable=not progress, smoothing=0.1)
        t0 = time.perf_counter()
        since = _scheduler_time(client)
        futures = {client.submit(run_batch, group, keep_traces, pure=False,
                                 key=f"drillbench-batch-{i}-{os.getpid()}-{time.time_ns()}"): group
                   for i, group in enumerate(groups)}
        keys = {future.key for future in futures}
        delivered = 0
        lost = None
        try:
            done = as_completed(futures)
            for future in done:
                group = futures.pop(future)
                try:
                    results = future.result()
                except Exception as exc:  # noqa: BLE001 - a task error or a KilledWorker: record, go on
                    if _scheduler_lost(client, exc):
                        lost = exc
                        break
                    message = f"task failed on the cluster: {type(exc).__name__}: {exc}"
                    results = [{"case": c.index, "case_id": c.case_id, "status": "failed", "error": message,
                                "kpis": {}, "seconds": math.nan, "trace": None} for c in group]
                del future  # the scheduler may forget the task: a lost worker then does not recompute it
                on_results(results)
                delivered += len(group)
                bar.update(len(group))
        except KeyboardInterrupt:
            info["interrupted"] = True
            client.cancel(list(futures))
        finally:
            bar.close()
            info["run_seconds"] = time.perf_counter() - t0
        if lost is not None:
            address = info.get("scheduler") or "?"
            raise SchedulerLostError(
                f"lost the Dask scheduler at {address} after {delivered} of {len(cases)} cases (the connection "
                f"closed and did not come back within {client._timeout:g} s)", info, delivered)
        info.update(lost_workers(client, keys, since))
    return info
