"""The parts of a Newton solve that have alternatives, as small objects (docs/theory/sph.md §5.3).

:class:`.shell_newton.NewtonSolver` composes one of each, chosen when it is built, never branched on inside the
iteration (as the master composes its acceleration and convergence measure):

- line search of a Newton step (:class:`ResidualBacktracking`, :class:`EnergySearch`; the continuum's
  :class:`ResidualDecrease`);
- when a chord iteration gets a new tangent (:class:`RateRule`, :class:`CostRule`);
- how an increment starts from its predictor (:class:`PlainPredictor`, :class:`SearchedPredictor`).

A strategy sees the solve through a *problem* (:class:`.newton.NewtonProblem`): ``problem.evaluate(state)``
returns an :class:`Evaluation` (no tangent), ``problem.norm(res)`` the residual norm over the unknown DOFs; the
energy search also reads ``problem.unk`` / ``problem.sliced`` (the unknown DOFs, whether some are held) and the
predictors ``problem.free`` (the free particles) of a state (x, d). An update *path* gives ``path.at(α)`` → state
and ``path.slope(res, α)`` → dΠ/dα [J], the derivative of the incremental potential along it.

>>> RateRule(0.25).refresh(0.5, 1e4, None), CostRule(0.25).refresh(0.3, 1e4, None)
(True, False)

References
----------
[Crisfield1991] M. A. Crisfield, "Non-linear Finite Element Analysis of Solids and Structures", vol. 1, Wiley
    (1991): line searches on the energy along the Newton direction.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Evaluation(NamedTuple):
    """The residual and what comes with it at one state: what a Newton adapter reads off the
    :class:`.problem.Forces` of its :class:`.problem.MechanicalProblem`."""

    res: np.ndarray  # (6 n_free,) residual over the free DOFs [N, N·m]
    status: int  # 0, or the discretisation's failure status (a plastic point that did not return)
    pts: tuple  # trial point state of the discretisation
    k: object  # tangent over the unknown DOFs (sparse), or None
    fint: float  # ‖f_int‖ in the solver's norm [N]
    merit: float  # incremental potential Π − f_ext · x, the added term's energy included [J]
    internal: object  # the shell's (internal forces (n, 6) [N, N·m], Π of the internal forces [J]); the
    # continuum's f_int (n_dof,) [N]
    forces: object = None  # the problem's :class:`.problem.Forces` at the state


class ResidualBacktracking:
    """Backtracking on the residual norm and an Armijo test on the potential.

    From α = 1, halved up to 9 times, a step is accepted on a decrease of ‖R‖, or an Armijo decrease of the
    potential along a descent direction (Π(α) ≤ Π(0) + 10⁻⁴ α dΠ/dα(0)). A full step that raises both is still taken
    twice per solve (a non-monotone "watchdog": a linear step of a rotating shell stretches it at second order,
    which the next, chord, step removes) while its residual stays below 10⁴ × the current one.
    """

    free_passes = 2  # full steps per solve accepted although they raise ‖R‖ and Π

    def start_solve(self):
        """A new equilibrium solve begins (the watchdog's passes are renewed)."""
        self._passes = self.free_passes

    def search(self, problem, path, slope, merit, rnorm):
        """(α, state, evaluation, ‖R‖) of the accepted step along ``path``, or None where none is accepted."""
        alpha = 1.0
        for _ in range(10):
            state = path.at(alpha)
            trial = problem.evaluate(state)
            rn_t = problem.norm(trial.res)
            ok = trial.status == 0 and np.isfinite(rn_t)
            if ok and (rn_t < rnorm or (slope < 0 and trial.merit <= merit + 1e-4 * alpha * slope)):
                return alpha, state, trial, rn_t
            if ok and alpha == 1.0 and self._passes > 0 and rn_t < 1e4 * rnorm:
                self._passes -= 1
                return alpha, state, trial, rn_t
            alpha *= 0.5
        return None


class EnergySearch(ResidualBacktracking):
    """Step length along a descent direction at a stationary point of the incremental potential Π(α)
    [Crisfield1991]; :class:`ResidualBacktracking` where the direction is not one of descent or no lower Π is found.

    The full step is taken when Π still decreases there (dΠ/dα(1) ≤ η |dΠ/dα(0)|); otherwise the root of dΠ/dα in
    the bracket (0, 1) is found by the Illinois variant of regula falsi to |dΠ/dα| ≤ η |dΠ/dα(0)|. A hardening
    response (the trapeze effect of a twisting strip) makes the full linear step overshoot many times over; the
    stationary point along the rotation-consistent path is the best that direction offers.

    Parameters
    ----------
    eta : float — the search stops at |dΠ/dα| ≤ η |dΠ/dα(0)| [-], in (0, 1)
    max_evals : int — residual evaluations beyond the full step
    """

    def __init__(self, eta=0.5, max_evals=6):
        if not 0.0 < eta < 1.0:
            raise ValueError(f"energy_eta = {eta!r}: expected a fraction in (0, 1)")
        self.eta = float(eta)
        self.max_evals = int(max_evals)

    def search(self, problem, path, slope, merit, rnorm):
        found = self.stationary(problem, path, slope, merit) if slope < 0 else None
        if found is None:
            return super().search(problem, path, slope, merit, rnorm)
        alpha, state, trial = found
        return alpha, state, trial, problem.norm(trial.res)

    def stationary(self, problem, path, slope, merit):
        """(α, state, evaluation) at the stationary point, or None when no α with a lower potential was found."""
        eta, unk, sliced = self.eta, problem.unk, problem.sliced
        lo, g_lo = 0.0, slope
        hi = 1.0
        side = 0
        for _ in range(10):
            state = path.at(hi)
            out = problem.evaluate(state)
            if out.status == 0 and np.isfinite(out.merit):
                break
            hi *= 0.5  # a plastic point failed or the state is invalid: shorten until it is not
        else:
            return None
        g_hi = path.slope(out.res if not sliced else np.where(unk, out.res, 0.0), hi)
        alpha, best = hi, (state, out)
        g = g_hi
        for _ in range(self.max_evals):
            if g <= eta * abs(slope):
                break
            # dΠ/dα changes sign in (lo, hi): regula falsi, halving the weight of a side kept twice (Illinois)
            alpha = lo - g_lo * (hi - lo) / (g_hi - g_lo)
            state = path.at(alpha)
            out = problem.evaluate(state)
            if out.status != 0 or not np.isfinite(out.merit):
                hi = alpha  # an invalid state inside the bracket: the stationary point lies below it
                continue
            g = path.slope(out.res if not sliced else np.where(unk, out.res, 0.0), alpha)
            best = state, out
            if abs(g) <= eta * abs(slope):
                break
            if g < 0:
                lo, g_lo = alpha, g
                if side == -1:
                    g_hi *= 0.5
                side = -1
            else:
                hi, g_hi = alpha, g
                if side == 1:
                    g_lo *= 0.5
                side = 1
        state, out = best
        if out.status != 0 or not out.merit < merit:
            return None
        return alpha, state, out


class RateRule:
    """A new tangent when a chord step contracts the residual by less than ``rate`` (‖R_new‖/‖R_old‖ > rate).

    rate : float — contraction factor in (0, 1) below which a chord step keeps its factorisation [-]
    """

    def __init__(self, rate=0.25):
        if not 0.0 < rate < 1.0:
            raise ValueError(f"chord rate = {rate!r}: expected a contraction factor in (0, 1)")
        self.rate = float(rate)

    def refresh(self, rate, remaining, factor):
        """Whether a chord step that contracted the residual by ``rate``, with ``remaining`` = ‖R‖/tol still to go,
        should be followed by a new tangent (``factor``: the factorisation in use)."""
        return rate > self.rate


class CostRule(RateRule):
    """:class:`RateRule`, but a slowly contracting factorisation is kept while the chord steps still needed cost
    less than a new one.

    At the contraction ``rate`` the chord steps still needed are ln F / ln(1/rate) (F = ‖R‖/tol, the reduction
    still to go); a new tangent and factorisation cost :func:`refresh_cost` chord steps, plus the chord steps
    after it at the contraction ``self.rate``. A deterministic rule (no timings): a repeated solve makes the same
    choices.
    """

    def refresh(self, rate, remaining, factor):
        if rate <= self.rate:
            return False
        if remaining <= 1.0:
            return True
        chords = np.log(remaining) / np.log(1.0 / rate)
        renewed = refresh_cost(factor) + np.log(remaining) / np.log(1.0 / self.rate)
        return bool(chords > renewed)


def refresh_cost(factor):
    """A new tangent and factorisation in units of chord steps (residual + two triangular solves) [-].

    Measured on the seed tape (BENCHMARKS.md "Tape shell"): at 250 µm (half-band 209) a tangent takes 27 ms and a
    factorisation 32 ms against 19 ms for the solves of a step; the band Cholesky grows as n·kd², a chord step as
    n·kd, and kd/55 (3.8 at 250 µm, 9.0 at 100 µm, half-band 497) fits both.
    """
    return max(2.0, getattr(factor, "kd", 110) / 55.0)


class PlainPredictor:
    """An increment starts from its full predictor (σ = 1) where that lowers the incremental potential."""

    def start(self, problem, x, d, path, res0, merit0):
        """(Π, x, d, σ, evaluation) of the kept start: σ = None and the given (x, d) where no point of the
        predictor's path σ ↦ (x, d) + path(σ) lowers Π below ``merit0`` (res0: the residual at (x, d))."""
        best = (merit0, x, d, None, None)
        du, dw = path(1.0)
        out = problem.evaluate((x + du, d + dw))
        if out.status != 0 or not np.isfinite(out.merit):
            return best
        if out.merit < merit0:
            best = (out.merit, x + du, d + dw, 1.0, out)
        return self._refine(problem, x, d, path, res0, merit0, (du, dw), out, best)

    def _refine(self, problem, x, d, path, res0, merit0, full, out, best):
        return best


class SearchedPredictor(PlainPredictor):
    """An increment starts from the lowest incremental potential found on its predictor's path.

    Π is evaluated at σ = 1 and at the minimiser σ* of the quadratic through Π(0), dΠ/dσ(0) = R(x, d)·p(1) and
    Π(1) (clipped to [0.05, 1.5]); the state of lowest Π of the three is kept. A stiffening tape (the trapeze
    effect) makes each increment shorter than the last, so σ = 1 overshoots.
    """

    def _refine(self, problem, x, d, path, res0, merit0, full, out, best):
        du, dw = full
        free = problem.free
        slope0 = float(np.sum(res0 * np.column_stack([du[free], dw[free]]).ravel()))
        curvature = out.merit - merit0 - slope0
        if slope0 < 0.0 and curvature > 0.0:
            sigma = min(max(-slope0 / (2.0 * curvature), 0.05), 1.5)
            du, dw = path(sigma)
            out = problem.evaluate((x + du, d + dw))
            if out.status == 0 and out.merit < best[0]:
                best = (out.merit, x + du, d + dw, sigma, out)
        return best


class ResidualDecrease:
    """Backtracking to a decrease of ‖R‖: from α = 1, halved up to ``tries`` − 1 times, a step is accepted where
    ‖R‖ falls or, for a Newton step (``floor`` > 0), as soon as α < ``floor`` (a short step along a fresh tangent
    is kept even where the residual grows: the next tangent is built there). A state the problem cannot evaluate
    (status ≠ 0) is halved like a rejected one. The continuum's search (:mod:`.static`).

    floor : float — step length below which a valid step is accepted [-]; 0 for chord steps
    tries : int — evaluations at most
    """

    def __init__(self, floor=0.0, tries=8):
        self.floor = float(floor)
        self.tries = int(tries)

    def start_solve(self):
        """A new equilibrium solve begins (nothing to renew)."""

    def search(self, problem, path, slope, merit, rnorm):
        """(α, state, evaluation, ‖R‖) of the accepted step along ``path``, or None where none is accepted."""
        alpha = 1.0
        for _ in range(self.tries):
            state = path.at(alpha)
            trial = problem.evaluate(state)
            if trial.status != 0:
                alpha *= 0.5
                continue
            rn_t = problem.norm(trial.res)
            if rn_t < rnorm or alpha < self.floor:
                return alpha, state, trial, rn_t
            alpha *= 0.5
        return None
