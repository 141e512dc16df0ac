"""Error types of the HIL layer; all are ``DrillbenchError`` so the CLI reports them cleanly."""

from bench.errors import DrillbenchError


class HilError(DrillbenchError, RuntimeError):
    """Base class of HIL errors."""


class BusError(HilError):
    """The CAN bus cannot be opened or failed while running."""


class DriveError(HilError):
    """The drive did not answer, refused a command or is in an unexpected state."""


class SafetyStop(HilError):
    """The safety layer stopped the run (watchdog, drive fault, bus error); ``report`` says why."""

    def __init__(self, message, report=None):
        super().__init__(message)
        self.report = report or {}
