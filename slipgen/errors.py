"""Errors a user can cause; the command line turns each into one line on stderr."""


class SlipgenError(Exception):
    """Base class: bad input or a failed computation that is reported, not traced."""


class ModelError(SlipgenError):
    """A model file, a model name or a parameter is wrong."""


class CodegenError(SlipgenError):
    """Generating or compiling C code failed."""


class SimulationError(SlipgenError):
    """A stride cannot be simulated from the given state (invalid start, no event reached)."""


class ComputationFailed(SlipgenError):
    """A computation on valid input that did not succeed (exit status 1, not 2)."""


class SolveError(ComputationFailed):
    """A periodic-orbit solve did not converge; carries the statistics."""

    def __init__(self, message: str, stats: dict | None = None):
        super().__init__(message)
        self.stats = stats or {}
