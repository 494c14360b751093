"""The SPH shell against plate and torsion theory, and the seed's mechanical picture (slow)."""

import numpy as np
import pytest

from rebcosim.models.common import CouplingGrid, TapeMaterial
from rebcosim.models.sph import ShellConfig, ShellModel
from rebcosim.models.sph.shell.model import strip_shell
from rebcosim.models.sph.solvers.shell_newton import NewtonSolver

E = 182e9


def _cantilever_ratio(dx):
    """Tip deflection of a clamped strip under an end load over Timoshenko's δ = PL³/(3EI) + PL/(κGA).

    ν = 0: no anticlastic curvature, so plate-strip (Kirchhoff/Mindlin) and beam theory coincide; the span L runs
    from the last clamped column to the loaded end column.
    """
    mat = TapeMaterial(youngs_modulus=E, shear_modulus=E / 2, yield_stress=1e12)
    length, width, t, clamp = 21e-3, 4e-3, 50e-6, 1e-3
    cfg = ShellConfig(dx=dx, plasticity=False)
    disc, (_, _, hx, _) = strip_shell(length, width, t, mat, cfg, fixed=lambda X: X[:, 0] < clamp)
    end = disc.X[:, 0] > length - hx
    span = length - clamp
    inertia = width * t**3 / 12
    load = 1e-3 * 3 * E * inertia * t / span**3  # tip deflection 1e-3 t: geometrically linear
    f = np.zeros((disc.n, 3))
    f[end, 2] = load / end.sum()
    zeros = np.zeros((disc.n, 3))
    u, _, _, _ = NewtonSolver(disc).solve(zeros, zeros, np.zeros((disc.n, cfg.n_thickness_points, 3)), f)
    theory = load * span**3 / (3 * E * inertia) + load * span / (5 / 6 * (E / 2) * width * t)
    return u[end, 2].mean() / theory


@pytest.mark.slow
@pytest.mark.ci
def test_flatwise_cantilever_matches_plate_strip_theory_with_first_order_convergence():
    dxs = np.array([0.5e-3, 0.25e-3, 0.125e-3])
    err = np.array([_cantilever_ratio(dx) - 1.0 for dx in dxs])
    # issue 5: within 3 % at the finest (≈ production, 100 µm) resolution
    assert abs(err[-1]) < 0.03
    # the clamp line lies between the last fixed and the first free column, an O(dx) uncertainty of the span,
    # so the error falls at first order (measured 0.88; a fitted slope is good to ±0.3 on three points)
    order = np.polyfit(np.log(dxs), np.log(np.abs(err)), 1)[0]
    assert 0.7 < order < 1.3, (err, order)


def _twist_rate(disc, nx, ny, hx, u, w):
    """θ′ [rad/m] between 40 % and 70 % of the strip from the directors of two lattice columns."""
    _, d = disc.positions(u, w)
    cols = (int(0.4 * nx), int(0.7 * nx))
    th = [np.arctan2(-d[i * ny : (i + 1) * ny, 1].sum(), d[i * ny : (i + 1) * ny, 2].sum()) for i in cols]
    return (th[1] - th[0]) / ((cols[1] - cols[0]) * hx)


@pytest.mark.slow
@pytest.mark.ci
def test_st_venant_torsion_and_trapeze_effect():
    """Thin strip b/t = 80 clamped at one end, end torque from z-forces ∝ y on the end column.

    Linear range: θ′ = T/(GJ), J = b t³/3 (1 − 0.63 t/b) (Timoshenko & Goodier, thin rectangle), within 5 %.
    Large twist: T = GJθ′ + E b⁵ t θ′³/360 (the trapeze effect; Timoshenko & Gere, *Theory of Elastic
    Stability* §5.7 / Ashwell 1950), within 10 %. The torque is measured from the deformed lever arms.
    """
    mat = TapeMaterial()
    g_mod = mat.shear_modulus
    length, b, t, clamp = 21e-3, 4e-3, 50e-6, 1e-3
    cfg = ShellConfig(dx=0.25e-3, plasticity=False)
    disc, (nx, ny, hx, _) = strip_shell(length, b, t, mat, cfg, fixed=lambda X: X[:, 0] < clamp)
    gj = g_mod * b * t**3 / 3 * (1 - 0.63 * t / b)
    end = disc.X[:, 0] > length - hx
    ys = disc.X[end, 1]
    u = np.zeros((disc.n, 3))
    w = np.zeros((disc.n, 3))
    ep = np.zeros((disc.n, cfg.n_thickness_points, 3))
    solver = NewtonSolver(disc)
    results = []
    for torque in (1e-5, 1e-4, 3e-4, 6e-4, 1e-3, 1.5e-3):
        f = np.zeros((disc.n, 3))
        f[end, 2] = torque * ys / np.sum(ys**2)
        u, w, _, _ = solver.solve(u, w, ep, f)
        x, _ = disc.positions(u, w)
        t_act = float(np.sum(x[end, 1] * f[end, 2] - x[end, 2] * f[end, 1]))
        results.append((t_act, _twist_rate(disc, nx, ny, hx, u, w)))
    t_lin, rate_lin = results[0]
    assert rate_lin == pytest.approx(t_lin / gj, rel=0.05)  # measured: +2.0 %
    t_big, rate_big = results[-1]
    assert rate_big > 30.0  # rad/m: the cubic term is ≥ 3× the linear one here
    trapeze = gj * rate_big + mat.youngs_modulus * b**5 * t * rate_big**3 / 360
    assert t_big == pytest.approx(trapeze, rel=0.10)  # measured: −6 %


@pytest.mark.slow
def test_seed_picture_twist_yield_at_the_clips_and_residual_twist():
    """Opposite out-of-plane line loads on the two edges, growing then removed (K × B∥, docs/design.md §1):
    the twist grows with the load, the first plastic points lie next to the clips (the largest bending of the
    cross-section's fibres), plastic zones then grow, and the unloaded tape keeps a twist."""
    grid = CouplingGrid(nw=10, nl=45, length=45e-3, width=4e-3)
    m = ShellModel(grid, config=ShellConfig(dx=0.25e-3))
    i, j = grid.cell_ij(np.arange(grid.n_cells))
    mid = j == grid.nl // 2

    def load(q):
        f = np.zeros((grid.n_cells, 3))
        f[i == 0, 2] = -q * grid.hx
        f[i == grid.nw - 1, 2] = q * grid.hx
        return f

    clip = m.geometry.clip_length
    twist = []
    first_yield_x = None
    n_first = 0
    for q in np.linspace(10.0, 100.0, 10):
        m.step(0.0, 1.0, load(q))
        twist.append(m.theta()[mid].mean())
        plastic = m.plastic_strain() > 0
        if first_yield_x is None and plastic.any():
            first_yield_x = m.X[plastic.any(axis=1), 0]
            n_first = int(plastic.sum())
    assert np.all(np.diff(twist) > 0)
    # elastic twist at 10 N/m; first yield (≈ 60 N/m at 250 µm) within one particle spacing of a clip edge
    assert first_yield_x is not None
    near_clip = np.minimum(np.abs(first_yield_x - clip), np.abs(first_yield_x - (m.geometry.length - clip)))
    assert near_clip.max() <= m.spacing[0]
    # the plastic zones grow with the load (more yielded points at 100 N/m than at first yield)
    assert int((m.plastic_strain() > 0).sum()) > n_first
    theta_loaded = m.theta()[mid].mean()
    for q in (60.0, 20.0, 0.0):
        m.step(0.0, 1.0, load(q))
    residual = m.theta()[mid].mean()
    assert 0.0 < residual < theta_loaded
    assert m.outputs()["plastic_dissipation"] > 0


@pytest.mark.slow
def test_relax_agrees_with_static():
    """Kinetic-damping relaxation reaches the Newton equilibrium of the same small strip (elastic, bending and
    twist): both stop on their residual tolerances (relax 1e-6, Newton 1e-8), so they agree to ~1e-6."""
    from rebcosim.models.sph.solvers.shell_relax import kinetic_relaxation

    cfg = ShellConfig(dx=0.5e-3, plasticity=False)
    disc, (_, _, hx, _) = strip_shell(6e-3, 2e-3, 50e-6, TapeMaterial(), cfg, fixed=lambda X: X[:, 0] < 1e-3)
    end = disc.X[:, 0] > 6e-3 - hx
    f = np.zeros((disc.n, 3))
    f[end, 2] = 1e-5 + 1e-9 * disc.X[end, 1] / np.sum(disc.X[end, 1] ** 2)  # N: bending plus an end torque
    zeros = np.zeros((disc.n, 3))
    ep = np.zeros((disc.n, cfg.n_thickness_points, 3))
    u_s, w_s, _, _ = NewtonSolver(disc).solve(zeros, zeros, ep, f)
    u_r, w_r, _, stats = kinetic_relaxation(disc, zeros, zeros, ep, f, rtol=1e-6)
    assert stats.iterations > 0
    assert np.abs(u_r - u_s).max() < 1e-5 * np.abs(u_s).max()
    assert np.abs(w_r - w_s).max() < 1e-5 * np.abs(w_s).max()


@pytest.mark.slow
@pytest.mark.ci
def test_fully_plastic_torsion_of_a_thin_strip():
    """Twist control: the end section of a clamped strip (b/t = 20) is turned rigidly (axially free); the
    reaction torque tends to T_p = τ_y b t²/2 (1 − t/(3b)), τ_y = σ_y/√3 (Nadai's sand-heap analogy for a thin
    rectangle), within 5 %. σ_y = 2 MPa keeps the twist small, so the trapeze term E b⁵ t θ′³/360 stays below
    1e-3 T_p. 21 Lobatto points: the fully plastic shear profile sign(ζ) is integrated to −0.4 %."""
    sigma_y = 2e6
    mat = TapeMaterial(yield_stress=sigma_y)
    length, b, t, clamp = 11e-3, 2e-3, 0.1e-3, 1e-3
    cfg = ShellConfig(dx=0.25e-3, plasticity=True, n_thickness_points=21)
    disc, (_, _, hx, _) = strip_shell(length, b, t, mat, cfg, fixed=lambda X: X[:, 0] < clamp)
    end = disc.X[:, 0] > length - hx
    end_free = disc.free_index[np.flatnonzero(end)]
    held = np.zeros((disc.free_ids.size, 6), dtype=bool)
    held[end_free, 1:] = True  # y, z and the director of the end section prescribed; x free
    tau_y = sigma_y / np.sqrt(3)
    t_plastic = tau_y * b * t**2 / 2 * (1 - t / (3 * b))
    rate_yield = tau_y / (mat.shear_modulus * t)  # first yield at the surfaces, τ = G t θ′
    span = length - clamp
    y = disc.X[:, 1]
    u = np.zeros((disc.n, 3))
    w = np.zeros((disc.n, 3))
    ep = np.zeros((disc.n, cfg.n_thickness_points, 3))
    solver = NewtonSolver(disc)
    ratios = {}
    prev = None
    for k in (0.5, 1, 2, 4, 8, 12, 16):
        th = np.clip((disc.X[:, 0] - (clamp - hx / 2)) / span, 0.0, 1.0) * k * rate_yield * span
        u_twist = np.column_stack([np.zeros(disc.n), y * (np.cos(th) - 1), y * np.sin(th)])
        w_twist = np.column_stack([np.zeros(disc.n), -np.sin(th), np.cos(th) - 1])
        if prev is not None:  # keep the last solution's deviation from a pure twist as the guess
            u, w = u_twist + (u - prev[0]), w_twist + (w - prev[1])
        else:
            u, w = u_twist.copy(), w_twist.copy()
        u[disc.fixed] = 0.0
        w[disc.fixed] = 0.0
        u[end, 1:] = u_twist[end, 1:]
        w[end] = w_twist[end]
        prev = (u_twist, w_twist)
        u, w, pts, stats = solver.solve(u, w, ep, np.zeros((disc.n, 3)), held=held.ravel())
        ep = pts[1]
        react = stats.residual_vector.reshape(-1, 6)[end_free]
        x, d = disc.positions(u, w)
        torque = np.sum(x[end, 1] * react[:, 2] - x[end, 2] * react[:, 1])
        torque += np.sum(d[end, 1] * react[:, 5] - d[end, 2] * react[:, 4])  # director moments (d × r_d)·x̂
        ratios[k] = torque / t_plastic
    assert ratios[1] < 0.75  # still mostly elastic at first yield (theory: 2/3 of T_p)
    assert ratios[8] == pytest.approx(1.0, abs=0.05)  # measured 1.017
    assert ratios[16] == pytest.approx(1.0, abs=0.05)  # measured 1.024


@pytest.mark.slow
@pytest.mark.ci
def test_flatwise_cantilever_collapse_at_the_plastic_moment():
    """Tip-displacement control of a narrow flatwise cantilever (b/t = 1.5, σ_y = 10 MPa: small rotations);
    the tip reaction levels off at P_c = M_p/L, M_p = σ_y b t²/4 (docs/theory/sph.md §6.4: plateau within +0…+7 %).

    The clamp holds x, the slope d_x and z on the two centre rows, so the root section may curl across the width
    like a beam's built-in end. A wider strip does not reach M_p: its hinge is held near plane strain by the
    plate (measured σ_yy ≈ σ_xx/2 at mid-width and P → 1.13 P_c at b/t = 5), which bounds the moment by
    2/√3 M_p; this test is the beam limit. The plateau rises slowly (≈ 0.3 % per yield deflection) because the
    hourglass penalties stay elastic.
    """
    sigma_y = 10e6
    mat = TapeMaterial(youngs_modulus=E, shear_modulus=E / (2 * 1.319), yield_stress=sigma_y)
    length, b, t, clamp = 10.5e-3, 0.3e-3, 0.2e-3, 0.5e-3
    cfg = ShellConfig(dx=0.075e-3, plasticity=True, n_thickness_points=21)
    disc, (_, _, hx, hy) = strip_shell(length, b, t, mat, cfg)
    span = length - clamp
    m_p = sigma_y * b * t**2 / 4
    p_c = m_p / span
    delta_y = (2 / 3 * m_p) * span**2 / (3 * E * b * t**3 / 12)  # tip deflection at first yield
    end = disc.X[:, 0] > length - hx
    root = disc.X[:, 0] < clamp
    held = np.zeros((disc.free_ids.size, 6), dtype=bool)
    root_free = disc.free_index[np.flatnonzero(root)]
    held[root_free, 0] = True
    held[root_free, 3] = True
    held[disc.free_index[np.flatnonzero(root & (np.abs(disc.X[:, 1]) < hy))], 2] = True
    held[root_free[0], 1] = True
    end_free = disc.free_index[np.flatnonzero(end)]
    held[end_free, 2] = True
    xi = np.clip((disc.X[:, 0] - clamp + hx / 2) / span, 0.0, None)
    u = np.zeros((disc.n, 3))
    w = np.zeros((disc.n, 3))
    u[:, 2] = 0.5 * delta_y * xi**2 * (3 - xi) / 2  # elastic cantilever shape as the first guess
    w[:, 0] = -0.5 * delta_y * (3 * xi - 1.5 * xi**2) / span
    u[root] = 0.0
    w[root] = 0.0
    ep = np.zeros((disc.n, cfg.n_thickness_points, 3))
    solver = NewtonSolver(disc)
    ratio = {}
    previous = 0.5
    for s in (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 5.0, 6.0):
        u, w = u * s / previous, w * s / previous
        previous = s
        u[end, 2] = s * delta_y
        u, w, pts, stats = solver.solve(u, w, ep, np.zeros((disc.n, 3)), held=held.ravel())
        ep = pts[1]
        ratio[s] = stats.residual_vector.reshape(-1, 6)[end_free, 2].sum() / p_c
    assert ratio[1.0] == pytest.approx(2 / 3, rel=0.01)  # elastic: P_y = (2/3) P_c (measured 0.6666)
    for s in (4.0, 5.0, 6.0):
        assert 1.0 <= ratio[s] <= 1.07, ratio  # measured 1.060, 1.065, 1.069
    assert ratio[6.0] - ratio[4.0] < 0.015
