"""Reduced-dimension SPH shell: kinematics, consistency of forces and tangent, coupling maps, ShellModel API.

Physics checks against plate and torsion theory live in test_shell_physics.py (slow).
"""

import numpy as np
import pytest

from rebcosim.models.common import ConvergenceError, CouplingGrid, ModelInputError, TapeGeometry, TapeMaterial
from rebcosim.models.sph import ShellConfig, ShellModel
from rebcosim.models.sph.shell.discretisation import lobatto_rule
from rebcosim.models.sph.shell.model import strip_shell

TAPE = TapeMaterial()


def _small_strip(plastic=False, dx=0.5e-3):
    cfg = ShellConfig(dx=dx, plasticity=plastic)
    disc, shape = strip_shell(6e-3, 3e-3, 50e-6, TAPE, cfg, fixed=lambda X: X[:, 0] < 1e-3)
    return disc, shape, cfg


def _rotation_x(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rigid_state(disc, rot, shift):
    """(u, w) of the rigid motion x = R X + shift, d = R ẑ."""
    X3 = np.column_stack([disc.X, np.zeros(disc.n)])
    u = X3 @ rot.T + shift - X3
    w = np.tile(rot[:, 2] - np.array([0.0, 0.0, 1.0]), (disc.n, 1))
    return u, w


def _random_state(disc, rng, amp_u=2e-6, amp_w=1e-2):
    u = amp_u * rng.standard_normal((disc.n, 3)) * np.array([1.0, 1.0, 5.0])
    w = amp_w * rng.standard_normal((disc.n, 3))
    u[disc.fixed] = 0.0
    w[disc.fixed] = 0.0
    return u, w


def test_lobatto_rule_integrates_degree_2n_minus_3():
    # Gauss–Lobatto with n points is exact to degree 2n − 3 (Abramowitz & Stegun 25.4.32)
    xi, w = lobatto_rule(5)
    for k in range(8):
        exact = 2.0 / (k + 1) if k % 2 == 0 else 0.0
        assert np.sum(w * xi**k) == pytest.approx(exact, abs=1e-14)


def test_rigid_motion_gives_no_force_and_no_energy():
    # Green–Lagrange strains vanish for any rigid motion (frame invariance), so do the hourglass terms
    disc, _, _ = _small_strip()
    ep = np.zeros((disc.n, disc.n_points, 3))
    u, w = _rigid_state(disc, _rotation_x(0.9) @ np.array([[0.8, -0.6, 0], [0.6, 0.8, 0], [0, 0, 1.0]]), 1e-3)
    r, energy, status, _ = disc.forces(u, w, ep)
    scale = TAPE.youngs_modulus * disc.thickness * 0.5e-3  # E t dx: force of a unit strain on one particle
    assert status == 0
    assert np.abs(r).max() < 1e-13 * scale  # round-off of O(1) displacement gradients
    assert abs(energy) < 1e-25


def test_forces_are_the_gradient_of_the_energy_and_the_tangent_their_jacobian():
    # elastic: r = ∂Π/∂q exactly and K = ∂r/∂q; central differences are accurate to O(ε²) ≈ 1e-8 relative
    disc, _, _ = _small_strip(plastic=False)
    rng = np.random.default_rng(7)
    ep = np.zeros((disc.n, disc.n_points, 3))
    u, w = _random_state(disc, rng)
    r, _, _, _, k = disc.tangent(u, w, ep)
    free = disc.free_ids
    v = rng.standard_normal((free.size, 6))
    v[:, :3] *= 1e-3  # displacement directions [m] on the scale of the director directions × a length
    eps = 1e-7
    up, wp, um, wm = u.copy(), w.copy(), u.copy(), w.copy()
    up[free] += eps * v[:, :3]
    wp[free] += eps * v[:, 3:]
    um[free] -= eps * v[:, :3]
    wm[free] -= eps * v[:, 3:]
    rp, ep_plus, _, _ = disc.forces(up, wp, ep)
    rm, ep_minus, _, _ = disc.forces(um, wm, ep)
    directional = float(r[free].ravel() @ v.ravel())
    assert (ep_plus - ep_minus) / (2 * eps) == pytest.approx(directional, rel=1e-6)
    jv = k @ v.ravel()
    fd = ((rp - rm) / (2 * eps))[free].ravel()
    assert np.abs(fd - jv).max() < 1e-6 * np.abs(jv).max()
    assert abs(k - k.T).max() < 1e-12 * abs(k).max()  # a Hessian is symmetric


def test_plastic_tangent_is_consistent():
    # with the return mapping active the consistent tangent is still ∂r/∂q (Simo & Taylor 1986)
    disc, _, _ = _small_strip(plastic=True)
    rng = np.random.default_rng(3)
    ep = np.zeros((disc.n, disc.n_points, 3))
    u, w = _random_state(disc, rng, amp_u=2e-5, amp_w=3e-2)
    r, _, _, pts, k = disc.tangent(u, w, ep)
    assert np.mean(pts[2] > 0) > 0.2  # a good share of points is plastic
    free = disc.free_ids
    v = rng.standard_normal((free.size, 6))
    v[:, :3] *= 1e-3
    eps = 1e-8
    up, wp = u.copy(), w.copy()
    up[free] += eps * v[:, :3]
    wp[free] += eps * v[:, 3:]
    rp, _, _, _ = disc.forces(up, wp, ep)
    fd = ((rp - r) / eps)[free].ravel()
    jv = k @ v.ravel()
    # forward difference across the smooth plastic branch: O(ε) ≈ 1e-5 relative
    assert np.linalg.norm(fd - jv) < 1e-4 * np.linalg.norm(jv)


def test_config_rejects_bad_values_with_their_names():
    with pytest.raises(ModelInputError, match="dx"):
        ShellConfig(dx=-1.0)
    with pytest.raises(ModelInputError, match="n_thickness_points"):
        ShellConfig(n_thickness_points=3)
    with pytest.raises(ModelInputError, match="solver"):
        ShellConfig(solver="explicit-ish")
    for bad in (0, 1.5, True):
        with pytest.raises(ModelInputError, match="blas_threads"):
            ShellConfig(blas_threads=bad)


@pytest.mark.parametrize("threads", [1, None])
def test_step_runs_blas_on_the_configured_threads(threads):
    # a multi-threaded OpenBLAS call leaves workers spinning that take a core from the parallel kernels
    # (models/common/threads.py): inside a step the BLAS pools are limited to ShellConfig.blas_threads, and
    # None leaves them as the caller set them; after the step the caller's setting is back
    from threadpoolctl import threadpool_info, threadpool_limits

    grid = CouplingGrid(nw=4, nl=9, length=9e-3, width=2e-3)
    geometry = TapeGeometry(length=9e-3, width=2e-3, thickness=50e-6, clip_length=2e-3)
    model = ShellModel(grid, geometry=geometry, config=ShellConfig(dx=0.5e-3, blas_threads=threads))
    seen = []
    solve = model.newton.solve

    def spy(*args, **kwargs):
        seen.append([pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"])
        return solve(*args, **kwargs)

    model.newton.solve = spy
    with threadpool_limits(limits=2, user_api="blas"):
        outside = [pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"]
        if not outside or max(outside) < 2:
            pytest.skip("needs a BLAS pool that runs 2 threads (else the limit cannot be told from no limit)")
        model.step(0.0, 1.0, np.zeros((grid.n_cells, 3)))
        after = [pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"]
    assert seen and after == outside
    assert seen[0] == ([1] * len(outside) if threads == 1 else outside)


# ------------------------------------------------------------------------------------------------ coupling map


@pytest.fixture(scope="module")
def tape_model():
    grid = CouplingGrid(nw=4, nl=9, length=9e-3, width=2e-3)
    geometry = TapeGeometry(length=9e-3, width=2e-3, thickness=50e-6, clip_length=2e-3)
    return ShellModel(grid, geometry=geometry, config=ShellConfig(dx=0.25e-3))


def test_spreading_conserves_force_and_torque(tape_model):
    # Σ f_p = F_k and Σ X_p × f_p = X̄_k × F_k (cell force at the cell's material centroid): exact sums
    m = tape_model
    rng = np.random.default_rng(11)
    forces = rng.standard_normal((m.grid.n_cells, 3))
    f = m.angles.cells.spread(forces)
    assert f.sum(axis=0) == pytest.approx(forces.sum(axis=0), abs=1e-13)
    X3 = np.column_stack([m.X, np.zeros(len(m.X))])
    cent = m.angles.cells.centroids(X3)
    torque_cells = np.cross(cent, forces).sum(axis=0)
    assert np.cross(X3, f).sum(axis=0) == pytest.approx(torque_cells, abs=1e-15)


def test_rigid_rotation_reports_theta0_in_every_cell(tape_model):
    m = tape_model
    for theta0 in (0.3, -1.2, 2.5):
        u, w = _rigid_state(m.disc, _rotation_x(theta0), np.array([0.0, 1e-4, -2e-4]))
        assert np.abs(m.angles.theta(u, w) - theta0).max() < 1e-12


def test_pure_twist_reports_linear_theta(tape_model):
    # each cross-section X turned by κX about the axis: cells report κ x̄_k (their columns are symmetric about x̄_k)
    m = tape_model
    kappa = 40.0  # rad/m
    X3 = np.column_stack([m.X, np.zeros(len(m.X))])
    th = kappa * m.X[:, 0]
    x = np.column_stack([m.X[:, 0], m.X[:, 1] * np.cos(th), m.X[:, 1] * np.sin(th)])
    d = np.column_stack([np.zeros_like(th), -np.sin(th), np.cos(th)])
    theta = m.angles.theta(x - X3, d - np.array([0.0, 0.0, 1.0]))
    xbar = m.angles.cells.centroids(X3)[:, 0]
    assert np.abs(theta - kappa * xbar).max() < 1e-12


def test_theta_jacobian_matches_finite_differences(tape_model):
    m = tape_model
    rng = np.random.default_rng(5)
    u, w = _random_state(m.disc, rng, amp_u=1e-5, amp_w=0.05)
    theta, jac = m.angles.jacobian(u, w)
    v = rng.standard_normal((m.disc.n, 6)) * np.r_[np.full(3, 1e-4), np.ones(3)]
    eps = 1e-7
    tp = m.angles.theta(u + eps * v[:, :3], w + eps * v[:, 3:])
    tm = m.angles.theta(u - eps * v[:, :3], w - eps * v[:, 3:])
    assert (tp - tm) / (2 * eps) == pytest.approx(jac @ v.ravel(), rel=1e-6, abs=1e-9)


# ------------------------------------------------------------------------------------------------ ShellModel


def _edge_forces(grid, line_load):
    """Opposite out-of-plane line loads [N/m] on the two edge rows of cells (the seed's K × B∥ pattern)."""
    i, _ = grid.cell_ij(np.arange(grid.n_cells))
    f = np.zeros((grid.n_cells, 3))
    f[i == 0, 2] = -line_load * grid.hx
    f[i == grid.nw - 1, 2] = line_load * grid.hx
    return f


def test_step_twists_the_tape_and_rolls_back_bit_identically():
    grid = CouplingGrid(nw=4, nl=9, length=9e-3, width=2e-3)
    geometry = TapeGeometry(length=9e-3, width=2e-3, thickness=50e-6, clip_length=2e-3)
    m = ShellModel(grid, geometry=geometry, config=ShellConfig(dx=0.25e-3))
    assert np.all(m.theta() == 0.0)
    m.step(0.0, 1.0, _edge_forces(grid, 2.0))
    theta1 = m.theta()
    # positive z on the +y edge, negative on the −y edge turn the section positively about x
    assert theta1.max() > 0 and np.all(theta1 >= -1e-12)
    saved = m.get_state()
    m.step(1.0, 1.0, _edge_forces(grid, 4.0))
    after = m.get_state()
    m.set_state(saved)
    assert np.array_equal(m.theta(), theta1)
    m.step(1.0, 1.0, _edge_forces(grid, 4.0))
    for key, value in after.items():
        assert np.array_equal(m.get_state()[key], value), key
    out = m.outputs()
    # static equilibrium, elastic: the work of the loads along the path equals the stored energy (quadrature error
    # ≈ 1e-6 at this θ, see the next test)
    assert out["strain_energy"] == pytest.approx(out["external_work"], rel=1e-4)
    assert out["plastic_dissipation"] == 0.0


def test_increment_work_is_fourth_order_where_the_trapezoid_is_second():
    # one elastic increment of a twisting tape: the loads' work by Simpson's rule on the rotating path against
    # the stored energy (the exact work: Π is the potential of the loads on the equilibrium path), and the plain
    # trapezoid ½ f·Δx. Halving the load (θ ≈ 0.024 → 0.012 rad) divides the trapezoid's error by 4 (order 2;
    # measured 3.8) and Simpson's by 16 (order 4; measured 14.7): asserted ≥ 3 and ≥ 10
    grid = CouplingGrid(nw=4, nl=9, length=9e-3, width=2e-3)
    geometry = TapeGeometry(length=9e-3, width=2e-3, thickness=50e-6, clip_length=2e-3)
    errors = []
    for q in (40.0, 20.0):
        m = ShellModel(grid, geometry=geometry, config=ShellConfig(dx=0.25e-3, plasticity=False))
        forces = _edge_forces(grid, q)
        m.step(0.0, 1.0, forces)
        out = m.outputs()
        trapezoid = 0.5 * float(np.sum(m.angles.cells.spread(forces) * m.displacements))
        energy = out["strain_energy"]
        errors.append((abs(out["external_work"] / energy - 1), abs(trapezoid / energy - 1)))
    (simpson_1, trap_1), (simpson_2, trap_2) = errors
    assert trap_1 / trap_2 > 3.0
    assert simpson_1 / simpson_2 > 10.0
    assert simpson_1 < 1e-3 * trap_1


def test_step_rejects_bad_inputs_and_keeps_state_on_failure():
    grid = CouplingGrid(nw=4, nl=9, length=9e-3, width=2e-3)
    geometry = TapeGeometry(length=9e-3, width=2e-3, thickness=50e-6, clip_length=2e-3)
    m = ShellModel(grid, geometry=geometry, config=ShellConfig(dx=0.25e-3, max_iter=1, max_load_cuts=0, passage="none"))
    with pytest.raises(ModelInputError, match="forces"):
        m.step(0.0, 1.0, np.zeros((3, 3)))
    bad = np.zeros((grid.n_cells, 3))
    bad[0, 0] = np.nan
    with pytest.raises(ModelInputError, match="non-finite"):
        m.step(0.0, 1.0, bad)
    with pytest.raises(ModelInputError, match="kmag"):
        m.step(0.0, 1.0, np.zeros((grid.n_cells, 3)), kmag=np.full(grid.n_cells, np.nan))
    before = m.get_state()
    with pytest.raises(ConvergenceError):
        m.step(0.0, 1.0, _edge_forces(grid, 50.0))  # one Newton iteration cannot reach 1e-8
    for key, value in before.items():
        assert np.array_equal(m.get_state()[key], value), key


def test_torsional_spring_pulls_theta_to_its_reference():
    # with only the spring (no forces) and kmag ≫ the tape's own torsional stiffness per cell
    # (GJ/ℓ ≈ 1e-5 N·m² / 1e-3 m), θ_k → θ_ref in the cells of the free span
    grid = CouplingGrid(nw=4, nl=9, length=9e-3, width=2e-3)
    geometry = TapeGeometry(length=9e-3, width=2e-3, thickness=50e-6, clip_length=2e-3)
    m = ShellModel(grid, geometry=geometry, config=ShellConfig(dx=0.25e-3))
    _, j = grid.cell_ij(np.arange(grid.n_cells))
    middle = j == 4  # the central column of cells
    theta_ref = np.where(middle, 0.02, 0.0)
    kmag = np.where(middle, 1.0, 0.0)  # N·m/rad
    m.step(0.0, 1.0, np.zeros((grid.n_cells, 3)), kmag=kmag, theta_ref=theta_ref)
    theta = m.theta()
    # the spring torque kmag(θref − θ) balances the tape's, of order GJ θ/(ℓ/2) ≈ 1.14e-5·0.02/1e-3 ≈ 2e-4 N·m,
    # so θ falls short of θref by about 2e-4/kmag ≈ 2e-4 rad (1 %)
    assert theta[middle] == pytest.approx(0.02, rel=0.03)


def test_section_spring_is_the_energy_of_its_blocks():
    # the spring ½ δθᵀ (diag(kmag) + P) δθ: its residual is the gradient of its energy (central differences of the
    # energy along a random direction, error O(ε²) ≈ 1e-10 of the slope), its tangent the Gauss–Newton Jθᵀ(·)Jθ, and a
    # block with only a diagonal is the per-cell spring to round-off
    grid = CouplingGrid(nw=4, nl=9, length=9e-3, width=2e-3)
    geometry = TapeGeometry(length=9e-3, width=2e-3, thickness=50e-6, clip_length=2e-3)
    m = ShellModel(grid, geometry=geometry, config=ShellConfig(dx=0.25e-3))
    m.step(0.0, 1.0, _edge_forces(grid, 2.0))
    rng = np.random.default_rng(3)
    a = rng.normal(size=(grid.nl, grid.nw, grid.nw)) * 1e-3
    blocks = a @ a.transpose(0, 2, 1)  # N·m/rad, symmetric positive semi-definite
    kmag = rng.uniform(0, 1e-3, grid.n_cells)
    theta_ref = m.theta() + rng.normal(size=grid.n_cells) * 1e-3
    spring = m._spring(kmag, theta_ref, blocks)
    x, d = m._u, m._w
    r, k, energy = spring(x, d, True)
    direction = rng.normal(size=r.shape) * 1e-6
    direction[~np.isin(np.arange(m.disc.n), m.disc.free_ids)] = 0.0
    eps = 1e-3
    plus = spring(x + eps * direction[:, :3], d + eps * direction[:, 3:], False)[2]
    minus = spring(x - eps * direction[:, :3], d - eps * direction[:, 3:], False)[2]
    slope = float(np.sum(r * direction))
    assert (plus - minus) / (2 * eps) == pytest.approx(slope, rel=1e-6)
    free = m.disc.free_ids
    dfree = direction[free].ravel()
    r_plus = spring(x + eps * direction[:, :3], d + eps * direction[:, 3:], False)[0][free].ravel()
    r_minus = spring(x - eps * direction[:, :3], d - eps * direction[:, 3:], False)[0][free].ravel()
    # θ is linear in (x, d) to first order; the term with ∂²θ (∝ θ − θ_ref, module docstring) is what separates the
    # Gauss–Newton tangent from the exact Hessian: here |θ − θ_ref| ~ 1e-3 rad, so agreement to 1 %
    assert k @ dfree == pytest.approx((r_plus - r_minus) / (2 * eps), abs=1e-2 * np.abs(k @ dfree).max())
    diagonal = np.zeros_like(blocks)
    diagonal[:, np.arange(grid.nw), np.arange(grid.nw)] = kmag.reshape(grid.nl, grid.nw)
    r_cell, k_cell, e_cell = m._spring(kmag, theta_ref)(x, d, True)
    r_block, k_block, e_block = m._spring(np.zeros(grid.n_cells), theta_ref, diagonal)(x, d, True)
    assert r_block == pytest.approx(r_cell, rel=1e-12, abs=1e-15)
    assert e_block == pytest.approx(e_cell, rel=1e-12)
    assert abs(k_block - k_cell).max() <= 1e-12 * abs(k_cell).max()
    with pytest.raises(ModelInputError, match="symmetric"):
        m.step(1.0, 1.0, np.zeros((grid.n_cells, 3)), kmag_section=blocks + a)
    with pytest.raises(ModelInputError, match="kmag_section must have shape"):
        m.step(1.0, 1.0, np.zeros((grid.n_cells, 3)), kmag_section=blocks[:-1])


def test_negative_kmag_is_a_destabilising_spring():
    # PEEC reports kmag < 0 in cells whose magnetic torque grows as they turn: the shell must take it as a softening
    # spring. With the spring on the central column of cells (θ_ref = 0) and a small twisting couple there, the
    # response is linear, (K + kmag P) θ = b with P ≈ rank one (the column's four cells turn nearly together), so
    # 1/θ is linear in kmag (Sherman–Morrison): measured second difference 1.2 % of the first; asserted 3 % (the
    # four cells' θ differ by ≈ 5 %, which is what keeps P from being exactly rank one)
    grid = CouplingGrid(nw=4, nl=9, length=9e-3, width=2e-3)
    geometry = TapeGeometry(length=9e-3, width=2e-3, thickness=50e-6, clip_length=2e-3)
    i, j = grid.cell_ij(np.arange(grid.n_cells))
    middle = j == 4
    forces = np.zeros((grid.n_cells, 3))
    forces[(i == 0) & middle, 2] = -2e-4  # N: opposite edge loads, a couple about x
    forces[(i == grid.nw - 1) & middle, 2] = 2e-4
    inverse = []
    for k in (-5e-4, 0.0, 5e-4):  # N·m/rad, about a tenth of the column's own torsional stiffness
        m = ShellModel(grid, geometry=geometry, config=ShellConfig(dx=0.25e-3))
        m.step(0.0, 1.0, forces, kmag=np.where(middle, k, 0.0), theta_ref=np.zeros(grid.n_cells))
        inverse.append(1.0 / m.theta()[middle].mean())
    assert inverse[0] < inverse[1] < inverse[2]  # softer with kmag < 0, stiffer with kmag > 0
    first = inverse[2] - inverse[0]
    assert abs(inverse[2] - 2 * inverse[1] + inverse[0]) < 0.03 * first


def test_snapshot_and_cross_section_plot(tmp_path):
    import meshio

    grid = CouplingGrid(nw=4, nl=9, length=9e-3, width=2e-3)
    geometry = TapeGeometry(length=9e-3, width=2e-3, thickness=50e-6, clip_length=2e-3)
    m = ShellModel(grid, geometry=geometry, config=ShellConfig(dx=0.25e-3))
    m.step(0.0, 1.0, _edge_forces(grid, 2.0))
    path = m.write_snapshot(tmp_path, 1.0)
    m.write_snapshot(tmp_path, 2.0)
    mesh = meshio.read(path)
    nx, ny = m.shape
    assert mesh.points.shape == (2 * nx * ny, 3)
    assert mesh.cells_dict["hexahedron"].shape == ((nx - 1) * (ny - 1), 8)
    # the extrusion spans the thickness along the directors
    gap = np.linalg.norm(mesh.points[nx * ny :] - mesh.points[: nx * ny], axis=1)
    assert gap == pytest.approx(np.full(nx * ny, geometry.thickness), rel=1e-3)
    assert (tmp_path / "shell.pvd").read_text().count("<DataSet") == 2

    from rebcosim.models.sph.shell.plot import plot_cross_sections

    ax = plot_cross_sections(m, [4.5e-3, 6e-3])
    assert len(ax.get_legend().get_texts()) == 2


def test_dynamic_solver_through_the_shell_model_balances_energy_and_rolls_back():
    # ShellConfig(solver="dynamic") integrates the tape's motion (models/sph/solvers/shell_dynamic.py, verified there
    # against frequencies and the static solution); through ShellModel: undamped, the work of the ramped edge loads
    # equals strain + kinetic energy (symplectic Verlet with thousands of steps per span: measured 1e-6 relative;
    # asserted 1e-3), and a step repeated after set_state is bit-identical (the velocities are part of the state)
    grid = CouplingGrid(nw=4, nl=9, length=9e-3, width=2e-3)
    geometry = TapeGeometry(length=9e-3, width=2e-3, thickness=50e-6, clip_length=2e-3)
    m = ShellModel(grid, geometry=geometry, config=ShellConfig(dx=0.5e-3, solver="dynamic"))
    m.step(0.0, 2e-5, _edge_forces(grid, 2.0), hold="interpolate")
    saved = m.get_state()
    m.step(2e-5, 2e-5, _edge_forces(grid, 2.0), hold="zoh")
    after = m.get_state()
    out = m.outputs()
    assert out["kinetic_energy"] > 0.0
    total = out["strain_energy"] + out["kinetic_energy"] + out["plastic_dissipation"]
    assert total == pytest.approx(out["external_work"], rel=1e-3)
    m.set_state(saved)
    m.step(2e-5, 2e-5, _edge_forces(grid, 2.0), hold="zoh")
    for key, value in after.items():
        assert np.array_equal(m.get_state()[key], value), key
