"""Static edgewise cantilever (plane stress) vs Timoshenko beam theory (docs/theory/sph.md §6.2)."""

import numpy as np
import pytest

from rebcosim.models.common import TapeMaterial
from rebcosim.models.sph.analytic import timoshenko_cantilever_tip
from rebcosim.models.sph.core.boundary import Boundary
from rebcosim.models.sph.solid.tlsph import TLSPHSolid
from rebcosim.models.sph.solvers.static import StaticSolver

E, NU = 1e9, 0.3
MAT = TapeMaterial(density=1000.0, youngs_modulus=E, shear_modulus=E / (2 * (1 + NU)), yield_stress=np.inf)
H, L, LOAD = 1.0, 10.0, 1.0  # L/H = 10 as in docs/theory/sph.md §6.2 [m, m, N]


def cantilever(lattice, ny, length=L, material=MAT, clamp_layers=3):
    """Plane-stress strip x ∈ (0, length), clamped over 3 layers x < 0 (≥ one Wendland support 2.6 dx)."""
    dx = H / ny
    nl = int(round(length / dx))
    x = lattice([nl + clamp_layers, ny], dx, origin=[-clamp_layers * dx, -H / 2])
    body = TLSPHSolid(x, dx, material, plane="stress")
    bc = Boundary(body.n, 2)
    bc.fix(x[:, 0] < 0)
    tip = np.flatnonzero(np.isclose(x[:, 0], x[:, 0].max()))
    return body, bc, x, tip


def tip_ratio(lattice, ny):
    body, bc, x, tip = cantilever(lattice, ny)
    shear = H**2 / 4 - x[tip, 1] ** 2  # parabolic tip shear, as Timoshenko's κ = 5/6 assumes
    bc.add_force(tip, -LOAD * (shear / shear.sum())[:, None], components=[1])
    StaticSolver(body, bc).solve()
    delta = timoshenko_cantilever_tip(LOAD, L, E, MAT.shear_modulus, H**3 / 12, H)
    return -body.u[tip, 1].mean() / delta


def test_cantilever_h16_within_the_note_band(lattice):
    # docs/theory/sph.md §6.2: Wendland C2, h = 1.3 dx, H/dx = 16: δ/δ_T ∈ [1.00, 1.06] (+3.8 % in its table)
    assert 1.00 <= tip_ratio(lattice, 16) <= 1.06


@pytest.mark.slow
@pytest.mark.ci
def test_cantilever_converges_at_second_order(lattice):
    ratios = {ny: tip_ratio(lattice, ny) for ny in (8, 16, 32)}
    assert 1.00 <= ratios[32] <= 1.02  # docs/theory/sph.md §6.2 band at H/dx = 32
    err = np.array([ratios[ny] - 1 for ny in (8, 16, 32)])
    order = -np.polyfit(np.log([8, 16, 32]), np.log(err), 1)[0]
    # second order (error ≈ 9…11 (dx/H)², docs/theory/sph.md §6.2); ±0.3 because the beam-theory reference itself
    # differs from 2-D elasticity near the clamp by a resolution-independent amount that bends the fitted slope
    assert order == pytest.approx(2.0, abs=0.3)
