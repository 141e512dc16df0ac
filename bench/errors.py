"""Error types with messages that name the bad input."""


class DrillbenchError(Exception):
    """Base class of every error the tool reports to a user."""


class DatabaseError(DrillbenchError, ValueError):
    """A rock database, plant set or rig profile entry is missing or unphysical."""


class ScenarioError(DrillbenchError, ValueError):
    """A scenario file is malformed; the message names the field."""


class SimulationError(DrillbenchError, RuntimeError):
    """A run failed or diverged; ``partial`` holds the results recorded up to the failure."""

    def __init__(self, message, partial=None):
        super().__init__(message)
        self.partial = partial


class IngestError(DrillbenchError, ValueError):
    """A rig log or its sidecar cannot be turned into a friction curve."""


class FMUBuildError(DrillbenchError, RuntimeError):
    """Compiling or packaging an FMU failed."""
