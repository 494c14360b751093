"""One Newton–Raphson iteration with chord steps, for every discretisation (docs/theory/sph.md §5.3).

:func:`newton` iterates x ← x + α Δx, Δx = −K⁻¹ R(x), from a start and an optional factorisation of the tangent K.
A factorisation is used for a full Newton step and then for chord steps (x ← x − K(x₀)⁻¹ R(x)) while the chord
policy keeps it (:mod:`.newton_strategies`); a chord step that does not lower ‖R‖ is discarded and a new tangent
built at x. What the iteration does with the state, the tangent and the linear solve is the problem's
(:class:`NewtonProblem`): the shell's (:mod:`.shell_newton`, (x, d) with rotation-consistent update paths and a
banded Cholesky) and the continuum's (:mod:`.static`, the DOF vector q with straight paths, SuperLU or Krylov).
Both are adapters over the discretisation's :class:`.problem.MechanicalProblem` (its residual with status,
potential and trial state, its tangent, norm, reference force and commit).
The steps are chosen by two searches, one for Newton steps (after a new factorisation) and one for chord steps.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol


class NewtonProblem(Protocol):
    """What :func:`newton` sees of an equilibrium problem. ``state`` is opaque to it (an array, a pair of arrays)."""

    def evaluate(self, state, want_tangent: bool = False):
        """The :class:`.newton_strategies.Evaluation` at ``state`` (a failed one has status ≠ 0)."""

    def norm(self, res) -> float:
        """‖res‖ of the residual over the unknown DOFs [N]."""

    def tolerance(self, ev) -> float:
        """The residual norm at which the evaluation ``ev`` is converged [N]."""

    def record(self, ev, rnorm: float, tol: float, renew: bool) -> None:
        """Note an iterate: its evaluation, ‖R‖ and tolerance, and whether a new tangent is built at it."""

    def valid(self, ev, rnorm: float) -> bool:
        """Whether the iteration may go on from ``ev`` (else it stops, not converged)."""

    def factorise(self, state, ev):
        """(factorisation of the tangent at ``state``, the evaluation there): ``ev`` may be re-evaluated with the
        tangent."""

    def direction(self, factor, ev, state, fresh: bool, rnorm: float, tol: float):
        """(Δx, dΠ/dα at α = 0) of the step from ``state`` with residual ``ev.res`` on ``factor`` (``fresh``: the
        factorisation is of this state's tangent, else a chord step)."""

    def path(self, state, direction, fresh: bool):
        """The update path of ``direction``: ``path.at(α)`` → state, ``path.slope(res, α)`` → dΠ/dα."""

    def accepted(self, alpha: float, fresh: bool, rate: float) -> None:
        """Note an accepted step: its length α, whether it was a Newton step, its contraction ‖R_new‖/‖R‖."""


class NewtonOutcome(NamedTuple):
    """How :func:`newton` ended."""

    converged: bool
    reason: str  # "converged", "invalid" (:meth:`NewtonProblem.valid`), "max_iter", "no descent"
    state: object  # the last iterate
    ev: object  # its evaluation
    factor: object  # the factorisation in use (None where it was to be renewed)
    iterations: int  # linear solves (Newton and chord steps)
    rnorm: float  # ‖R‖ of the last iterate [N]
    tol: float  # its tolerance [N]


def newton(problem: NewtonProblem, state, ev, factor, max_iter, newton_search, chord_search, chord_policy):
    """Iterate from ``state`` (evaluation ``ev``, factorisation ``factor`` or None) to ‖R‖ ≤ tolerance.

    newton_search, chord_search : line searches (``search(problem, path, slope, merit, rnorm)`` → (α, state,
        evaluation, ‖R‖) or None) of the Newton steps and of the chord steps
    chord_policy : ``refresh(rate, remaining, factor)`` → whether a chord step of contraction ``rate``, with
        ``remaining`` = ‖R‖/tol still to go, is followed by a new tangent
    max_iter : linear solves (Newton and chord steps) at most

    Returns a :class:`NewtonOutcome`; raises nothing of its own (the problem's exceptions pass through).
    """
    iterations = 0
    while True:
        rnorm = problem.norm(ev.res)
        tol = problem.tolerance(ev)
        problem.record(ev, rnorm, tol, factor is None)
        if not problem.valid(ev, rnorm):
            return NewtonOutcome(False, "invalid", state, ev, factor, iterations, rnorm, tol)
        if rnorm <= tol:
            return NewtonOutcome(True, "converged", state, ev, factor, iterations, rnorm, tol)
        if iterations == max_iter:
            return NewtonOutcome(False, "max_iter", state, ev, factor, iterations, rnorm, tol)
        fresh = factor is None
        step_ev = ev  # the step is taken from the residual the norm was measured on
        if fresh:
            factor, ev = problem.factorise(state, ev)
        iterations += 1
        direction, slope = problem.direction(factor, step_ev, state, fresh, rnorm, tol)
        path = problem.path(state, direction, fresh)
        found = (newton_search if fresh else chord_search).search(problem, path, slope, ev.merit, rnorm)
        if found is None:
            if fresh:
                return NewtonOutcome(False, "no descent", state, ev, factor, iterations, rnorm, tol)
            factor = None  # the stale factorisation gave a poor direction: new tangent at x, Newton step
            continue
        alpha, state, ev, rn_t = found
        problem.accepted(alpha, fresh, rn_t / rnorm)
        if not fresh and chord_policy.refresh(rn_t / rnorm, rn_t / tol, factor):
            factor = None  # contracting too slowly: refresh the tangent at the new iterate
