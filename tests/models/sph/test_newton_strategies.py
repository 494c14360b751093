"""The Newton solver's strategies (models/sph/solvers/newton_strategies.py) on a quadratic potential.

Π(x) = ½ k |x − x*|² over the positions of n particles (the directors carry no energy): its residual is
k (x − x*), its minimiser x*, and along a straight path x + α Δx its slope dΠ/dα is linear in α, so a regula-falsi
step lands on the stationary point and the quadratic fit of a predictor is exact (to round-off, 1e-12 here).
"""

import numpy as np
import pytest

from rebcosim.models.sph.solvers.newton_strategies import (
    CostRule,
    EnergySearch,
    Evaluation,
    PlainPredictor,
    RateRule,
    ResidualBacktracking,
    SearchedPredictor,
)

K = 3.0
N = 4
TARGET = np.arange(3.0 * N).reshape(N, 3) / 10.0


class Quadratic:
    """The problem interface the strategies see, for Π = ½ K |x − TARGET|²."""

    free = np.arange(N)
    unk = np.ones(6 * N, dtype=bool)
    sliced = False

    def evaluate(self, state, want_tangent=False):
        x, _ = state
        res = np.zeros((N, 6))
        res[:, :3] = K * (x - TARGET)
        merit = 0.5 * K * float(np.sum((x - TARGET) ** 2))
        return Evaluation(res.ravel(), 0, None, None, 0.0, merit, None)

    def norm(self, res):
        return float(np.linalg.norm(res))


class Line:
    """The straight path x + α Δx (directors fixed)."""

    def __init__(self, x, dx):
        self.x, self.dx = x, dx

    def at(self, alpha):
        return self.x + alpha * self.dx, np.zeros_like(self.x)

    def slope(self, res, alpha):
        return float(np.sum(res.reshape(N, 6)[:, :3] * self.dx))


def _start(overshoot):
    """The problem, a path whose full step goes ``overshoot`` times the Newton step, and Π, dΠ/dα, ‖R‖ at α = 0."""
    problem = Quadratic()
    x0 = np.zeros((N, 3))
    path = Line(x0, overshoot * (TARGET - x0))
    ev = problem.evaluate((x0, x0))
    return problem, path, path.slope(ev.res, 0.0), ev.merit, problem.norm(ev.res)


def test_energy_search_stops_at_the_stationary_point_of_the_potential():
    problem, path, slope, merit, rnorm = _start(4.0)  # the minimum at α = 1/4
    search = EnergySearch(eta=0.5)
    search.start_solve()
    alpha, (x, _), trial, rn = search.search(problem, path, slope, merit, rnorm)
    assert alpha == pytest.approx(0.25, rel=1e-12)
    assert rn == pytest.approx(0.0, abs=1e-12 * rnorm)


def test_residual_backtracking_halves_an_overshooting_step_after_its_free_passes():
    # the full step of 4× the Newton step raises ‖R‖ 3× and Π 9×: taken twice per solve (the watchdog), then
    # halved to α = 0.5 (x = 2 x*: ‖R‖ = ‖R₀‖ and Π = Π₀, neither lower) and to α = 0.25, the minimum
    problem, path, slope, merit, rnorm = _start(4.0)
    search = ResidualBacktracking()
    search.start_solve()
    alphas = [search.search(problem, path, slope, merit, rnorm)[0] for _ in range(3)]
    assert alphas == [1.0, 1.0, 0.25]


def test_searched_predictor_starts_at_the_minimum_along_the_predictor_and_plain_at_its_end():
    problem = Quadratic()
    x0 = np.zeros((N, 3))
    ev = problem.evaluate((x0, x0))
    guess = 1.6 * TARGET  # the minimum at σ = 1/1.6 = 0.625
    path = lambda s: (s * guess, np.zeros_like(guess))  # noqa: E731
    merit, x, _, sigma, _ = SearchedPredictor().start(problem, x0, x0, path, ev.res, ev.merit)
    assert sigma == pytest.approx(0.625, rel=1e-12)
    assert merit == pytest.approx(0.0, abs=1e-12 * ev.merit)
    _, x, _, sigma, _ = PlainPredictor().start(problem, x0, x0, path, ev.res, ev.merit)
    assert sigma == 1.0 and np.array_equal(x, guess)
    _, x, _, sigma, _ = PlainPredictor().start(problem, x0, x0, lambda s: (2.5 * s * TARGET, x0), ev.res, ev.merit)
    assert sigma is None and x is x0  # Π(σ = 1) = 2.25 Π(0): the start stays


def test_chord_rules():
    # the rate rule renews at a contraction above its rate; the cost rule keeps a factorisation (kd = 209: 3.8
    # chord steps a renewal) while ln F / ln(1/rate) chord steps cost less than the renewal plus ln F / ln 4
    assert RateRule(0.25).refresh(0.3, 1e4, None) and not RateRule(0.25).refresh(0.2, 1e4, None)

    class Factor:
        kd = 209

    assert not CostRule(0.25).refresh(0.4, 1e4, Factor())  # 10.1 against 3.8 + 6.6
    assert CostRule(0.25).refresh(0.5, 1e4, Factor())  # 13.3 against 10.4
    assert CostRule(0.25).refresh(0.5, 1.0, Factor())  # at the tolerance: renew
