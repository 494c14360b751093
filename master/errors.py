"""Exceptions of the co-simulation master.

The time loop tells *retryable* failures of one macro-step (a unit discarded or failed the step, or the
coupling iteration did not converge: the step can be cut and tried again from the saved FMU states) from
fatal ones (a bad configuration, a unit in fmi2Fatal, a step below its minimum).

- :class:`ConfigError` — a bad scheme/step/connection setting; a ``ValueError`` naming the key and value.
- :class:`UnitError` — an FMI call of one unit failed; names the unit, the function and the status.
- :class:`AfterFatal` — a call not made: the unit (or an instance of its FMU) returned fmi2Fatal before.
- :class:`StepRejected` — ``fmi2DoStep`` returned fmi2Discard (FMI 2.0 spec §4.2.2): retryable.
- :class:`UnitTerminated` — a unit ended the simulation (fmi2Discard with fmi2Terminated): the run ends there.
- :class:`DivergenceError` — the coupling iteration did not reach its tolerance: retryable.
- :class:`StepTooSmall` — the step was cut below its minimum; says why it was cut.
- :class:`TooManySteps` — the run reached ``experiment.max_steps`` accepted steps before its stop time.
"""

from __future__ import annotations

FMI2_STATUS = ("ok", "warning", "discard", "error", "fatal", "pending")
FMI2_OK, FMI2_WARNING, FMI2_DISCARD, FMI2_ERROR, FMI2_FATAL = 0, 1, 2, 3, 4


def status_label(status: int) -> str:
    """Name of an FMI 2.0 status code.

    >>> status_label(2)
    'discard'
    """
    return FMI2_STATUS[status] if 0 <= status < len(FMI2_STATUS) else f"illegal status {status}"


class MasterError(Exception):
    """Base class of the errors the master raises on purpose."""


class ConfigError(MasterError, ValueError):
    """A scheme, step or connection setting is invalid; the message names the key, its value and the range."""


class UnitError(MasterError):
    """An FMI call of one unit failed.

    Attributes: ``unit`` (instance name), ``function`` (FMI function, e.g. ``"fmi2DoStep"``), ``status``
    (FMI 2.0 status code).
    """

    def __init__(self, unit: str, function: str, status: int, detail: str = "", returned: str | None = None):
        self.unit, self.function, self.status = unit, function, status
        returned = returned or f"fmi2{status_label(status).capitalize()} ({status})"
        message = f"unit {unit!r}: {function} returned {returned}"
        super().__init__(message + (f": {detail}" if detail else ""))

    @property
    def retryable(self) -> bool:
        """A failed doStep (fmi2Discard or fmi2Error) may be retried from a saved state (FMI 2.0 §2.1.3)."""
        return self.function == "fmi2DoStep" and self.status in (FMI2_DISCARD, FMI2_ERROR)


class AfterFatal(UnitError):
    """A call the master did not make: the unit, or an instance of the same FMU, returned fmi2Fatal before, and
    after that "it is not possible to call any other function for any of the FMU instances" (FMI 2.0 §2.1.3)."""

    def __init__(self, unit: str, function: str, reason: str):
        self.unit, self.function, self.status = unit, function, FMI2_FATAL
        MasterError.__init__(
            self,
            f"unit {unit!r}: {function} not called: {reason}, and after fmi2Fatal no function of the FMU may be "
            "called (FMI 2.0 §2.1.3)",
        )


class StepRejected(UnitError):
    """``fmi2DoStep(t, H)`` returned fmi2Discard: the unit could not take this step; cut it and retry."""

    def __init__(self, unit: str, t: float, H: float, said: list[str] | tuple[str, ...] = ()):
        self.t, self.H, self.said = t, H, list(said)
        detail = f"step rejected at t = {t!r} s, H = {H!r} s"
        if self.said:
            detail += f"; the unit said: {' | '.join(self.said[-3:])}"
        super().__init__(unit, "fmi2DoStep", FMI2_DISCARD, detail)


class UnitTerminated(MasterError):
    """``fmi2DoStep`` returned fmi2Discard with ``fmi2GetBooleanStatus(fmi2Terminated)`` true (FMI 2.0 §4.2.3): the
    unit has ended the simulation at ``t_last`` (its ``fmi2LastSuccessfulTime``). The run ends there, cleanly;
    ``note`` says where the results end when that is before ``t_last`` (master/cosim.py)."""

    def __init__(
        self, unit: str, t: float, H: float, t_last: float, said: list[str] | tuple[str, ...] = (), note: str = ""
    ):
        self.unit, self.t, self.H, self.t_last, self.said, self.note = unit, t, H, t_last, list(said), note
        text = f"unit {unit!r} ended the simulation at t = {t_last!r} s (fmi2Terminated after fmi2DoStep)"
        text += f" {note}" if note else ""
        super().__init__(text + (f"; the unit said: {' | '.join(self.said[-3:])}" if self.said else ""))


class DivergenceError(MasterError):
    """The coupling iteration of one macro-step did not converge within its iteration limit."""

    def __init__(self, t: float, H: float, iterations: int, residuals: list[float], detail: str = ""):
        self.t, self.H, self.iterations, self.residuals = t, H, iterations, list(residuals)
        last = f"{residuals[-1]:.3e}" if residuals else "n/a"
        history = ", ".join(f"{r:.3g}" for r in residuals)
        super().__init__(
            f"coupling iteration did not converge at t = {t!r} s, H = {H!r} s after {iterations} evaluations "
            f"(last residual norm {last}; 1 is converged; the norms in order: {history})"
            + (f": {detail}" if detail else "")
        )

    retryable = True


class StepTooSmall(MasterError):
    """The macro-step was cut below ``H_min``; ``cause`` is the failure that forced the last cut."""

    def __init__(self, t: float, H: float, H_min: float, cause: BaseException | str):
        self.t, self.H, self.H_min, self.cause = t, H, H_min, cause
        hint = "what to try: a smaller experiment.step_control.H_min or experiment.step" + (
            ", or a larger scheme.max_iterations" if isinstance(cause, DivergenceError) else ""
        )
        super().__init__(
            f"macro-step fell below its minimum at t = {t!r} s: H = {H:.6g} s < H_min = {H_min:.6g} s; "
            f"last failure: {cause}; {hint}"
        )


class TooManySteps(MasterError):
    """A run reached its limit of accepted macro-steps (``experiment.max_steps``) before its stop time."""

    def __init__(self, t: float, steps: int, t_stop: float):
        self.t, self.steps, self.t_stop = t, steps, t_stop
        super().__init__(
            f"{steps} accepted macro-steps (experiment.max_steps) reached at t = {t!r} s, before the stop time "
            f"{t_stop!r} s: the steps were cut or adapted far below experiment.step; raise experiment.max_steps "
            "to go on"
        )


def is_retryable(exc: BaseException) -> bool:
    """True for a failure of one macro-step that a step cut may cure (discard, doStep error, divergence)."""
    return bool(getattr(exc, "retryable", False))
