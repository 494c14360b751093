"""Exceptions the models raise, so adapters (FMUs, master) can map them without parsing messages.

- :class:`ModelInputError` — a bad parameter or input (wrong shape, unit, range); a ``ValueError``.
- :class:`ConvergenceError` — a step that did not converge; the model's state is left as before the
  step, so a caller can cut the step and retry (the FMUs turn this into fmi2Discard).
"""


class ModelError(Exception):
    """Base class of the errors a model raises on purpose."""


class ModelInputError(ModelError, ValueError):
    """A parameter or input is invalid; the message names it, its value and what was expected."""


class ConvergenceError(ModelError):
    """A step did not converge. The state is unchanged; ``t`` and ``dt`` say which step [s]."""

    def __init__(self, message: str, t: float | None = None, dt: float | None = None):
        super().__init__(message)
        self.t = t
        self.dt = dt
