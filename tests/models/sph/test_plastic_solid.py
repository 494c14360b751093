"""Elastic–perfectly-plastic TLSPH bodies: uniaxial yield plateau to round-off and the cantilever collapse
load (docs/theory/sph.md §6.4, §6.5)."""

import numpy as np
import pytest

from rebcosim.models.common import TapeMaterial
from rebcosim.models.sph.analytic import plastic_moment
from rebcosim.models.sph.core.boundary import Boundary
from rebcosim.models.sph.solid.tlsph import TLSPHSolid
from rebcosim.models.sph.solvers.static import StaticSolver

E, NU, SY = 182e9, 0.319, 800e6  # seed tape (docs/design.md §1)
TAPE = TapeMaterial(density=8890.0, youngs_modulus=E, shear_modulus=E / (2 * (1 + NU)), yield_stress=SY)


def test_uniaxial_tension_plateau_in_plane_stress(lattice):
    # Homogeneous tension through grips of 6 prescribed columns at each end (two supports of 2.6 dx: the
    # end layers' correction matrices differ, so a free particle must not see them): σ_xx = E ε up to
    # ε_y = σ_y/E, then σ_y to round-off (docs/theory/sph.md §6.5)
    dx = 1e-4
    x = lattice([18, 5], dx)
    body = TLSPHSolid(x, dx, TAPE, plane="stress", depth=50e-6)
    grips = (x[:, 0] < 6 * dx) | (x[:, 0] > 12 * dx)
    corner = np.flatnonzero(grips)[0]
    solver_bc = Boundary(body.n, 2)
    solver_bc.prescribe(grips, (x[grips, 0] / x[:, 0].max())[:, None], components=[0])  # u_x = ε x / ε at λ = ε·L
    solver_bc.fix([corner], components=[1])
    solver = StaticSolver(body, solver_bc, rtol=1e-12)
    lateral = []
    for strain in np.linspace(0.0, 0.01, 21)[1:]:
        solver.solve(strain * x[:, 0].max())
        sxx = body.cauchy[:, 0, 0]
        assert np.allclose(sxx, min(E * strain, SY), rtol=1e-8)  # exact: corrected gradients, linear field
        assert np.abs(body.cauchy[:, 1, 1]).max() < 1e-8 * SY
        lateral.append(-body.grad_u[:, 1, 1].mean() / strain)
    # secant lateral ratio −ε_yy/ε_xx = 0.42 at ε = 1 % (docs/theory/sph.md §6.5, point-wise return map)
    assert lateral[0] == pytest.approx(NU, rel=1e-6) and lateral[-1] == pytest.approx(0.42, abs=0.005)


def collapse_ratio(lattice, ny, length_ratio=5, steps=14):
    """Peak tip reaction of a displacement-controlled edgewise cantilever, in units of M_p/L."""
    height, depth = 1e-3, 1e-4
    length = length_ratio * height
    dx = height / ny
    nl = int(round(length / dx))
    x = lattice([nl + 3, ny], dx, origin=[-3 * dx, -height / 2])
    body = TLSPHSolid(x, dx, TAPE, plane="stress", depth=depth)
    bc = Boundary(body.n, 2)
    bc.fix(x[:, 0] < 0)
    tip = np.flatnonzero(np.isclose(x[:, 0], x[:, 0].max()))
    bc.prescribe(tip, -1.0, components=[1])
    m_p = plastic_moment(SY, depth, height)
    inertia = depth * height**3 / 12
    delta_y = (2 / 3 * m_p / length) * length**3 / (3 * E * inertia)  # tip deflection at first yield
    solver = StaticSolver(body, bc, rtol=1e-8)
    loads = []
    for d in np.linspace(0, 6 * delta_y, steps + 1)[1:]:
        res = solver.solve(d)
        loads.append(-res.reactions.reshape(-1, 2)[tip, 1].sum())
    return np.array(loads) * length / m_p


def test_cantilever_collapse_plateau(lattice):
    # docs/theory/sph.md §6.4: plateau within +0…+7 % of M_p/L at L/H = 5 (1.036 at H/dx = 8 there; the
    # excess is the continuum hinge ≈ 0.3 H from the clamp, so the arm is shorter than L)
    ratio = collapse_ratio(lattice, 8)
    assert 1.00 <= ratio[-1] <= 1.07
    assert abs(ratio[-1] - ratio[-2]) < 0.01 * ratio[-1]  # a plateau: the load no longer grows


@pytest.mark.slow
def test_collapse_plateau_is_mesh_converged(lattice):
    r16, r24 = collapse_ratio(lattice, 16)[-1], collapse_ratio(lattice, 24)[-1]
    assert abs(r24 / r16 - 1) < 0.01  # docs/theory/sph.md §6.4: change < 1 % between H/dx = 16 and 24
    assert 1.00 <= r24 <= 1.07
