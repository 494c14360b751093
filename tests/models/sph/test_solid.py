"""TLSPH solid: patch test, rigid rotation, momentum conservation, hourglass, rollback (docs/theory/sph.md §6.5)."""

import numpy as np
import pytest

from rebcosim.models.common import ModelInputError, TapeMaterial
from rebcosim.models.sph.solid.tlsph import TLSPHSolid

E, NU = 1e9, 0.3
ELASTIC = TapeMaterial(density=1000.0, youngs_modulus=E, shear_modulus=E / (2 * (1 + NU)), yield_stress=np.inf)


def _rot(dim, theta):
    r = np.eye(dim)
    r[0, 0] = r[1, 1] = np.cos(theta)
    r[0, 1], r[1, 0] = -np.sin(theta), np.sin(theta)
    return r


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("stress", ["linear", "svk"])
def test_linear_patch_test(lattice, dim, stress):
    # Corrected gradients are exact for linear fields (Bonet & Lok 1999): F = I + A on every particle,
    # surface included, and the interior forces of the uniform stress vanish (docs/theory/sph.md §6.5)
    dx = 0.1
    x = lattice([7] * dim, dx)
    body = TLSPHSolid(x, dx, ELASTIC, stress=stress)
    a = np.random.default_rng(0).normal(size=(dim, dim)) * 1e-3
    f = body.evaluate(x @ a.T)
    expected = np.eye(3)
    expected[:dim, :dim] += a
    assert np.abs(body.deformation_gradient - expected).max() < 1e-14  # round-off of O(1) sums
    interior = np.all(np.abs(x - x.mean(axis=0)) < 0.5 * 7 * dx - body.kernel.support(body.h) - 1e-9, axis=1)
    assert interior.any()
    stress_scale = E * np.abs(a).max() * dx ** (dim - 1)  # σ · face area: the size of one particle's force
    assert np.abs(f[interior]).max() < 1e-10 * stress_scale
    # Newton's third law: the pair forces cancel in total (hourglass force is antisymmetric too)
    assert np.abs(f.sum(axis=0)).max() < 1e-10 * stress_scale


@pytest.mark.parametrize("dim", [2, 3])
def test_rigid_rotation_of_90_degrees_gives_zero_stress_with_svk(lattice, dim):
    dx = 0.1
    x = lattice([6] * dim, dx)
    svk = TLSPHSolid(x, dx, ELASTIC, stress="svk")
    u = x @ _rot(dim, np.pi / 2).T - x
    f = svk.evaluate(u)
    scale = E * dx ** (dim - 1)  # force of a unit strain on one particle
    assert np.abs(svk.cauchy).max() < 1e-12 * E  # round-off: F exact, FᵀF = I to 1e-16
    assert np.abs(f).max() < 1e-12 * scale
    # the small-strain law is not rotation-invariant: ε = sym(R) − I = −I in-plane, σ ~ E (why SVK exists)
    lin = TLSPHSolid(x, dx, ELASTIC, stress="linear")
    lin.evaluate(u)
    assert np.abs(lin.cauchy).max() > 0.5 * E


def test_hourglass_penalty_stiffens_the_checkerboard_mode_linearly_in_alpha(lattice):
    # f^hg = −α E Σ V V W δ/X² x̂ (Ganzenmüller 2015) is linear in α_hg and, for small u, in u; it adds
    # stiffness (u·K_hg u > 0) to the checkerboard mode it targets.
    dx = 0.1
    x = lattice([8, 8], dx)
    ij = np.rint(x / dx - 0.5).astype(int)
    mode = np.zeros_like(x)
    mode[:, 0] = 1e-7 * (-1.0) ** (ij[:, 0] + ij[:, 1])  # checkerboard: the mode the penalty targets
    work = {}
    energy = {}
    for alpha in (0.0, 0.1, 0.2):
        body = TLSPHSolid(x, dx, ELASTIC, hourglass=alpha)
        work[alpha] = -np.sum(body.evaluate(mode) * mode)  # u·K u
        energy[alpha] = body.energy()["hourglass"]
    assert energy[0.0] == 0.0 and work[0.1] > work[0.0] > 0
    # exact proportionality in α up to round-off (the elastic part is subtracted: relative 1e-9 of it)
    assert work[0.2] - work[0.0] == pytest.approx(2 * (work[0.1] - work[0.0]), rel=1e-8)
    assert energy[0.2] == pytest.approx(2 * energy[0.1], rel=1e-12)
    # the energy ½Σkδ² is the pair potential with F held fixed, so it matches ½u·K_hg u only to the share of
    # δ that comes through F (≈ 5 % for this mode); it must be of that size and positive
    assert energy[0.1] == pytest.approx(0.5 * (work[0.1] - work[0.0]), rel=0.1)


def test_state_roundtrip_is_bit_identical(lattice):
    dx = 0.1
    x = lattice([6, 5], dx)
    mat = TapeMaterial(density=1000.0, youngs_modulus=E, shear_modulus=E / 2.6, yield_stress=1e6)
    body = TLSPHSolid(x, dx, mat)
    u = 0.01 * x * x[:, ::-1]
    body.evaluate(u)
    body.u[...] = u
    body.commit()
    saved = body.get_state()
    f_ref = body.evaluate(body.u).copy()
    body.evaluate(2 * u)
    body.u[...] = 2 * u
    body.commit()
    body.set_state(saved)
    assert np.array_equal(body.evaluate(body.u), f_ref)
    assert np.array_equal(body.eps_p, saved["eps_p"])


def test_bad_arguments(lattice):
    x = lattice([4, 4], 0.1)
    with pytest.raises(ModelInputError, match="stress"):
        TLSPHSolid(x, 0.1, ELASTIC, stress="neo_hooke")
    with pytest.raises(ModelInputError, match="plane"):
        TLSPHSolid(x, 0.1, ELASTIC, plane="axisymmetric")
    with pytest.raises(ModelInputError, match="singular"):
        TLSPHSolid(np.array([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0]]), 0.1, ELASTIC)  # collinear: no y-gradient
    body = TLSPHSolid(x, 0.1, ELASTIC)
    u = np.zeros_like(x)
    u[:, 0] = -2.0 * x[:, 0]  # F11 = −1: the body is turned inside out
    with pytest.raises(ModelInputError, match="inverted"):
        body.evaluate(u)
