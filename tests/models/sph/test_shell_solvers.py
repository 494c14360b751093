"""The shell's static solver: banded Cholesky, rotation-consistent updates, thread-independent kernels."""

import numba
import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from rebcosim.models.common import ModelInputError, TapeMaterial
from rebcosim.models.sph import ShellConfig
from rebcosim.models.sph.shell.band import SplitBandCholesky
from rebcosim.models.sph.shell.discretisation import stencil_chunks
from rebcosim.models.sph.shell.model import _rotate, _screw_path, strip_shell
from rebcosim.models.sph.solvers.newton_strategies import CostRule, EnergySearch, RateRule
from rebcosim.models.sph.solvers.shell_newton import (
    CorotatedChords,
    NewtonSolver,
    _BandLU,
    _factorise,
    _MembraneRelaxation,
    _RotationCorrection,
    _SparseLU,
    _unit_directors,
    _update_directors,
)

TAPE = TapeMaterial()


@pytest.fixture(scope="module")
def strip():
    cfg = ShellConfig(dx=0.5e-3)
    disc, shape = strip_shell(6e-3, 3e-3, 50e-6, TAPE, cfg, fixed=lambda X: X[:, 0] < 1e-3)
    rng = np.random.default_rng(7)
    u = 2e-6 * rng.standard_normal((disc.n, 3))
    w = 1e-2 * rng.standard_normal((disc.n, 3))
    u[disc.fixed] = 0.0
    w[disc.fixed] = 0.0
    return disc, u, w


def test_band_cholesky_solves_the_tangent_like_a_sparse_lu(strip):
    # the same linear system by two factorisations, at a mildly deformed (positive definite) state: agreement to
    # the conditioning of the scaled tangent (cond(S K S) ≈ 1e6 here: membrane against bending) in double precision
    disc, u, w = strip
    ep = np.zeros((disc.n, disc.n_points, 3))
    k = disc.tangent(0.01 * u, 0.01 * w, ep)[4]
    rhs = np.random.default_rng(1).standard_normal(k.shape[0])
    band = SplitBandCholesky(k)
    ref = sla.spsolve(k.tocsc(), rhs)
    assert np.linalg.norm(band.solve(rhs) - ref) <= 1e-8 * np.linalg.norm(ref)
    assert isinstance(_factorise(k), SplitBandCholesky)


def test_indefinite_tangent_falls_back_to_the_band_lu(strip):
    # the random state compresses some bonds far past buckling: its tangent is indefinite
    disc, u, w = strip
    ep = np.zeros((disc.n, disc.n_points, 3))
    k = disc.tangent(u, w, ep)[4]
    with pytest.raises(np.linalg.LinAlgError):
        SplitBandCholesky(k)
    factor = _factorise(k)
    assert isinstance(factor, _BandLU)
    rhs = np.ones(k.shape[0])
    # both pivoting LUs solve it to the conditioning (≈ 1e6 after scaling) times double precision
    for solver in (factor, _SparseLU(k)):
        assert np.linalg.norm(k @ solver.solve(rhs) - rhs) <= 1e-8 * np.linalg.norm(rhs)


def test_rotation_correction_is_the_second_order_term_of_a_rigid_rotation():
    # for a uniform rotation ω about a held particle X_c the least-squares correction is exactly
    # c* = ½ ω × (ω × (X − X_c)) (its bond differences are the s_ab of the normal equations): to round-off.
    # Then x = X + ω × r + c has bond-length errors O(ω⁴) (the second-order Taylor polynomial of a rotation),
    # against O(ω²) for the plain linear update: halving ω divides them by 16 and 4 (asserted ± 5 %)
    cfg = ShellConfig(dx=0.5e-3)

    def centre_only(X):
        mask = np.zeros(X.shape[0], dtype=bool)
        mask[np.argmin(np.linalg.norm(X - np.array([3e-3, 0.0]), axis=1))] = True
        return mask

    disc, _ = strip_shell(6e-3, 3e-3, 50e-6, TAPE, cfg, fixed=centre_only)
    corr = _RotationCorrection(disc)
    X3 = np.column_stack([disc.X, np.zeros(disc.n)])
    r = X3 - X3[disc.fixed][0]
    a, b = corr.a, corr.b
    ref = np.linalg.norm(X3[b] - X3[a], axis=1)
    errors = []
    for omega in (4e-2, 2e-2):
        om = np.array([omega, 0.3 * omega, 0.0])
        c = corr.field(np.zeros((disc.n, 3)), np.tile(om, (disc.n, 1)))
        exact = 0.5 * np.cross(om, np.cross(om, r))
        assert np.abs(c - exact).max() <= 1e-10 * np.abs(exact).max()
        x = X3 + np.cross(om, r)
        plain = np.abs(np.linalg.norm(x[b] - x[a], axis=1) - ref).max()
        x += c
        corrected = np.abs(np.linalg.norm(x[b] - x[a], axis=1) - ref).max()
        errors.append((corrected, plain))
    (e1, p1), (e2, p2) = errors
    assert p1 / p2 == pytest.approx(4.0, rel=0.05)
    assert e1 / e2 == pytest.approx(16.0, rel=0.05)
    assert e1 < 1e-3 * p1


def test_rodrigues_rotation_preserves_length_and_matches_the_matrix():
    axis = np.array([[1.0, 0.0, 0.0], [0.0, 0.6, 0.8]])
    v = np.array([[0.0, 1.0, 0.0], [1.0, 2.0, 3.0]])
    out = _rotate(axis, np.array([np.pi / 2, 0.3]), v)
    assert np.allclose(out[0], [0.0, 0.0, 1.0], atol=1e-15)  # about x by 90°: ŷ → ẑ
    assert np.linalg.norm(out[1]) == pytest.approx(np.linalg.norm(v[1]), rel=1e-14)
    assert np.dot(out[1], axis[1]) == pytest.approx(np.dot(v[1], axis[1]), rel=1e-14)


@pytest.mark.parametrize("sigma", [0.0, 0.3, 1.0, 1.7])
def test_predictor_continues_a_screw_motion_exactly_at_every_scale(sigma):
    # points turned about an axis (direction e through c) by φ_k and shifted along it by t_k, directors turned with
    # them; the predictor's path at scale τ = σ s must land on the screw by (1 + τ) φ_k, (1 + τ) t_k from the old
    # points (round-off only: 1e-12 of the 1 mm lever arms), which the linearly scaled rotated increment
    # R(τφ) τ Δu misses at second order in φ for τ ≠ 1
    rng = np.random.default_rng(3)
    n, s = 6, 0.8
    e = np.array([[1.0, 0.0, 0.0]]).repeat(n, axis=0)
    c = np.array([0.0, 0.3e-3, -0.2e-3])
    p_old = rng.uniform(-1e-3, 1e-3, (n, 3))
    phi = rng.uniform(0.05, 0.6, n)
    shift = rng.uniform(-1e-5, 1e-5, n)
    d_old = _rotate(e, rng.uniform(0.0, 0.3, n), np.array([[0.0, 0.0, 1.0]]).repeat(n, axis=0))

    def screw(k):
        return c + _rotate(e, k * phi, p_old - c) + (k * shift)[:, None] * e

    p_now, d_now = screw(1.0), _rotate(e, phi, d_old)
    du, dw = _screw_path(p_now - p_old, d_old, d_now, s)(sigma)
    tau = sigma * s
    assert np.abs(p_now + du - screw(1.0 + tau)).max() <= 1e-12 * 1e-3
    assert np.abs(d_now + dw - _rotate(e, (1.0 + tau) * phi, d_old)).max() <= 1e-12
    if 0.0 < tau != 1.0:
        linear = _rotate(e, tau * phi, tau * (p_now - p_old))
        assert np.abs(p_now + linear - screw(1.0 + tau)).max() > 1e-3 * np.abs(du).max()


def test_membrane_relaxation_undoes_an_in_plane_displacement_of_the_flat_strip(strip):
    # a small in-plane displacement δ of the free particles of the flat, stress-free strip: its residual is the
    # membrane stiffness times δ up to terms of second order in the strain |δ|/dx (1e-10 m / 500 µm: 2e-7), so one
    # relaxation step returns to the reference to that order; 1e-5 of |δ| allows 50× that
    disc, _, _ = strip
    rng = np.random.default_rng(5)
    ep = np.zeros((disc.n, disc.n_points, 3))
    zero = np.zeros((disc.n, 3))
    u = np.zeros((disc.n, 3))
    u[disc.free_ids, :2] = 1e-10 * rng.standard_normal((disc.free_ids.size, 2))
    res = disc.forces(u, zero, ep)[0][disc.free_ids].ravel()
    back = _MembraneRelaxation(disc).relax(u, res)
    assert np.abs(back).max() <= 1e-5 * np.abs(u).max()
    assert np.all(back[:, 2] == 0.0)  # out of plane untouched


@pytest.mark.parametrize("chunks", [2, 4])
def test_kernel_chunks_run_disjoint_stencils_in_each_phase(strip, chunks):
    # the groups of one phase run at once on different threads and scatter into their stencils' entries, so within
    # a phase no two groups may share a stencil member; every active particle runs exactly once. On the seed-width
    # tape at 250 µm (16 rows, stencils one column wide) each cut's strip is the 2 columns within reach of the
    # previous piece's stencils, and the cores (one thread's work each) are balanced to within a column.
    seed_like, (nx, ny, _, _) = strip_shell(45e-3, 4e-3, 50e-6, TAPE, ShellConfig(dx=250e-6),
                                            fixed=lambda X: (X[:, 0] < 5e-3) | (X[:, 0] > 40e-3))  # fmt: skip
    for disc in (strip[0], seed_like):
        phase_ptr, group_ptr, ids = stencil_chunks(disc.ptr, disc.idx, disc.active, chunks)
        assert np.array_equal(np.sort(ids), disc.active)
        for ph in range(phase_ptr.size - 1):
            groups = [ids[group_ptr[g] : group_ptr[g + 1]] for g in range(phase_ptr[ph], phase_ptr[ph + 1])]
            stencils = [np.unique(np.concatenate([disc.idx[disc.ptr[a] : disc.ptr[a + 1]] for a in g])) for g in groups]
            touched = np.concatenate(stencils)
            assert np.unique(touched).size == touched.size
    sizes = np.diff(group_ptr)
    assert phase_ptr.tolist() == [0, chunks, 2 * chunks - 1]
    assert np.all((sizes[chunks:] >= 2 * ny) & (sizes[chunks:] <= 3 * ny))  # a cut inside a column: part of a third
    assert sizes[:chunks].max() - sizes[:chunks].min() <= ny


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs two numba threads")
def test_forces_and_tangent_are_bit_identical_with_one_and_two_threads_and_serially(strip, monkeypatch):
    # the phases run in order and the groups of a phase touch disjoint entries, so every sum is formed in the
    # same order: the parallel kernels on 2 threads and the serial ones (small shells, or one numba thread)
    # agree bit for bit
    from rebcosim.models.sph.shell import discretisation

    disc, u, w = strip
    ep = np.zeros((disc.n, disc.n_points, 3))
    before = numba.get_num_threads()
    out = {}
    try:
        monkeypatch.setattr(discretisation, "PARALLEL_MIN_PARTICLES", 0)
        for nt in (1, 2):
            numba.set_num_threads(nt)
            r, energy, status, _, k = disc.tangent(u, w, ep)
            rf, energy_f, _, _ = disc.forces(u, w, ep)
            out[nt] = (r.copy(), energy, k.data.copy(), rf.copy(), energy_f)
    finally:
        numba.set_num_threads(before)
    monkeypatch.setattr(discretisation, "PARALLEL_MIN_PARTICLES", 10**9)
    r, energy, status, _, k = disc.tangent(u, w, ep)
    rf, energy_f, _, _ = disc.forces(u, w, ep)
    out["serial"] = (r, energy, k.data, rf, energy_f)
    for a, b, c in zip(out[1], out[2], out["serial"], strict=True):
        assert np.array_equal(a, b)
        assert np.array_equal(a, c)


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs two numba threads")
def test_a_static_step_is_bit_identical_on_one_and_two_threads():
    # the whole step: chunk-parallel kernels (416 active particles ≥ PARALLEL_MIN_PARTICLES) against the serial
    # ones, and the band's halves on two threads against one after the other (n = 2 400 DOFs ≥ 5 kd = 565: split)
    from rebcosim.models.common import CouplingGrid
    from rebcosim.models.sph import ShellModel

    grid = CouplingGrid(nw=4, nl=9, length=45e-3, width=4e-3)
    i, _ = grid.cell_ij(np.arange(grid.n_cells))
    f = np.zeros((grid.n_cells, 3))
    f[i == 0, 2], f[i == grid.nw - 1, 2] = -30.0 * grid.hx, 30.0 * grid.hx  # the seed's edge loads, 30 N/m
    before = numba.get_num_threads()
    out = {}
    try:
        for nt in (2, 1):
            numba.set_num_threads(nt)
            model = ShellModel(grid, config=ShellConfig(dx=500e-6))
            rep = model.step(0.0, 1.0, f)
            out[nt] = (model.theta(), model.von_mises(), rep["factorisations"])
    finally:
        numba.set_num_threads(before)
    assert model.disc.active.size >= 400
    assert np.abs(out[1][0]).max() > 0.01  # a twisted tape, not a trivial state
    for a, b in zip(out[1], out[2], strict=True):
        assert np.array_equal(a, b)


def _rot_x(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def test_corotated_chord_solve_is_the_solve_with_the_rigidly_rotated_tangent():
    # objectivity: the tangent at a rigidly rotated state is Rb K Rbᵀ (Rb = R on each particle's force and director
    # block). The corotated chord step Qᵀ K₀⁻¹ Q r on the factorisation K₀ of the unrotated state therefore solves
    # with the rotated state's own tangent, while the plain chord step K₀⁻¹ r is off by O(1) (the membrane and
    # director-stretch stiffness, ~12 (dx/t)² × the bending stiffness, lies along turned directions). State: a
    # free strip under a uniform in-plane stretch (directors exactly ẑ, so the smallest rotation taking the turned
    # directors back is Rᵀ itself), turned by 0.4 rad about x. The rigid modes of the free strip are removed by a
    # blockwise isotropic regularisation ε I (invariant under the rotation).
    cfg = ShellConfig(dx=0.5e-3, plasticity=False)
    disc, _ = strip_shell(4e-3, 2e-3, 50e-6, TAPE, cfg)
    nf = disc.free_ids.size
    ep = np.zeros((disc.n, disc.n_points, 3))
    u_a = np.zeros((disc.n, 3))
    u_a[:, :2] = 1e-4 * disc.X  # 1e-4 uniform in-plane stretch: a membrane prestress (geometric stiffness)
    w_a = np.zeros((disc.n, 3))
    rot = _rot_x(0.4)
    x_b = np.column_stack([disc.X, np.zeros(disc.n)]) + u_a
    x_b = x_b @ rot.T
    u_b = x_b.copy()
    u_b[:, :2] -= disc.X
    w_b = np.tile(rot[:, 2], (disc.n, 1)) - np.array([0.0, 0.0, 1.0])
    k_a = disc.tangent(u_a, w_a, ep)[4].tocsr()
    k_b = disc.tangent(u_b, w_b, ep)[4].tocsr()
    rb = sp.block_diag([rot] * (2 * nf), format="csr")
    assert sla.norm(k_b - rb @ k_a @ rb.T) <= 1e-9 * sla.norm(k_a)  # round-off of |K| ~ E t
    diag = np.abs(k_a.diagonal()).reshape(-1, 6)
    eps = 1e-3 * np.repeat(diag.mean(axis=0).reshape(2, 3).mean(axis=1), 3)  # per position / director triple
    reg = sp.diags(np.tile(eps, nf))
    factor = _factorise(k_a + reg)
    factor.frame = _unit_directors(w_a[disc.free_ids])
    rhs = np.random.default_rng(3).standard_normal(6 * nf)
    ref = sla.spsolve((k_b + reg).tocsc(), rhs)
    corotated = CorotatedChords().solve(factor, rhs, w_b[disc.free_ids])
    plain = factor.solve(rhs)
    # agreement to the conditioning of the regularised tangent (~1e7) times double precision
    assert np.linalg.norm(corotated - ref) <= 1e-7 * np.linalg.norm(ref)
    assert np.linalg.norm(plain - ref) >= 0.1 * np.linalg.norm(ref)


def test_update_path_slope_is_the_derivative_of_the_potential(strip):
    # dΠ/dα along the rotation-consistent path (positions x + α Δx + α² c, directors d + α Δd − α² q d) from the
    # residual R · dp/dα, against a central difference of Π (elastic, so Π is smooth): O(h²) = 1e-8 relative
    disc, u, w = strip
    ep = np.zeros((disc.n, disc.n_points, 3))
    cfg_disc, _ = strip_shell(
        6e-3, 3e-3, 50e-6, TAPE, ShellConfig(dx=0.5e-3, plasticity=False), fixed=lambda X: X[:, 0] < 1e-3
    )
    u0, w0 = 0.05 * u, 0.05 * w
    solver = NewtonSolver(cfg_disc)
    free = cfg_disc.free_ids
    du = np.zeros((free.size, 6))
    rng = np.random.default_rng(5)
    du[:, :3] = 1e-7 * rng.standard_normal((free.size, 3))
    du[:, 3:] = 1e-3 * rng.standard_normal((free.size, 3))
    unk = np.ones(6 * free.size, dtype=bool)
    path = solver._path(u0, w0, du, unk, False)

    def potential(alpha):
        xa, da = path.at(alpha)
        return cfg_disc.forces(xa, da, ep)[1]

    for alpha in (0.0, 0.6, 1.0):
        xa, da = path.at(alpha)
        res = cfg_disc.forces(xa, da, ep)[0][free].ravel()
        h = 1e-4
        fd = (potential(alpha + h) - potential(alpha - h)) / (2 * h)
        assert path.slope(res, alpha) == pytest.approx(fd, rel=1e-6)
    # at α = 1 the path is the full linear step with its rotation correction and director-stretch removal
    x1, d1 = path.at(1.0)
    xt = u0.copy()
    xt[free] += du[:, :3]
    xt += solver.rotation(u0, w0, du)
    assert np.array_equal(x1, xt)
    assert np.allclose(d1, _update_directors(w0, free, du[:, 3:]), rtol=0, atol=1e-15)


@pytest.mark.parametrize(
    ("rate", "remaining", "kd", "refresh"),
    [
        # chord steps still needed ln F / ln(1/rate) against a new tangent (kd/55 chord steps) plus ln F / ln 4
        (0.2, 1e4, 209, False),  # below chord_rate = 0.25: always kept
        (0.5, 1e4, 497, False),  # 13.3 chord steps against 9.0 + 6.6
        (0.5, 1e4, 209, True),  # 13.3 against 3.8 + 6.6
        (0.6, 1e4, 497, True),  # 18.0 against 15.7
    ],
)
def test_cost_rule_keeps_a_slowly_contracting_factorisation_while_it_is_cheaper(rate, remaining, kd, refresh):
    class Factor:
        pass

    factor = Factor()
    factor.kd = kd
    assert CostRule(0.25).refresh(rate, remaining, factor) is refresh
    assert RateRule(0.25).refresh(rate, remaining, factor) is (rate > 0.25)  # the plain rate rule


def test_solver_options_are_checked():
    for kwargs, name in (({"line_search": "exact"}, "line_search"), ({"chord_policy": "x"}, "chord_policy"),
                         ({"predictor": "linear"}, "predictor")):  # fmt: skip
        with pytest.raises(ModelInputError, match=name):
            ShellConfig(**kwargs)
    with pytest.raises(ValueError, match="energy_eta"):
        EnergySearch(eta=1.5)
    with pytest.raises(ValueError, match="chord rate"):
        RateRule(1.0)


def test_solver_paths_reach_the_same_equilibrium_of_a_twisting_tape():
    # the seed's edge-load pattern on the seed tape at 500 µm (45 × 4 mm, clips 10 mm), two 10 % increments: every
    # combination of line search, chord policy, corotation, predictor and membrane relaxation converges to the same
    # equilibrium. Two solutions with ‖R‖ ≤ 1e-8 ‖f‖ differ by at most that times the compliance of the softest
    # (twist) mode over the stiffest (~1e3 here): 1e-5 relative in θ is the bound, measured ≤ 2e-10
    # (θ = 0.14 rad). The energy search shortens the first Newton step from the flat tape (the linear twist
    # overshoots the trapeze-stiffened one).
    from rebcosim.models.common import CouplingGrid, TapeGeometry
    from rebcosim.models.sph import ShellModel

    grid = CouplingGrid(nw=4, nl=45, length=45e-3, width=4e-3)
    geometry = TapeGeometry()
    i, _ = grid.cell_ij(np.arange(grid.n_cells))
    base = np.zeros((grid.n_cells, 3))
    base[i == 0, 2] = -60.0 * grid.hx  # N: 60 N/m on each edge row (bench_shell.py)
    base[i == grid.nw - 1, 2] = 60.0 * grid.hx
    thetas = {}
    for options in (
        {"corotate": False, "chord_policy": "rate", "line_search": "residual"},
        {"corotate": True, "chord_policy": "cost", "line_search": "energy"},
        {"corotate": True, "chord_policy": "rate", "line_search": "residual"},
        {
            "corotate": True,
            "chord_policy": "cost",
            "line_search": "energy",
            "predictor": "plain",
            "relax_membrane": False,
        },
    ):
        model = ShellModel(grid, geometry=geometry, config=ShellConfig(dx=0.5e-3, **options))
        alphas = []
        solve = model.newton.solve

        def recording(*args, _solve=solve, _alphas=alphas, **kwargs):
            out = _solve(*args, **kwargs)
            _alphas.append([a for tag, a in out[3].history if tag == "alpha"])
            return out

        model.newton.solve = recording
        for s in (1, 2):
            model.step(float(s - 1), 1.0, 0.1 * s * base)
        thetas[tuple(options.items())] = model.theta()
        if options["line_search"] == "energy":
            assert alphas[0][0] < 1.0
    ref = thetas[("corotate", False), ("chord_policy", "rate"), ("line_search", "residual")]
    assert np.abs(ref).max() > 1e-3  # the tape twisted
    for theta in thetas.values():
        assert np.abs(theta - ref).max() <= 1e-5 * np.abs(ref).max()
