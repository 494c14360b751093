"""Stability limits of the coupling schemes (docs/theory/coupling.md §2.2, §2.3; §6 items 2, 3).

ρ is identified from master trajectories (least-squares M̂) and compared with the closed-form limits
H* = 4d/(3c_k) (Jacobi-ZOH) and 4d/c_k (GS-ZOH) at c_k/c = 10, d = 0.02.
"""

import numpy as np
import pytest

from rebcosim.master.oscillator_units import analytic
from rebcosim.master.oscillator_units.oscillator import identified_matrix, oscillator, trajectory

CK, D = 10.0, 0.02
PARAMS = {"ck": CK, "d1": D, "d2": D}


def rho_master(fmus, H, kind):
    """Spectral radius of M̂ fitted to 40 master steps of size H."""
    sim = oscillator(fmus, kind=kind, H=H, params=PARAMS)
    zs = trajectory(sim, t_stop=40 * H)
    sim.terminate()
    return analytic.spectral_radius(identified_matrix(zs))


@pytest.mark.parametrize(
    "kind, stable_H, unstable_H",
    [("jacobi", 0.002, 0.004), ("gauss_seidel", 0.004, 0.010)],  # docs/theory/coupling.md §6 item 2
)
def test_stable_and_unstable_step(test_fmus, kind, stable_H, unstable_H):
    assert rho_master(test_fmus, stable_H, kind) < 1
    assert rho_master(test_fmus, unstable_H, kind) > 1


@pytest.mark.slow
@pytest.mark.ci
@pytest.mark.parametrize("kind, formula", [("jacobi", 4 * D / (3 * CK)), ("gauss_seidel", 4 * D / CK)])
def test_stability_limit_from_master_runs(test_fmus, kind, formula):
    """Bisection on ρ̂(H) = 1 over master runs; H* within 2 % of the closed form (docs/theory/coupling.md §2.3)."""
    low, high = 0.7 * formula, 1.3 * formula
    assert rho_master(test_fmus, low, kind) < 1 < rho_master(test_fmus, high, kind)
    while high - low > 2e-3 * formula:
        mid = 0.5 * (low + high)
        if rho_master(test_fmus, mid, kind) < 1:
            low = mid
        else:
            high = mid
    H_star = 0.5 * (low + high)
    assert abs(H_star - formula) < 0.02 * formula  # the closed form is a first-order (small-ζ) result (§2.3)


@pytest.mark.parametrize("scheme, formula", [("jacobi_zoh", 4 * D / (3 * CK)), ("gs_zoh", 4 * D / CK)])
def test_analytic_stability_limit(scheme, formula):
    """The exact H* of the amplification matrix agrees with the delay-as-damping rule within 2 %
    (docs/theory/coupling.md §2.3)."""
    assert abs(analytic.stability_limit(scheme, **PARAMS) - formula) < 0.02 * formula


@pytest.mark.parametrize(
    "scheme, kappa", [("jacobi_zoh", 3 / 8), ("gs_zoh", 1 / 8), ("gs_interp", 1 / 4), ("iter_zoh", 1 / 8)]
)
@pytest.mark.parametrize("ck", [1.0, 10.0, 100.0])
def test_undamped_growth_coefficient(scheme, kappa, ck):
    """d = 0: ρ = 1 + κ c_k H²/m + O(H⁴) (docs/theory/coupling.md §2.2); κ within 1 % at ωH = 0.01."""
    omega = np.sqrt(1 + 2 * ck)  # out-of-phase mode of equal masses, c = 1
    H = 0.01 / omega
    r = analytic.rho(H, scheme, ck=ck, d1=0.0, d2=0.0)
    assert abs((r - 1) / (ck * H**2) - kappa) < 0.01 * kappa


def test_iterated_interpolation_is_energy_neutral():
    """d = 0, iterated to convergence with FOH interpolation: |λ| = 1 exactly (trapezoidal-like,
    docs/theory/coupling.md §2.2)."""
    M = analytic.amplification(0.01, "iter_foh", ck=10.0, d1=0.0, d2=0.0)
    assert np.allclose(np.abs(np.linalg.eigvals(M)), 1.0, atol=1e-12)  # round-off of a 4 × 4 eigenproblem


def test_gs_iteration_slope_matches_formula(test_fmus):
    """Plain GS iteration on F with end-value ZOH contracts by a(H) per evaluation
    (docs/theory/coupling.md §2.5, §6 item 6)."""
    H, ck = 0.1, 100.0
    sim = oscillator(
        test_fmus,
        kind="gauss_seidel",
        iteration="fixed",
        max_iterations=6,
        H=H,
        params={"ck": ck, "d1": 0.0, "d2": 0.0},
    )
    sim.initialize(0.0, 1.0)
    record = sim.advance()
    sim.terminate()
    r = np.array(record.residuals)
    ratios = r[1:] / r[:-1]  # |r_{k+1}| / |r_k| of a scalar linear map: |a|
    a = analytic.gs_slope(H, ck=ck)
    assert abs(a - (-0.2701)) < 1e-3  # docs/theory/coupling.md §2.5: −0.2701 at H = 0.1, c_k = 100
    assert np.all(np.abs(ratios[:4] - abs(a)) < 0.01 * abs(a))
    assert record.extra["contraction"] == pytest.approx(ratios[-1], rel=1e-12)  # the logged ρ_est
