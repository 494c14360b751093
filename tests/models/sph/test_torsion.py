"""St-Venant torsion of a b/t = 4 bar with the 3-D TLSPH solid: torque vs G J θ′ (docs/theory/sph.md §6.3).

Set-up. A bar of thickness t = 50 µm (the tape's), width b = 4t, n_t particles through the thickness and
4 n_t across, cell-centred (the particles' volumes tile the cross-section exactly). Its two end zones, each one
kernel support long (3 layers at h = 1.3 dx), are the grips: their in-plane displacements are prescribed as
the rotation θ(x) = θ′ x of their cross-section about the bar's axis, their axial displacements (warping)
are free. θ(x) = θ′ x is the in-plane part of the exact St-Venant solution (u_y, u_z of a rigid rotation of
each section, θ growing linearly along the bar; Timoshenko & Goodier §104), so the grips carry no end
disturbance: warping is free and the twist rate is the same in the grips and in the free span between
them. A grip held at one rotation over its length would force θ′ = 0 inside it and restrain the warping
of the free span near it — measured at n_t = 4 with a free span of 3t: T over G J times the mid-span twist
rate read 0.85 with such rigid grips, 0.65 with consistent ones (+31 % of end effect). One axial DOF of one
grip particle is fixed to remove the axial rigid translation (a zero-energy mode: its reaction is zero, so
it changes nothing else).

Measured: the torque T = Σ (y R_z − z R_y) of the reactions on the twisted grip (equal and opposite on the
other: internal forces exert no net moment); the twist rate of the free span, from the least-squares
rotation of each free layer. Reference: T = G J θ′, J = β b t³, β from the St-Venant series for the
rectangle [TimoshenkoGoodier1970 §109, eq. (170)]:

    β = (1/3) [1 − (192/π⁵)(t/b) Σ_{n odd} tanh(nπb/(2t))/n⁵]  →  β(4) = 0.2808 (their table).

Measured error of the torque (SVK, Wendland C2, h = 1.3 dx, α_hg = 0.1; the bar too soft, as TLSPH is in
bending, docs/theory/sph.md §6.2): n_t = 4: −35.1 %, 6: −18.5 %, 8: −11.3 %, 12: −5.4 %, 16: −3.1 %.

[TimoshenkoGoodier1970] S. P. Timoshenko, J. N. Goodier, *Theory of Elasticity*, 3rd ed., McGraw-Hill (1970).
"""

import numpy as np
import pytest

from rebcosim.models.common import TapeMaterial
from rebcosim.models.sph.core.boundary import Boundary
from rebcosim.models.sph.solid.tlsph import TLSPHSolid
from rebcosim.models.sph.solvers.static import StaticSolver

THICKNESS = 50e-6  # the tape's thickness [m] (docs/design.md §1)
ASPECT = 4  # b/t
GRIP_LAYERS = 3  # one Wendland C2 support, 2h = 2.6 dx (docs/theory/sph.md §2.5: clips ≥ one kernel support)
MAT = TapeMaterial(yield_stress=np.inf)  # E = 182 GPa, G = 69 GPa: the tape's elastic constants


def st_venant_beta(aspect: float, terms: int = 50) -> float:
    """β(b/t) of J = β b t³ from the St-Venant series [TimoshenkoGoodier1970 §109]; converged to 1e-12 at 50."""
    n = np.arange(1, 2 * terms, 2)
    return (1.0 - 192.0 / np.pi**5 / aspect * np.sum(np.tanh(n * np.pi * aspect / 2) / n**5)) / 3.0


def test_st_venant_series_reproduces_the_table():
    # Timoshenko & Goodier §109 table (k1 = β): 0.141, 0.229, 0.281, 0.312 for b/t = 1, 2, 4, 10; ⅓ as b/t → ∞
    for aspect, beta in [(1, 0.141), (2, 0.229), (4, 0.281), (10, 0.312)]:
        assert st_venant_beta(aspect) == pytest.approx(beta, abs=6e-4)  # the table's 3 decimals
    assert st_venant_beta(4) == pytest.approx(0.2808, abs=5e-5)
    assert st_venant_beta(1e4) == pytest.approx(1 / 3, rel=1e-4)  # 1 − 0.630 t/b: thin-strip limit


def _twisted_bar(lattice, n_t: int, n_free: int, twist_rate: float, stress: str = "linear"):
    """Body, boundary and masks of the gripped bar (module docstring); twist_rate θ′ [rad/m].

    The grips rotate by θ(x) = θ′x, linearised (u_y = −θz, u_z = θy) for the small-strain law, exactly for SVK.
    """
    dx = THICKNESS / n_t
    width = ASPECT * THICKNESS
    n_x = n_free + 2 * GRIP_LAYERS
    x = lattice([n_x, ASPECT * n_t, n_t], dx, origin=[0.0, -width / 2, -THICKNESS / 2])
    body = TLSPHSolid(x, dx, MAT, stress=stress)
    layer = np.rint(x[:, 0] / dx - 0.5).astype(int)
    left, right = layer < GRIP_LAYERS, layer >= n_x - GRIP_LAYERS
    grips = left | right
    theta = twist_rate * x[grips, 0]
    c, s = (np.ones_like(theta), theta) if stress == "linear" else (np.cos(theta), np.sin(theta))
    y, z = x[grips, 1], x[grips, 2]
    bc = Boundary(body.n, 3)
    bc.prescribe(np.flatnonzero(grips), np.stack([(c - 1) * y - s * z, s * y + (c - 1) * z], -1), components=[1, 2])
    bc.fix(np.flatnonzero(left)[:1], components=[0])  # the axial rigid translation
    return body, bc, layer, left, right


def _layer_rotation(x, u, layer, k):
    """Least-squares rotation about x of layer k [rad] (small angles): Σ(y u_z − z u_y)/Σ(y² + z²)."""
    m = layer == k
    y, z = x[m, 1], x[m, 2]
    return np.sum(y * u[m, 2] - z * u[m, 1]) / np.sum(y * y + z * z)


def _torsion(lattice, n_t, n_free, linear_solver, stress="linear"):
    twist_rate = 2.0  # θ′ [rad/m]: shear strain θ′t ~ 1e-4, far inside the linear range
    body, bc, layer, left, right = _twisted_bar(lattice, n_t, n_free, twist_rate, stress)
    # rtol 1e-6 of the reaction forces (docs/theory/sph.md §5.3): the torque to ~1e-6, far below the 5 % asserted.
    # BiCGSTAB with the two-level preconditioner: 51 iterations at n_t = 16 (block Jacobi alone: 168)
    solver = StaticSolver(body, bc, rtol=1e-6, linear_solver=linear_solver, preconditioner="two_level")
    res = solver.solve()
    r = res.reactions.reshape(-1, 3)
    xc = body.positions()
    torque = {g: np.sum(xc[m, 1] * r[m, 2] - xc[m, 2] * r[m, 1]) for g, m in (("left", left), ("right", right))}
    free_layers = np.arange(GRIP_LAYERS, GRIP_LAYERS + n_free)
    dx = THICKNESS / n_t
    rot = [_layer_rotation(body.x_ref, body.u, layer, k) for k in free_layers]
    measured_rate = np.polyfit((free_layers + 0.5) * dx, rot, 1)[0]
    gj = MAT.shear_modulus * st_venant_beta(ASPECT) * ASPECT * THICKNESS**4
    return torque, measured_rate / twist_rate, torque["right"] / (gj * twist_rate)


@pytest.mark.slow
@pytest.mark.ci
def test_st_venant_torsion_of_a_b_over_t_4_bar_within_5_percent(lattice):
    torque, rate_ratio, stiffness_ratio = _torsion(lattice, n_t=16, n_free=8, linear_solver="bicgstab")
    # equilibrium: the grips' torques cancel to the solver tolerance (‖R_free‖ ≤ 1e-6 of the reaction forces)
    assert torque["left"] == pytest.approx(-torque["right"], rel=1e-4)
    # the free span twists at the rate the grips impose (no end disturbance with consistent grips): to 1e-3,
    # ten times the deviation measured at n_t = 8, 12 and 16 (2e-5 … 1.5e-4)
    assert rate_ratio == pytest.approx(1.0, abs=1e-3)
    # T = G J θ′ within 5 % (issue 4; the TLSPH discretisation error at 16 through the thickness)
    assert stiffness_ratio == pytest.approx(1.0, abs=0.05)
    # and the error is the discretisation's: it falls with the resolution at the order of the bending error
    # law (docs/theory/sph.md §6.2: ∝ (dx/H)²; measured between n_t = 8 and 16: 1.85); band [1.5, 2.5]
    _, _, coarse = _torsion(lattice, n_t=8, n_free=8, linear_solver="bicgstab")
    order = np.log((1 - coarse) / (1 - stiffness_ratio)) / np.log(2.0)
    assert coarse < stiffness_ratio < 1.0 and 1.5 < order < 2.5


@pytest.mark.slow
@pytest.mark.ci
def test_st_venant_kirchhoff_gives_the_small_strain_torque_at_small_twist(lattice):
    # SVK with exactly rotated grips (Newton on its geometric + material tangent) vs the small-strain law with
    # linearised grips. The torque is odd in the twist, so the geometric terms enter at O(θ²) ~ 1e-8 (θ′L ≈
    # 6e-5 rad); what remains is the solvers' tolerance (‖R‖ ≤ 1e-6 of the reactions): band 1e-5 (measured 5e-7)
    _, rate_svk, svk = _torsion(lattice, n_t=8, n_free=8, linear_solver="bicgstab", stress="svk")
    _, rate_lin, lin = _torsion(lattice, n_t=8, n_free=8, linear_solver="bicgstab", stress="linear")
    assert svk == pytest.approx(lin, rel=1e-5) and rate_svk == pytest.approx(rate_lin, abs=1e-5)
