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
