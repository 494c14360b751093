"""Analytic TLSPH tangent vs the coloured finite-difference Jacobian on small random deformed states."""

import numpy as np
import pytest

from rebcosim.models.common import TapeMaterial
from rebcosim.models.sph.solid.tlsph import TLSPHSolid
from rebcosim.models.sph.solvers.static import FDJacobian

E, NU = 1e9, 0.3


def _material(sigma_y):
    return TapeMaterial(density=1000.0, youngs_modulus=E, shear_modulus=E / (2 * (1 + NU)), yield_stress=sigma_y)


def _deformed(lattice, dim, plane, stress, sigma_y, seed=1):
    """A small body and a random state: noise of 1 % of dx on a smooth field with strains of ~2 %."""
    dx = 0.1
    x = lattice([5, 4, 4] if dim == 3 else [6, 5], dx)
    body = TLSPHSolid(x, dx, _material(sigma_y), stress=stress, plane=plane)
    rng = np.random.default_rng(seed)
    u = 1e-2 * dx * rng.normal(size=x.shape) + 0.02 * x * x[:, ::-1]
    return body, u.ravel()


def _rel_diff(a, b):
    return np.abs(a - b).max() / np.abs(a).max()


@pytest.mark.parametrize("dim,plane", [(2, "stress"), (3, "strain")])
@pytest.mark.parametrize("stress", ["linear", "svk"])
def test_elastic_tangent_matches_finite_differences(lattice, dim, plane, stress):
    body, u = _deformed(lattice, dim, plane, stress, np.inf)
    jac = body.tangent(u).toarray()
    fd = FDJacobian(body, rel_step=1e-6)(u).toarray()
    if stress == "linear":
        # the stress is linear in u, so the difference quotient is exact up to round-off: |f| ε_mach / (1e-7 m)
        # ~ 1e-16 × |f|/|J| / 1e-7 ≈ 1e-10 relative here; the hourglass term is slightly nonlinear (x/|x|²)
        assert _rel_diff(jac, fd) < 1e-7
    else:
        # forward differences with step s = 1e-6 h err by ½ s |∂²f/∂u²| / |J| ~ s × strain scale: measured 1.5e-6
        assert _rel_diff(jac, fd) < 1e-5
    # the stress part is symmetric (the Hessian of Σ V ψ); only the hourglass term (α_hg = 0.1) breaks it
    assert _rel_diff(jac, jac.T) < 1e-2
    no_hg = TLSPHSolid(body.x_ref, body.spacing, body.material, stress=stress, plane=plane, hourglass=0.0)
    jac0 = no_hg.tangent(u).toarray()
    assert _rel_diff(jac0, jac0.T) < 1e-13  # a Hessian: symmetric to round-off


@pytest.mark.parametrize("dim,plane", [(2, "stress"), (3, "strain")])
def test_plastic_tangent_is_the_limit_of_finite_differences(lattice, dim, plane):
    # σ_y = 2 MPa is exceeded everywhere at 2 % strain: every particle is on the consistent return-map tangent
    body, u = _deformed(lattice, dim, plane, "svk", 2e6)
    jac = body.tangent(u).toarray()
    assert np.all(body._dep_trial > 0)
    err = [_rel_diff(jac, FDJacobian(body, rel_step=s)(u).toarray()) for s in (1e-6, 1e-7)]
    # forward differences are first order in the step: the error must fall tenfold with the step, to ±10 %
    # (measured 1.2e-5 → 1.2e-6 in 3-D); a wrong tangent would leave an error floor instead
    assert err[0] / err[1] == pytest.approx(10.0, rel=0.1)
    assert err[0] < 1e-3


def test_tangent_leaves_the_trial_state_at_q(lattice):
    # the solvers rely on it, as on FDJacobian: the stress and trial plastic state afterwards are those at q
    body, u = _deformed(lattice, 2, "stress", "svk", 2e6)
    body.evaluate(u.reshape(body.n, 2))
    grad_u, cauchy, dep = body.grad_u.copy(), body.cauchy.copy(), body._dep_trial.copy()
    body.evaluate(np.zeros((body.n, 2)))
    jac = body.tangent(u)
    assert np.array_equal(body.grad_u, grad_u) and np.array_equal(body.cauchy, cauchy)
    assert np.array_equal(body._dep_trial, dep)
    assert jac.shape == (body.n_dof, body.n_dof) and jac.blocksize == (2, 2)


@pytest.mark.parametrize("stress", ["linear", "svk"])
def test_taylor_remainder_is_second_order(lattice, stress):
    # ‖f(u + εv) − f(u) − ε J v‖ = O(ε²) only if J is the exact derivative (a wrong J leaves O(ε)); halving ε
    # must quarter the remainder (ratio 4 ± 5 %: the O(ε³) term at ε ≤ 1e-3 dx is ~1e-3 of it)
    body, u = _deformed(lattice, 3, "strain", stress, 2e6)
    v = 1e-2 * np.random.default_rng(7).normal(size=u.size)  # 1 % of dx per unit ε
    f0 = body.internal_forces(u).copy()
    jv = body.tangent(u) @ v
    rem = [np.linalg.norm(body.internal_forces(u + e * v) - f0 - e * jv) for e in (1e-2, 5e-3, 2.5e-3)]
    assert rem[0] / rem[1] == pytest.approx(4.0, rel=0.05) and rem[1] / rem[2] == pytest.approx(4.0, rel=0.05)


@pytest.mark.parametrize("sigma_y", [np.inf, 2e6])
def test_matrix_free_operator_is_the_assembled_tangent(lattice, sigma_y):
    # the same sums in another order: equal to round-off (1e-13 of the largest entry)
    body, u = _deformed(lattice, 3, "strain", "svk", sigma_y)
    jac = body.tangent(u).tocsr()
    op = body.tangent_operator(u)
    v = np.random.default_rng(3).normal(size=u.size)
    assert _rel_diff(jac @ v, op.matvec(v)) < 1e-13
    diag = np.stack([jac[3 * a : 3 * a + 3, 3 * a : 3 * a + 3].toarray() for a in range(body.n)])
    assert _rel_diff(diag, op.block_diagonal()) < 1e-13
    # the operator holds its own copy of the state: a later evaluation elsewhere does not change it
    body.evaluate(np.zeros((body.n, 3)))
    assert _rel_diff(jac @ v, op.matvec(v)) < 1e-13


def test_tangent_annihilates_rigid_body_modes(lattice):
    # a free body: translations and (at u = 0, small strain) infinitesimal rotations cost no energy, so J maps
    # each of the 6 rigid modes to zero — to round-off, as corrected gradients are exact for linear fields
    from rebcosim.models.sph.solvers.static import _rigid_modes

    dx = 0.1
    x = lattice([5, 4, 4], dx)
    body = TLSPHSolid(x, dx, _material(np.inf), stress="linear")
    jac = body.tangent(np.zeros(body.n_dof))
    modes = _rigid_modes(x - x.mean(axis=0)).reshape(body.n_dof, 6)
    scale = np.abs(jac).max() * dx  # |J| times a unit rotation's displacement
    assert np.abs(jac @ modes).max() < 1e-12 * scale  # sums of ~400 terms of size |J| dx: round-off ~1e-14
    # a strain mode is not annihilated: the check has teeth
    stretch = (x * [1.0, 0.0, 0.0]).reshape(-1)
    assert np.abs(jac @ stretch).max() > 1e-3 * scale


@pytest.mark.slow
def test_threaded_tangent_is_bit_identical_to_the_serial_one(lattice, monkeypatch):
    # each block row is written by one loop iteration in the same order whatever the row blocks
    # (docs/contributing.md §3: parallel only where the result does not depend on the thread count)
    import numba

    from rebcosim.models.sph.solid import tlsph

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("needs NUMBA_NUM_THREADS ≥ 2")
    body, u = _deformed(lattice, 3, "strain", "svk", 2e6)
    v = np.random.default_rng(5).normal(size=u.size)
    serial = body.tangent(u)
    op = body.tangent_operator(u)
    jv, diag = op.matvec(v), op.block_diagonal()
    monkeypatch.setattr(tlsph, "PARALLEL_MIN_PAIRS", 0)  # force the threaded row kernels on this small body
    numba.set_num_threads(2)
    threaded = body.tangent(u)
    op = body.tangent_operator(u)
    assert np.array_equal(threaded.data, serial.data) and np.array_equal(threaded.indices, serial.indices)
    assert np.array_equal(op.matvec(v), jv) and np.array_equal(op.block_diagonal(), diag)
