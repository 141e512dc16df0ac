"""A free-running virtual clock for the HIL loop (``hil.realtime.run_loop(clock=...)``).

The loop's default is the wall clock: ``time.monotonic()``, a sleep to each cycle's deadline and the
drive's own SYNC stamp. That is the real-time path, and the only one for a real drive.

``FreeRunningClock`` is for an in-process emulated drive whose plant is SYNC-clocked (it advances one
rig period per SYNC, whatever the wall time between SYNCs): waiting for a deadline moves the virtual time
to that deadline at once, so the master and the drive advance together as fast as the host lets them.
The physics, the recorded programme times and the frames on the bus are those of a run on the rig's
period (one SYNC, one sample, one command per cycle, in that order on the bus), only the wall time
between cycles shrinks to what the two sides compute. Nothing about deadlines is measured then: each
SYNC is stamped with the virtual time, so the loop's SYNC lateness and period error are zero by
construction (the feedback latency stays a wall-time figure).

Contract of a loop clock: ``now() -> float`` [s], ``sleep_until(deadline)`` (returns when ``now()``
has reached ``deadline``), ``stamp(t_sync) -> float``, the clock's time of a SYNC the drive stamped
``t_sync`` [s, time.monotonic()], and ``feedback_timeout_s``, how long a cycle waits for its sample [s,
wall time].
"""

from __future__ import annotations

#: the emulated drives' own SYNC and master-connection timeouts [s, wall time] (the profiles' SYNC timeout
#: 0x2000 and heartbeat consumer time, the ODrive watchdog): beyond it an emulated drive stops anyway
EMULATED_DRIVE_TIMEOUT_S = 0.25

#: a pass of an emulated drive's own periodic thread later than this beyond its period [s] is a stall of
#: the emulator itself: above the scheduling jitter of a 10 ms thread on a loaded host, well below the
#: margin of its master watches (EMULATED_DRIVE_TIMEOUT_S less one heartbeat period)
EMULATOR_STALL_S = 0.025


class EmulatorStalls:
    """The stalls of an emulated drive's own periodic thread (its supervisor, or the ODrive's tick).

    An emulated drive shares the host with its master, and in the suite, a campaign or a ``hil`` run on
    the virtual bus it shares the process: a garbage collection holding the GIL, or the host not
    scheduling the process, stops the emulator's supervisor and its receive thread as long as it stops
    the master's heartbeat producer. When the supervisor resumes, the master's last heartbeat (SYNC,
    command) is older than the consumer time, although the master sent what it could, or it is still
    waiting in the receive queue. A drive's firmware does not stall with its master. So an emulator
    judges the master only over the time it ran itself: it moves its watches' last-seen times on by each
    of its own stalls. A master that stopped sending is still found, after the consumer time of the
    emulator's running time; a stall of the host is not blamed on the master.

    ``passed(now, period_s)`` at every pass of the thread returns the stall that this pass ends [s]: the
    time since the previous pass beyond ``period_s``, when that is more than ``threshold_s``, else 0.
    ``moved_on`` moves a last-seen time on by such a stall. ``count``, ``longest_s`` and ``total_s`` sum
    them up for the run's record.
    """

    def __init__(self, threshold_s: float = EMULATOR_STALL_S):
        self.threshold_s = threshold_s
        self.count = 0
        self.longest_s = 0.0
        self.total_s = 0.0
        self._last: float | None = None

    def passed(self, now: float, period_s: float) -> float:
        """Note a pass of the thread at ``now`` [s, time.monotonic()]; the stall it ends [s], or 0.0."""
        last, self._last = self._last, now
        if last is None:
            return 0.0
        stall = now - last - period_s
        if stall <= self.threshold_s:
            return 0.0
        self.count += 1
        self.longest_s = max(self.longest_s, stall)
        self.total_s += stall
        return stall

    @staticmethod
    def moved_on(seen: float | None, stall_s: float, now: float) -> float | None:
        """A watch's last-seen time ``seen`` [s] moved on by the stall ``stall_s`` [s] that a pass ended,
        never past ``now`` (the receive thread may have stamped a newer one since); None (nothing seen yet)
        stays None."""
        return None if seen is None else min(seen + stall_s, now)

    def as_dict(self) -> dict:
        """The record of a run: ``{"count", "longest_s", "total_s"}``."""
        return {"count": self.count, "longest_s": round(self.longest_s, 4), "total_s": round(self.total_s, 4)}


class FreeRunningClock:
    """Virtual time [s] that only waits advance: ``sleep_until(d)`` jumps to ``d`` (never backwards)."""

    virtual = True
    #: how long a cycle waits for its sample [s] (wall time): up to the emulated drive's own timeout; a
    #: sample lost for longer is a missed one
    feedback_timeout_s = EMULATED_DRIVE_TIMEOUT_S

    def __init__(self, start_s: float = 0.0):
        self._t = float(start_s)

    def now(self) -> float:
        """The virtual time [s]."""
        return self._t

    def sleep_until(self, deadline: float) -> None:
        """Advance the virtual time to ``deadline`` [s] without waiting (no-op if it is already past)."""
        if deadline > self._t:
            self._t = float(deadline)

    def stamp(self, t_sync: float) -> float:
        """A SYNC happens at the current virtual time, whatever its wall-clock stamp ``t_sync``."""
        return self._t
