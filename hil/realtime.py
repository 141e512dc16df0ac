"""The real-time loop with a pluggable controller (a ``hil.loop_controller.LoopController``).

Each cycle k (deadline t0 + k * period, or the drive's k-th sample for a drive that clocks the loop,
``Drive.clocks_loop``): start the cycle, wait for the drive's sample, safety checks,
``controller(t_k, feedback) -> torque request [Nm]``, safety clamp and rate limit, send. Every cycle
is written to a line-buffered CSV as it happens (flushed per line, so a killed process leaves all
completed cycles on disk). A cycle without feedback holds the last command and counts as missed;
the watchdog decides when that becomes a stop. A cycle that starts more than one period late skips
the deadlines it overran (counted as skipped) instead of bursting to catch up.
"""

from __future__ import annotations

import csv
import math
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from bench.util import signals

from .drive import Drive
from .errors import SafetyStop
from .loop_controller import as_loop_controller
from .safety import Safety

COLUMNS = ("cycle", "t_s", "lateness_s", "latency_s", "compute_s", "omega_1", "phi_1", "torque", "current",
           "status", "state", "sample", "T_request", "T_command", "feedback", "event")


#: the stop report's detail for a stop by a signal
SIGNAL_DETAIL = {"SIGINT": "Ctrl-C (SIGINT)", "SIGTERM": "SIGTERM"}


def sleep_until(deadline: float) -> None:
    # sleep coarse, then spin the last 0.5 ms: time.sleep alone overshoots by a scheduler tick
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return
        time.sleep(remaining - 5e-4 if remaining > 1e-3 else 0)


def percentiles(values) -> dict:
    """p50, p99, max [s] of ``values`` (NaNs dropped); empty -> NaNs."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if x.size == 0:
        return {"p50": math.nan, "p99": math.nan, "max": math.nan, "n": 0}
    return {"p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)), "max": float(x.max()),
            "n": int(x.size)}


@dataclass
class LoopResult:
    cycles: int = 0
    missed_feedback: int = 0
    skipped_cycles: int = 0
    stop: dict | None = None          # safety report if the run was stopped, else None
    interrupted: bool = False
    log_path: Path | None = None
    lateness: list = field(default_factory=list, repr=False)
    period_error: list = field(default_factory=list, repr=False)
    latency: list = field(default_factory=list, repr=False)
    compute: list = field(default_factory=list, repr=False)

    def timing(self) -> dict:
        """Timing statistics [s]: cycle-start lateness (key ``cycle_lateness_s``) and period error, compute time,
        feedback latency."""
        return {"cycle_lateness_s": percentiles(self.lateness),
                "period_error_s": percentiles(np.abs(self.period_error)),
                "compute_s": percentiles(self.compute),
                "feedback_latency_s": percentiles(self.latency),
                "cycles": self.cycles, "missed_feedback": self.missed_feedback,
                "skipped_cycles": self.skipped_cycles}


def _num(x, fmt="{:.6g}"):
    return "" if x is None or (isinstance(x, float) and not math.isfinite(x)) else fmt.format(x)


def _feedback_cells(fb) -> list:
    if fb is None:
        return [""] * 7
    return [_num(fb.omega_1), _num(fb.phi_1), _num(fb.torque), _num(fb.current), fb.status, fb.state, fb.cycle]


def run_loop(drive: Drive, controller, safety: Safety, *, period_s: float, duration_s: float,
             log_path: str | Path, feedback_timeout_s: float | None = None, monitor=None,
             clock=None) -> LoopResult:
    """Run ``controller`` on ``drive`` for ``duration_s``; always ends with a quick stop and disable.

    Parameters
    ----------
    drive : hil.drive.Drive
        An enabled drive.
    controller : hil.loop_controller.LoopController or callable
        Called as ``controller(t_s, feedback) -> torque request [Nm]`` every cycle with feedback, told the
        command actually sent (``commanded``), its ``log_columns`` / ``log_values`` added to the cycle
        log; a plain function ``(t_s, feedback) -> torque`` is wrapped.
    safety : hil.safety.Safety
        Clamp, rate limit, watchdog and stops.
    period_s, duration_s : float
        Cycle period and run length [s].
    log_path : str or Path
        The cycle log (CSV, written line by line).
    feedback_timeout_s : float, optional
        How long a cycle waits for its sample [s] (default 0.6 periods; on a virtual clock its
        ``feedback_timeout_s``).
    monitor : LoopMonitor, optional
        An observer of the run (``hil.liveview.LiveState``): ``publish(record)`` every cycle (a dict of
        the cycle's values; must be O(1) and never block), ``finish(report)`` at the end, and polled with
        ``stop_requested() -> reason or None`` at the top of every cycle: a reason raises
        KeyboardInterrupt, i.e. the same quick stop as Ctrl-C (an operator's stop). Optionally also
        ``run_complete() -> reason or None``, polled likewise: a reason ends the run before
        ``duration_s`` the normal way (its work is done: a campaign's programme), with that reason as
        the end-of-run detail; the result is then not ``interrupted`` and has no ``stop``.
    clock : hil.clock.FreeRunningClock, optional
        The cycles' time base (default: the wall clock, time.monotonic()); a free-running virtual clock
        runs the cycles back to back, for an in-process emulated drive whose plant advances one period per
        cycle the master starts (not for a drive that clocks the loop, ``Drive.clocks_loop``).

    Returns
    -------
    LoopResult
        Counters, the stop report and timing. Ctrl-C (KeyboardInterrupt) ends the run the same way and
        sets ``interrupted``; an exception in the controller or the loop ends it as a stop with reason
        ``error`` (the report's ``traceback`` says where) instead of propagating.

    Notes
    -----
    The loop runs in a ``bench.util.signals.polled`` section: SIGINT / SIGTERM never raise into it (not
    in the middle of a CAN frame, nor into the quick stop and disable); the first one is taken at the
    top of the next cycle and starts the stop sequence. Signals that arrive during the stop sequence
    are noted in the stop report (``signals_noted``) and in the stop row, and the sequence finishes.
    A signal that arrives during the stop of a run that ended otherwise (end of run, a safety stop) is
    left pending for the caller (``signals.check()`` after its record is written).
    """
    if clock is not None and drive.clocks_loop:
        raise ValueError(f"{type(drive).__name__} starts each cycle with its own sample: it cannot run on a virtual clock")
    if feedback_timeout_s is None:
        feedback_timeout_s = 0.6 * period_s if clock is None else clock.feedback_timeout_s
    controller = as_loop_controller(controller)
    extra = tuple(controller.log_columns)
    result = LoopResult(log_path=Path(log_path))
    safety.check_ready()
    with signals.polled(), open(log_path, "w", newline="", buffering=1) as fh:   # line-buffered: one flush per cycle
        seen_signals = len(signals.received()) - bool(signals.pending())   # a request from before counts
        obeyed = None                      # the signal that stopped the run, if one did
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(COLUMNS + extra)
        k = 0
        T_request = 0.0
        last_start = None
        end_detail = f"{duration_s:g} s done"
        run_complete = getattr(monitor, "run_complete", None)
        now, wait_until = (time.monotonic, sleep_until) if clock is None else (clock.now, clock.sleep_until)
        t0 = now() + period_s
        clocked = drive.clocks_loop       # the drive's cyclic sample starts each cycle: no deadline to sleep to
        first_sample = None
        try:
            try:
                while k * period_s < duration_s - 1e-9:
                    deadline = t0 + k * period_s
                    if not clocked:
                        wait_until(deadline)
                    if obeyed := signals.take():
                        raise KeyboardInterrupt(SIGNAL_DETAIL.get(obeyed, obeyed))
                    if monitor is not None and (why := monitor.stop_requested()):
                        raise KeyboardInterrupt(why)      # the Ctrl-C path below: quick stop, disable
                    if run_complete is not None and (done := run_complete()):
                        end_detail = done
                        break                             # a normal end of run, before duration_s
                    t_start = drive.start_cycle()
                    t_clock = t_start if clock is None else clock.stamp(t_start)
                    if last_start is not None:
                        result.period_error.append(t_clock - last_start - period_s)
                    last_start = t_clock
                    fb = drive.read_feedback(feedback_timeout_s)
                    if clocked and fb is not None:
                        # the drive's sample number is the loop's clock: a gap in it is skipped cycles
                        if first_sample is None:
                            first_sample = fb.cycle - k
                        gap = fb.cycle - first_sample - k
                        if gap > 0:
                            result.skipped_cycles += gap
                            k += gap
                        deadline = fb.timestamp       # its arrival is the cycle's deadline: lateness = its wait
                    lateness = t_clock - deadline
                    result.lateness.append(lateness)
                    t = k * period_s
                    event = ""
                    latency = fb.timestamp - t_start if fb is not None else None
                    compute = None
                    if fb is None:
                        result.missed_feedback += 1
                        event = "no feedback"
                    try:
                        safety.check(fb, k)
                    except SafetyStop as stop:
                        # the trip row keeps the sample that tripped (the controller did not run on it)
                        writer.writerow([k, f"{t:.4f}", _num(lateness), _num(latency), ""]
                                        + _feedback_cells(fb) + [_num(T_request), "", int(fb is not None),
                                                                 f"trip: {stop}"] + [""] * len(extra))
                        result.cycles += 1
                        raise
                    if fb is not None:
                        c0 = time.perf_counter()
                        T_request = float(controller(t, fb))
                        compute = time.perf_counter() - c0
                        result.latency.append(latency)
                        result.compute.append(compute)
                    T_command = safety.command(T_request, period_s)
                    drive.set_torque(T_command)
                    controller.commanded(T_command)
                    row = [k, f"{t:.4f}", _num(lateness), _num(latency), _num(compute)] + _feedback_cells(fb)
                    values = (tuple(controller.log_values()) if extra else ()) if fb is not None else ("",) * len(extra)
                    writer.writerow(row + [_num(T_request), _num(T_command), int(fb is not None), event]
                                    + [_num(v) if isinstance(v, float) else v for v in values])
                    result.cycles += 1
                    if fb is not None or not clocked:     # a drive-clocked loop waits for the missed sample
                        k += 1
                    late_by = now() - (t0 + k * period_s)
                    if late_by > period_s and not clocked:
                        skipped = int(late_by // period_s)
                        result.skipped_cycles += skipped
                        k += skipped
                    if monitor is not None:
                        monitor.publish({"cycle": row[0], "t_s": t, "lateness_s": lateness,
                                         "latency_s": latency, "compute_s": compute,
                                         "omega_1": fb.omega_1 if fb is not None else None,
                                         "T_request": T_request, "T_command": T_command,
                                         "feedback": int(fb is not None), "missed_feedback": result.missed_feedback,
                                         "skipped_cycles": result.skipped_cycles, **dict(zip(extra, values))})
            except SafetyStop as stop:
                result.stop = safety.stop(stop.report.get("reason", "safety"), stop.report.get("detail", str(stop)),
                                          stop.report.get("cycle"))
            except (can.CanError, OSError) as exc:
                result.stop = safety.stop("bus error", f"{type(exc).__name__}: {exc}", k)
            except KeyboardInterrupt as exc:
                result.interrupted = True
                result.stop = safety.stop("interrupted", str(exc) or "Ctrl-C / SIGTERM", k)
            except Exception as exc:        # a bug in the controller or the loop: stop the drive, keep the record
                result.stop = safety.stop("error", f"{type(exc).__name__}: {exc}", k)
                result.stop["traceback"] = traceback.format_exc()
                print(f"drillbench hil: the loop stopped on an exception at cycle {k}:\n{result.stop['traceback']}",
                      file=sys.stderr, flush=True)
            else:
                safety.stop("end of run", end_detail, k)
        finally:
            if result.stop is None and safety.report is None:
                # only a BaseException other than KeyboardInterrupt gets here (SystemExit ...); it propagates
                safety.stop("error", "unexpected exit from the loop", k)
            report = result.stop or safety.report
            assert report is not None      # safety.stop has made one, above or where the loop ended
            late = signals.received()[seen_signals + (obeyed is not None):]
            if late:                       # arrived during the stop sequence: noted, not obeyed halfway
                report["signals_noted"] = late
            noted = f"; {len(late)} signal{'s' if len(late) > 1 else ''} ({'+'.join(late)}) during the stop" \
                " noted" if late else ""
            writer.writerow([k, "", "", "", "", "", "", "", "", "", drive.state, "", "", "0", "", "stop: "
                             f"{report['reason']}: {report['detail']}{noted}"] + [""] * len(extra))
            if monitor is not None:
                monitor.finish(report)
    return result
