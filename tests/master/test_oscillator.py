"""Two-mass oscillator through the master vs the analytic amplification matrices (docs/theory/coupling.md §1–2, §6).

Units step exactly (matrix exponentials), so every scheme is the linear map zₙ₊₁ = M zₙ of
rebcosim.master.oscillator_units.analytic; M̂ fitted to the master's trajectory must match it to round-off.
"""

import numpy as np
import pytest
from scipy.linalg import expm

from rebcosim.master.oscillator_units import analytic
from rebcosim.master.oscillator_units.oscillator import (
    BOND,
    identified_matrix,
    oscillator,
    state,
    total_energy,
    trajectory,
)
from rebcosim.master.units import Unit

PARAMS = {"ck": 10.0, "d1": 0.02, "d2": 0.02}  # c_k/c = 10, d = 0.02: the case of docs/theory/coupling.md §2.3


@pytest.mark.parametrize(
    "scheme, config",
    [
        ("jacobi_zoh", {"kind": "jacobi"}),
        ("gs_zoh", {"kind": "gauss_seidel"}),
        ("gs_interp", {"kind": "gauss_seidel", "hold": "interpolate"}),
        (
            "iter_zoh",
            {"kind": "gauss_seidel", "iteration": "tolerance", "max_iterations": 30, "acceleration": "iqn_ils"},
        ),
        (
            "iter_foh",
            {
                "kind": "gauss_seidel",
                "hold": "interpolate",
                "iteration": "tolerance",
                "max_iterations": 30,
                "acceleration": "iqn_ils",
            },
        ),
    ],
)
def test_identified_amplification_matches_analytic(test_fmus, scheme, config):
    H = 0.01
    zs = trajectory(oscillator(test_fmus, H=H, params=PARAMS, **config), t_stop=60 * H)
    M_hat = identified_matrix(zs)
    M = analytic.amplification(H, scheme, **PARAMS)
    # docs/theory/coupling.md §6 item 1: 1e-6 (1e-8 is typical); exact stepping leaves only round-off and the
    # iteration tolerance (1e-13) in M̂
    assert abs(analytic.spectral_radius(M_hat) - analytic.spectral_radius(M)) < 1e-6
    assert np.max(np.abs(M_hat - M)) < 1e-6


def test_algebraic_force_determinant(test_fmus):
    """1-DOF mass with the algebraic force F = −kθ(tₙ): det M = 1 + (k/c)(1 − cos ωH).

    docs/theory/coupling.md §2.4, §6 item 7.
    """
    from rebcosim.master.config import Connection, SchemeConfig, StepConfig
    from rebcosim.master.cosim import CoSimulation

    m, c, k, H = 1.0, 1.0, 10.0, 0.05
    units = {
        "mech": Unit("mech", test_fmus["mass"], {"m": m, "c": c, "d": 0.0, "x0": 0.01, "v0": 0.02}),
        "em": Unit("em", test_fmus["algebraic"], {"k": k}),
    }
    conns = [Connection("em", ("F",), "mech", ("F",)), Connection("mech", ("x",), "em", ("theta",))]
    sim = CoSimulation(units, conns, SchemeConfig(kind="jacobi"), StepConfig(H=H))
    sim.initialize(0.0, 1.0)
    zs = [[sim.outputs()["mech.x"], sim.outputs()["mech.v"]]]
    for _ in range(20):
        sim.advance()
        zs.append([sim.outputs()["mech.x"], sim.outputs()["mech.v"]])
    sim.terminate()
    M_hat = identified_matrix(np.array(zs, dtype=float))
    expected = 1 + (k / c) * (1 - np.cos(np.sqrt(c / m) * H))  # closed form, docs/theory/coupling.md §2.4
    assert abs(analytic.algebraic_det(H, m, c, 0.0, k) - expected) < 1e-10  # the analytic module itself
    assert abs(np.linalg.det(M_hat) - expected) < 1e-8  # fit of 20 exact steps: round-off only


@pytest.mark.parametrize("kind", ["jacobi", "gauss_seidel"])
@pytest.mark.parametrize("H", [0.005, 0.01, 0.02])
def test_port_energy_residuals_sum_to_energy_drift(test_fmus, kind, H):
    """Undamped: Σ (δE_F + δE_x) over the run equals the total energy drift (docs/theory/coupling.md §3, §6 item 5)."""
    sim = oscillator(test_fmus, kind=kind, H=H, params={"ck": 10.0, "d1": 0.0, "d2": 0.0}, bonds=(BOND,))
    sim.initialize(0.0, 1.0)
    E0 = total_energy(sim)
    sim.run()
    drift = total_energy(sim) - E0
    ports = sum(r.energy_residual for r in sim.records)
    sim.terminate()
    assert abs(drift) > 1e-4  # the drift is real (ZOH schemes create energy, κ > 0 in docs/theory/coupling.md §2.2)
    assert abs(ports - drift) <= 1e-3 * abs(drift)  # docs/theory/coupling.md §6 item 5: within 1e-3 relative


def _error_at(test_fmus, H, T, params, z0, **config):
    sim = oscillator(test_fmus, H=H, params=params, z0=z0, **config)
    zs = trajectory(sim, t_stop=T)
    sim.terminate()
    p = {"m1": 1.0, "m2": 1.0, "c1": 1.0, "c2": 1.0, **params}
    A = np.array(  # the monolithic system: the reference solution
        [
            [0, 1, 0, 0],
            [-(p["c1"] + p["ck"]) / p["m1"], -p["d1"] / p["m1"], p["ck"] / p["m1"], 0],
            [0, 0, 0, 1],
            [p["ck"] / p["m2"], 0, -(p["c2"] + p["ck"]) / p["m2"], -p["d2"] / p["m2"]],
        ]
    )
    return float(np.linalg.norm(zs[-1] - expm(A * T) @ np.array(z0)))


@pytest.mark.parametrize(
    "config, order",
    [
        ({"kind": "jacobi"}, 1),
        ({"kind": "gauss_seidel"}, 1),
        ({"kind": "jacobi", "hold": "extrapolate"}, 2),
        (
            {
                "kind": "gauss_seidel",
                "hold": "interpolate",
                "iteration": "tolerance",
                "max_iterations": 30,
                "acceleration": "iqn_ils",
            },
            2,
        ),
        (
            {
                "kind": "jacobi",
                "hold": "interpolate",
                "iteration": "tolerance",
                "max_iterations": 30,
                "acceleration": "iqn_ils",
            },
            2,
        ),
    ],
)
def test_convergence_order(test_fmus, config, order):
    """Global error O(H^{p+1}) for hold degree p (Arnold, Clauß & Schierz 2013; docs/theory/coupling.md §2.7): slope
    1 ± 0.1 or 2 ± 0.1."""
    params = {"ck": 1.0, "d1": 0.1, "d2": 0.1}  # every scheme stable at these H (H*_J-ZOH = 0.134, coupling.md §2.3)
    z0 = (1.0, 0.0, -0.5, 0.2)
    Hs = np.array([0.02, 0.01, 0.005])
    errors = [_error_at(test_fmus, H, 2.0, params, z0, **config) for H in Hs]
    rate = np.polyfit(np.log(Hs), np.log(errors), 1)[0]
    assert abs(rate - order) < 0.1, f"observed order {rate:.3f}, errors {errors}"


@pytest.fixture(scope="module")
def zoh_fmus(tmp_path_factory):
    """The oscillator's units without the input_hold parameter: plain ZOH units like other tools' FMUs."""
    from rebcosim.master.oscillator_units import build_test_fmu

    out = tmp_path_factory.mktemp("zoh_fmus")
    return {kind: build_test_fmu(kind, out, input_hold=False) for kind in ("mass", "coupled")}


@pytest.mark.parametrize("kind, order", [("jacobi", 2), ("gauss_seidel", 1)])
def test_extrapolation_without_input_hold(zoh_fmus, kind, order):
    """Units without input_hold get the mean of the extrapolated ramp (holds.py): Jacobi stays second order;
    Gauss–Seidel holds the fresh values constant and is first order (docs/theory/coupling.md §2.7: GS with ZOH of new
    values)."""
    assert not Unit("u", zoh_fmus["mass"]).has_variable("input_hold")
    params = {"ck": 1.0, "d1": 0.1, "d2": 0.1}
    z0 = (1.0, 0.0, -0.5, 0.2)
    Hs = np.array([0.02, 0.01, 0.005])
    errors = [_error_at(zoh_fmus, H, 2.0, params, z0, kind=kind, hold="extrapolate") for H in Hs]
    rate = np.polyfit(np.log(Hs), np.log(errors), 1)[0]
    assert abs(rate - order) < 0.1, f"observed order {rate:.3f}"


@pytest.mark.parametrize(
    "config",
    [
        {"kind": "gauss_seidel", "hold": "interpolate"},
        {
            "kind": "gauss_seidel",
            "hold": "interpolate",
            "iteration": "tolerance",
            "max_iterations": 30,
            "acceleration": "iqn_ils",
        },
    ],
)
def test_port_energy_residuals_with_ramps_are_second_order(test_fmus, config):
    """With interpolating units the in-step legs of δE_x are trapezoids in time (schemes.energy_residuals), so
    Σ δE − drift is O(H²): halving H divides it by 4 (slope 2 ± 0.2 over H = 0.02, 0.01, 0.005)."""
    Hs = np.array([0.02, 0.01, 0.005])
    gaps = []
    for H in Hs:
        sim = oscillator(test_fmus, H=H, params={"ck": 10.0, "d1": 0.0, "d2": 0.0}, bonds=(BOND,), **config)
        sim.initialize(0.0, 1.0)
        E0 = total_energy(sim)
        sim.run()
        gaps.append(abs(sum(r.energy_residual for r in sim.records) - (total_energy(sim) - E0)))
        sim.terminate()
    rate = np.polyfit(np.log(Hs), np.log(gaps), 1)[0]
    assert abs(rate - 2) < 0.2, f"slope {rate:.3f}, gaps {gaps}"


@pytest.mark.parametrize("scheme, ramps", [("jacobi_extrap", True), ("jacobi_extrap_mid", False)])
def test_extrapolation_follows_its_analytic_map(test_fmus, zoh_fmus, scheme, ramps):
    """Jacobi with extrapolation: from the third communication point the master's trajectory is the linear map of
    analytic.amplification(scheme) on w = (zₙ, zₙ₋₁[, eₙ₋₁]) to round-off (exact stepping)."""
    H = 0.01
    sim = oscillator(test_fmus if ramps else zoh_fmus, kind="jacobi", hold="extrapolate", H=H, params=PARAMS)
    sim.initialize(0.0, 1.0)
    zs, es = [state(sim)], [None]
    for _ in range(30):
        sim.advance()
        zs.append(state(sim))
        es.append(sim.state.applied.copy())  # eₙ: the end values the units ramped to
    sim.terminate()
    M = analytic.amplification(H, scheme, **PARAMS)
    w = np.concatenate([zs[2], zs[1], es[2]] if ramps else [zs[2], zs[1]])
    for n in range(3, len(zs)):
        w = M @ w
        assert np.max(np.abs(w[:4] - zs[n])) < 1e-12  # |z| ~ 1: round-off of n exact steps
