"""The SPH shell against the 3-D TLSPH continuum on a short thick strip (issue 5; slow).

Set-up. A strip of thickness t = 50 µm, width b = 4t, free length L = 4t, clamped at x < 0 (3 fixed layers, one
Wendland support), loaded at its end layer by a flatwise tip shear P (spread evenly over the end particles) plus a
twisting couple (opposite out-of-plane forces ±F on the two edge lines of the end layer). Both models share the
in-plane lattice: the shell's particles sit on the continuum's columns (spacing dx = t/n_t), so the loads act at
the same points and the deflection w = mean u_z and the rotation θ = Σ y u_z / Σ y² are read at the same points.
The loads are small (w ≈ 1e-3 t, θ ≈ 1e-3 rad), so both responses are linear: the symmetric load gives w alone
and the antisymmetric one θ alone, and one solve of each model gives both. Ratios are taken to the Timoshenko
tip deflection P x³/(3EI) + P x/(κGbt) and to St-Venant's θ = T x/(GJ), J = β(b/t) b t³, at the load's x, so
that they do not depend on where the end layer lies.

Continuum: small-strain TLSPH (Wendland C2, h = 1.3 dx, α_hg = 0.1), n_t = 8 and 12 layers (9 k and 30 k
particles), solved by matrix-free conjugate gradients on K v = −f_int(v) (exact: the small-strain residual is
linear in u); the static solver with its assembled tangent and BiCGSTAB took 280 s at n_t = 8, CG 20–95 s.
TLSPH is too soft in bending at such resolutions (docs/theory/sph.md §6.2: +9…11 (dx/H)²; measured here +17 % at
n_t = 8), with a second-order error (tests/models/sph/test_cantilever.py, test_torsion.py), so its value at
dx → 0 is the Richardson extrapolation r∞ = r₁₂ + (r₁₂ − r₈)·8²/(12² − 8²).

Shell: the same columns, linear solve on its tangent at the reference state. Its error is first order (the clamp
line's O(dx) position, test_shell_physics' cantilever; on a L = 5t version of this strip with α_b = 1e-3 the
deflection ratio moved by −0.0235 from t/8 to t/12 and by −0.0124 from t/12 to t/16, the 2 : 1 of first order),
extrapolated as r∞ = r₁₂ + 2 (r₁₂ − r₈). At dx < t the
shell's out-of-plane hourglass penalty (∝ D/dx², shell.py) outgrows the transverse shear stiffness κ_s G t it
competes with and locks the shear: with the default α_b = 0.1 the twist at dx = t/8 is 11 % stiffer than with
α_b → 0. α_b = 0.1 (dx/t)² keeps the penalty at ≈ 3 % of the shear stiffness at any dx (the default gives 0.1 %
at the tape's dx = 5t and 190 % at dx = t/8).

Measured (w/w_T, θ/θ_SV): continuum n_t = 8: (1.138, 0.990), 12: (1.047, 0.926), extrapolated (0.973, 0.875);
shell 8: (1.036, 0.890), 12: (1.007, 0.880), extrapolated (0.951, 0.861): the shell is 2.3 % stiffer in
bending and 1.6 % in torsion (at n_t = 12 without extrapolation: 3.7 % and 5.0 %). Both models sit below the
beam and St-Venant references because the clamp restrains the anticlastic bending and the warping of this short
strip (over a length ~b). Cost: ≈ 2.5 min unloaded, 8 min at load 8–10 on the 2-core machine (the n_t = 12
continuum dominates).
"""

import numpy as np
import pytest
import scipy.sparse.linalg as sla

from rebcosim.models.common import TapeMaterial
from rebcosim.models.sph.analytic import torsion_beta
from rebcosim.models.sph.core.kernels import get_kernel
from rebcosim.models.sph.shell.discretisation import ShellDiscretisation
from rebcosim.models.sph.solid.tlsph import TLSPHSolid

T = 50e-6  # thickness [m] (the tape's)
B, L = 4 * T, 4 * T  # width, free length [m]
CLAMP_LAYERS = 3
MAT = TapeMaterial(yield_stress=np.inf)  # E = 182 GPa, G = 69 GPa (ν = 0.319)
E, G = MAT.youngs_modulus, MAT.shear_modulus
P = 1e-3 * 3 * E * (B * T**3 / 12) * T / L**3  # tip shear [N]: w ≈ 1e-3 t
RTOL = 1e-7  # CG residual: the ratios to ~1e-6 (measured change from 1e-8: below 1e-5)
F = 1e-3 * G * torsion_beta(B / T) * B * T**3 / L / B  # edge force [N]: θ ≈ 1e-3 rad


def _columns(n_t):
    dx = T / n_t
    nx, ny = int(round(L / dx)) + CLAMP_LAYERS, int(round(B / dx))
    xs = (np.arange(nx) - CLAMP_LAYERS + 0.5) * dx
    ys = (np.arange(ny) + 0.5) * dx - B / 2
    return dx, np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)


def _loads(xy, dx, per_column):
    """(n, 3) forces on points xy (n, 2): tip shear P and the couple ±F on the end layer's edge lines."""
    f = np.zeros((xy.shape[0], 3))
    end = xy[:, 0] > xy[:, 0].max() - 0.5 * dx
    f[end, 2] = P / end.sum()
    edge = end & (np.abs(xy[:, 1]) > B / 2 - dx)
    f[edge, 2] += F * np.sign(xy[edge, 1]) / per_column
    return f, end


def _ratios(xy, uz, f, end):
    """(w / w_Timoshenko, θ / θ_St-Venant) at the end layer's x."""
    x = xy[end, 0].max()
    w_ref = P * x**3 / (3 * E * B * T**3 / 12) + P * x / (5 / 6 * G * B * T)
    torque = float(np.sum(xy[:, 1] * f[:, 2]))
    theta_ref = torque * x / (G * torsion_beta(B / T) * B * T**3)
    y = xy[end, 1]
    return uz[end].mean() / w_ref, (np.sum(y * uz[end]) / np.sum(y * y)) / theta_ref


def solid_ratios(n_t):
    dx, cols = _columns(n_t)
    zs = (np.arange(n_t) + 0.5) * dx - T / 2
    x = np.column_stack([np.repeat(cols, n_t, axis=0), np.tile(zs, cols.shape[0])])
    body = TLSPHSolid(x, dx, MAT, stress="linear")
    free = np.flatnonzero(np.repeat(x[:, 0] > 0, 3))
    f, end = _loads(x[:, :2], dx, per_column=n_t)
    q = np.zeros(body.n_dof)

    def stiffness(v):
        # K v = −f_int(v) exactly for the small-strain law (linear in u); evaluated at |v|∞ = 1e-9 m so that no
        # particle's deformation gradient is far from I whatever the Krylov vector's scale
        scale = np.abs(v).max()
        if scale == 0.0:
            return np.zeros_like(v)
        q[free] = v * (1e-9 / scale)
        return -body.internal_forces(q)[free] * (scale / 1e-9)

    op = sla.LinearOperator((free.size, free.size), matvec=stiffness, dtype=float)
    sol, info = sla.cg(op, f.ravel()[free], rtol=RTOL, maxiter=20_000)
    assert info == 0, f"CG did not converge ({info})"
    u = np.zeros(body.n_dof)
    u[free] = sol
    return _ratios(x[:, :2], u.reshape(-1, 3)[:, 2], f, end)


def shell_ratios(n_t):
    dx, cols = _columns(n_t)
    disc = ShellDiscretisation(
        cols, np.full(cols.shape[0], dx * dx), cols[:, 0] < 0, T, E, MAT.poisson_ratio, np.inf, 0.98 * dx,
        get_kernel("wendland_c2"), alpha_bending=0.1 * (dx / T) ** 2, plastic=False,
    )  # fmt: skip
    zeros = np.zeros((disc.n, 3))
    k = disc.tangent(zeros, zeros, np.zeros((disc.n, disc.n_points, 3)))[-1].tocsc()
    f, end = _loads(cols, dx, per_column=1)
    rhs = np.zeros((disc.free_ids.size, 6))
    rhs[:, :3] = f[disc.free_ids]
    sol = sla.spsolve(k, rhs.ravel()).reshape(-1, 6)
    uz = np.zeros(disc.n)
    uz[disc.free_ids] = sol[:, 2]
    return _ratios(cols, uz, f, end)


@pytest.mark.slow
def test_shell_matches_the_3d_continuum_on_a_short_thick_strip():
    solid = {n: np.array(solid_ratios(n)) for n in (8, 12)}
    shell = {n: np.array(shell_ratios(n)) for n in (8, 12)}
    solid_inf = solid[12] + (solid[12] - solid[8]) * 64 / (144 - 64)
    shell_inf = shell[12] + 2 * (shell[12] - shell[8])
    # the continuum is the softer one at finite resolution, and converges from above (second order)
    assert np.all(solid[8] > solid[12])
    # issue 5: same tip deflection and rotation within 5 %
    assert shell_inf == pytest.approx(solid_inf, rel=0.05)
