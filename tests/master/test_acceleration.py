"""Coupling acceleration (docs/theory/coupling.md §2.5, §6 item 6): on linear maps and on the oscillator interface."""

import numpy as np
import pytest

from rebcosim.master.acceleration import IQNILS, Aitken, ConstantRelaxation, make_acceleration
from rebcosim.master.config import AccelerationConfig
from rebcosim.master.errors import ConfigError, DivergenceError, StepTooSmall
from rebcosim.master.oscillator_units import analytic
from rebcosim.master.oscillator_units.oscillator import oscillator, state


def _iterate(acc, G, u0, tol=1e-12, max_it=50):
    """Evaluations until |G(u) − u| ≤ tol·(1 + |G(u)|)."""
    acc.initialize(u0.size)
    acc.start_step()
    u = u0
    for k in range(1, max_it + 1):
        g = G(u)
        if np.linalg.norm(g - u) <= tol * (1 + np.linalg.norm(g)):
            return k, g
        u = acc.accelerate(u, g)
    raise AssertionError("no convergence")


def test_constant_relaxation_is_a_convex_combination():
    acc = ConstantRelaxation(0.4)
    # 0.6·1 + 0.4·3.5 = 2.0 (the preCICE unit-test style: a value you can check by hand)
    assert acc.accelerate(np.array([1.0]), np.array([3.5]))[0] == pytest.approx(2.0, abs=1e-15)


@pytest.mark.parametrize("a", [-4.2, -0.9, 0.5, 3.0])
def test_aitken_scalar_linear_in_three_evaluations(a):
    """G(u) = a u + b: after two residuals Aitken's ω = 1/(1 − a) is exact (Küttler & Wall 2008), even at
    |a| = 4.2 where plain iteration diverges (docs/theory/coupling.md §2.5): 3 evaluations, the third confirming."""
    b = 2.0
    k, g = _iterate(Aitken(initial_relaxation=0.1), lambda u: a * u + b, np.array([0.0]))
    assert k <= 3
    assert g[0] == pytest.approx(b / (1 - a), rel=1e-12)


@pytest.mark.parametrize("m", [1, 3, 8])
def test_iqn_ils_linear_in_m_plus_2_evaluations(m):
    """Linear G with a divergent Jacobian (spectral radius 3): IQN-ILS ≡ GMRES (Walker & Ni 2011), so the
    fixed point is reached after ≤ m + 1 updates, i.e. ≤ m + 2 evaluations."""
    rng = np.random.default_rng(1)
    J = rng.normal(size=(m, m))
    J *= 3 / max(abs(np.linalg.eigvals(J)))
    b = rng.normal(size=m)
    k, g = _iterate(IQNILS(initial_relaxation=0.1), lambda u: J @ u + b, np.zeros(m), tol=1e-10)
    assert k <= m + 2
    assert np.allclose(g, np.linalg.solve(np.eye(m) - J, b), rtol=1e-8, atol=1e-10)


def test_iqn_ils_reuse_needs_fewer_evaluations():
    """With columns of past steps, a time-invariant linear interface converges from the first update."""
    rng = np.random.default_rng(2)
    m = 4
    J = rng.normal(size=(m, m)) * 0.5
    counts = {}
    for reuse in (0, 3):
        acc = IQNILS(initial_relaxation=0.1, reuse=reuse)
        steps = []
        for _ in range(5):
            b = rng.normal(size=m)
            k, _ = _iterate(acc, lambda u, b=b: J @ u + b, np.zeros(m), tol=1e-10)
            acc.end_step()
            steps.append(k)
        counts[reuse] = steps
    assert max(counts[3][2:]) <= 3 < min(counts[0][2:])  # m + 1 columns known: one update hits the fixed point


def test_forget_drops_the_history_of_earlier_steps():
    """After ``forget`` an IQN-ILS with reused columns iterates as a new one, bit for bit (the master's first retry of
    a failed step); Aitken restarts from its initial ω. ``forget`` says whether there was anything to drop."""
    rng = np.random.default_rng(4)
    m = 3
    J = rng.normal(size=(m, m)) * 0.5
    b = rng.normal(size=m)

    def trace(acc):
        acc.start_step()
        u, out = np.zeros(m), []
        for _ in range(4):
            u = acc.accelerate(u, J @ u + b)
            out.append(u.copy())
        return np.array(out)

    used = IQNILS(initial_relaxation=0.3, reuse=2)
    used.initialize(m)
    assert not used.forget()  # nothing learnt yet
    trace(used)
    used.end_step()
    assert used.past and not np.array_equal(trace(used), trace(_fresh_iqn(m)))  # the reused columns act
    assert used.forget() and used.past == []
    assert np.array_equal(trace(used), trace(_fresh_iqn(m)))
    aitken = Aitken(initial_relaxation=0.4)
    aitken.initialize(1)
    aitken.start_step()
    u = aitken.accelerate(np.array([0.0]), np.array([1.0]))
    aitken.accelerate(u, 3 - 2 * u)
    aitken.end_step()
    assert aitken.last_step_omega != 0.4 and aitken.forget() and aitken.last_step_omega == 0.4
    assert not aitken.forget()


def test_restart_goes_on_from_the_given_evaluation_without_any_column():
    """``restart(u, g)`` (the master's answer to a stagnating iteration): every column is dropped, the reused ones
    too, and the next iterate is u + ω₀ (g − u); the step after it builds its columns from that point on."""
    rng = np.random.default_rng(5)
    m = 3
    J = rng.normal(size=(m, m)) * 0.4
    b = rng.normal(size=m)
    acc = IQNILS(initial_relaxation=0.3, reuse=2)
    acc.initialize(m)
    acc.start_step()
    u = np.zeros(m)
    for _ in range(3):
        u = acc.accelerate(u, J @ u + b)
    acc.end_step()
    acc.start_step()
    u0 = rng.normal(size=m)
    acc.accelerate(u0, J @ u0 + b)
    best = rng.normal(size=m)
    nxt = acc.restart(best, J @ best + b)
    assert acc.past == [] and acc.columns == 0 and acc.restarts == 1
    assert np.array_equal(nxt, best + 0.3 * (J @ best + b - best))
    following = acc.accelerate(nxt, J @ nxt + b)  # one column now: the difference to the restart point
    assert acc.columns == 1 and np.all(np.isfinite(following))


def _fresh_iqn(m):
    acc = IQNILS(initial_relaxation=0.3, reuse=2)
    acc.initialize(m)
    return acc


def test_qr_filter_drops_dependent_columns():
    """Repeated residual differences are linearly dependent; the QR2 filter keeps a solvable system."""
    acc = IQNILS(initial_relaxation=0.5, filter_tol=1e-8)
    acc.initialize(2)
    acc.start_step()
    u = np.zeros(2)
    for _ in range(4):  # G(u) = (u₀/2 + 1, 0): the second component never changes → rank-1 differences
        u = acc.accelerate(u, np.array([0.5 * u[0] + 1.0, 0.0]))
    assert acc.columns == 1
    assert u[0] == pytest.approx(2.0, rel=1e-12)


def test_config_errors_name_the_key():
    with pytest.raises(ConfigError, match=r"acceleration.relaxation = 0: must be in \(0, 1\]"):
        AccelerationConfig(kind="constant", relaxation=0)
    with pytest.raises(ConfigError, match="acceleration.kind"):
        make_acceleration(AccelerationConfig(kind="broyden"))


# -- on the FMU interface: GS iteration on F with end-value ZOH, c_k = 100, H = 0.3 → a(H) = 4.3 -----------------
DIVERGENT = {"H": 0.3, "params": {"ck": 100.0, "d1": 0.0, "d2": 0.0}}


def test_plain_iteration_diverges_on_the_interface(test_fmus):
    assert abs(analytic.gs_slope(0.3, ck=100.0)) > 1  # plain iteration diverges iff |a| > 1 (coupling.md §2.5)
    sim = oscillator(test_fmus, kind="gauss_seidel", iteration="tolerance", max_iterations=12, tol=1e-8, **DIVERGENT)
    sim.initialize(0.0, 1.0)
    with pytest.raises(StepTooSmall, match="did not converge at t = 0.0 s, H = 0.3 s after 12") as info:
        sim.advance()  # fixed H (H_min = H): no room for a cut
    sim.terminate()
    assert isinstance(info.value.cause, DivergenceError)
    r = info.value.cause.residuals
    assert r[-1] > 10 * r[0]


@pytest.mark.parametrize("acceleration, limit", [("aitken", 3), ("iqn_ils", 3)])
def test_gs_interface_aitken_and_iqn(test_fmus, acceleration, limit):
    """One scalar unknown (F): Aitken ≤ 3 evaluations, IQN-ILS ≤ m + 2 = 3 (docs/theory/coupling.md §6 item 6)."""
    sim = oscillator(
        test_fmus,
        kind="gauss_seidel",
        iteration="tolerance",
        max_iterations=12,
        tol=1e-9,
        acceleration=acceleration,
        **DIVERGENT,
    )
    sim.initialize(0.0, 1.0)
    counts = [sim.advance().iterations for _ in range(5)]
    sim.terminate()
    assert max(counts) <= limit


def test_jacobi_interface_iqn_m_plus_2(test_fmus):
    """Jacobi iteration accelerates all of F, x₁, v₁ (m = 3): ≤ m + 2 = 5 evaluations (docs/theory/coupling.md §2.5)."""
    sim = oscillator(
        test_fmus,
        kind="jacobi",
        iteration="tolerance",
        max_iterations=20,
        tol=1e-9,
        acceleration="iqn_ils",
        **DIVERGENT,
    )
    sim.initialize(0.0, 1.0)
    counts = [sim.advance().iterations for _ in range(5)]
    sim.terminate()
    assert max(counts) <= 3 + 2


def test_linear_predictor_starts_closer_and_converges_to_the_same_answer(test_fmus):
    """``scheme.predictor = linear`` starts each iterated step on the line through the last two coupling values. On
    the oscillator (H = 0.01 s) the constant start's first residual grows with the motion it ignores (measured
    0.027 at step 2, 0.21 at step 8), the linear start's stays at the first extrapolated step's level (0.031–0.030);
    the converged trajectory is the same to the tolerance (1e-9; values of order 1, so 1e-7 after 30 steps)."""
    runs = {}
    for predictor in ("constant", "linear"):
        sim = oscillator(
            test_fmus,
            kind="gauss_seidel",
            hold="interpolate",
            iteration="tolerance",
            max_iterations=20,
            tol=1e-9,
            acceleration="iqn_ils",
            predictor=predictor,
        )
        sim.initialize(0.0, 1.0)
        records = [sim.advance() for _ in range(30)]
        runs[predictor] = ([r.residuals[0] for r in records], state(sim), sum(r.iterations for r in records))
        sim.terminate()
    constant, linear = runs["constant"], runs["linear"]
    assert linear[0][0] == constant[0][0]  # the first step has no earlier value to extrapolate from
    assert max(linear[0][1:8]) <= 1.05 * linear[0][1]  # flat while the constant start's grows
    assert constant[0][7] > 5 * linear[0][7]
    assert np.allclose(linear[1], constant[1], rtol=0, atol=1e-7)
    assert linear[2] <= constant[2]
