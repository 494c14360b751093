"""The shell's explicit `dynamic` solver: step estimate, energy, cantilever frequency, quasi-static limit."""

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from rebcosim.models.common import CouplingGrid, ModelInputError, TapeGeometry, TapeMaterial
from rebcosim.models.sph import ShellConfig, ShellModel
from rebcosim.models.sph.shell.model import strip_shell
from rebcosim.models.sph.solvers.shell_dynamic import ShellDynamics, auto_rotary_scale
from rebcosim.models.sph.solvers.shell_newton import NewtonSolver

E = 182e9
# ν = 0 (G = E/2): no anticlastic curvature, so the plate-strip and the beam frequency coincide (as in
# test_shell_physics' static cantilever); D = E t³/12
MAT0 = TapeMaterial(youngs_modulus=E, shear_modulus=E / 2, yield_stress=1e12)
LENGTH, WIDTH, CLAMP = 10e-3, 2e-3, 1e-3  # span L = 9 mm from the clamp line (between fixed and free columns)
SPAN = LENGTH - CLAMP
BETA1 = 1.8751  # first root of cos β cosh β = −1 (clamped–free beam)


def _cantilever(dx, t, material=MAT0, plastic=False):
    cfg = ShellConfig(dx=dx, plasticity=plastic)
    disc, (_, _, hx, _) = strip_shell(LENGTH, WIDTH, t, material, cfg, fixed=lambda X: X[:, 0] < CLAMP)
    end = disc.X[:, 0] > LENGTH - hx
    return disc, end


def _f1_theory(t):
    """f₁ = (β₁²/2π) √(D/(ρ t)) / L², D = E t³/12 (ν = 0) [Hz] (Euler–Bernoulli / plate strip)."""
    return BETA1**2 / (2 * np.pi) * np.sqrt(E * t**2 / (12 * MAT0.density)) / SPAN**2


def _zeros(disc):
    return np.zeros((disc.n, 3)), np.zeros((disc.n, 3)), np.zeros((disc.n, 6)), np.zeros((disc.n, disc.n_points, 3))


def _eigen(disc, dyn, which):
    """Angular frequency [rad/s] of the generalized eigenproblem K φ = ω² M φ on the free DOFs (reference state)."""
    u, w, _, ep = _zeros(disc)
    k = disc.tangent(u, w, ep)[-1].tocsr()
    m = sp.diags(dyn.mass[disc.free_ids].ravel())
    if which == "lowest":
        lam = sla.eigsh(k, k=1, M=m, sigma=0, which="LM", return_eigenvectors=False)[0]
    else:
        lam = sla.eigsh(k, k=1, M=m, which="LA", return_eigenvectors=False, tol=1e-10)[0]
    return float(np.sqrt(lam))


def _released(disc, end, t):
    """Static deflection under a tip load (tip deflection 1e-3 t: geometrically linear), to be released."""
    u, w, _, ep = _zeros(disc)
    load = 1e-3 * 3 * E * (WIDTH * t**3 / 12) * t / SPAN**3
    f = np.zeros((disc.n, 3))
    f[end, 2] = load / end.sum()
    u, w, _, _ = NewtonSolver(disc).solve(u, w, ep, f)
    return u, w


def _run_free(dyn, u, w, periods, samples_per_period, f1):
    """Undamped free vibration; returns sample times [s], tip deflections [m] and the per-span stats."""
    disc = dyn.disc
    v = np.zeros((disc.n, 6))
    ep = np.zeros((disc.n, disc.n_points, 3))
    zero = np.zeros((disc.n, 3))
    span = 1.0 / (f1 * samples_per_period)
    times, tips, stats = [], [], []
    end = disc.X[:, 0] > disc.X[:, 0].max() - 1e-12
    for k in range(int(periods * samples_per_period)):
        u, w, v, ep, _, st = dyn.advance(u, w, v, ep, zero, zero, span)
        times.append((k + 1) * span)
        tips.append(u[end, 2].mean())
        stats.append(st)
    return np.array(times), np.array(tips), stats


def _frequency_from_crossings(times, signal):
    """Mean frequency [Hz] from the linearly interpolated zero crossings (half periods)."""
    s = np.sign(signal)
    i = np.flatnonzero(s[:-1] != s[1:])
    tz = times[i] - signal[i] * (times[i + 1] - times[i]) / (signal[i + 1] - signal[i])
    return (len(tz) - 1) / (2 * (tz[-1] - tz[0]))


# ------------------------------------------------------------------------------------------------- fast tests
def test_step_estimate_is_below_the_exact_stability_limit():
    """Verlet is stable for ω_max Δt ≤ 2: the documented estimate Δt_est = 2/max(ω_m, ω_d) must not exceed
    2/ω_max, ω_max from the largest generalized eigenvalue of (K, M) — with and without rotary scaling; the
    'auto' scale lifts the step to the membrane bound (ω_d = ω_m)."""
    disc, _ = _cantilever(0.5e-3, 0.2e-3)
    for scale in (1.0, "auto"):
        dyn = ShellDynamics(disc, MAT0.density, rotary_scale=scale)
        exact = 2.0 / _eigen(disc, dyn, "highest")
        assert dyn.critical_dt <= exact
        # and not needlessly small: within 25 % of the exact limit (ω_m's factor 2 vs the measured 1.66 c_P/h)
        assert dyn.critical_dt > 0.75 * exact
    dyn = ShellDynamics(disc, MAT0.density)
    assert dyn.rotary_scale == pytest.approx(auto_rotary_scale(0.0, disc.h, 0.2e-3))
    assert dyn.omega_director == pytest.approx(dyn.omega_membrane, rel=1e-12)
    assert ShellDynamics(disc, MAT0.density, rotary_scale=1.0).dt < dyn.dt / 4  # the director bound, lifted


def test_short_undamped_run_conserves_energy_and_keeps_the_clamp():
    """300 steps of free vibration from a released static deflection: the energy error of the symplectic scheme
    stays below 1e-3 of the stored energy (O(ω²Δt²) oscillation, ≈ 1e-5 expected at ω₁Δt ≈ 2e-3), the clamped
    particles do not move, and the inputs are not modified."""
    t = 0.2e-3
    disc, end = _cantilever(0.5e-3, t)
    u0, w0 = _released(disc, end, t)
    dyn = ShellDynamics(disc, MAT0.density)
    v0 = np.zeros((disc.n, 6))
    ep0 = np.zeros((disc.n, disc.n_points, 3))
    zero = np.zeros((disc.n, 3))
    u, w, v, ep, depbar, st = dyn.advance(u0, w0, v0, ep0, zero, zero, 300 * dyn.dt)
    assert st.steps == 300
    assert st.strain_energy_start > 0
    assert abs(st.energy_error) < 1e-3 * st.strain_energy_start
    assert st.kinetic_energy > 0.01 * st.strain_energy_start  # it did move
    assert np.all(u[disc.fixed] == 0) and np.all(w[disc.fixed] == 0) and np.all(v[disc.fixed] == 0)
    assert np.all(depbar == 0) and st.plastic_dissipation == 0
    assert np.all(v0 == 0) and np.abs(u0 - _released(disc, end, t)[0]).max() == 0  # inputs untouched


def test_ramped_load_does_the_work_it_stores():
    """From rest, a linearly ramped tip load over many periods with damping: W = T + U + D_c to the integrator's
    O(Δt²) error, the energy balance of the damped central difference (module docstring)."""
    t = 0.2e-3
    disc, end = _cantilever(0.5e-3, t)
    f1 = _f1_theory(t)
    dyn = ShellDynamics(disc, MAT0.density, damping=2 * np.pi * f1)
    u, w, v, ep = _zeros(disc)
    f = np.zeros((disc.n, 3))
    f[end, 2] = 1e-3
    _, _, _, _, _, st = dyn.advance(u, w, v, ep, np.zeros_like(f), f, 400 * dyn.dt)
    assert st.external_work > 0 and st.damping_dissipation > 0
    assert abs(st.energy_error) < 1e-3 * st.external_work


def test_zoh_and_interpolate_differ_only_in_the_load_history():
    """ZOH holds f_ext_new over the span, interpolate ramps to it: the ZOH run does twice the early work of a
    linear ramp at first order, so its displacement is larger; with equal loads both are the same run."""
    t = 0.2e-3
    disc, end = _cantilever(0.5e-3, t)
    dyn = ShellDynamics(disc, MAT0.density)
    u, w, v, ep = _zeros(disc)
    f = np.zeros((disc.n, 3))
    f[end, 2] = 1e-3
    span = 50 * dyn.dt
    uz = dyn.advance(u, w, v, ep, np.zeros_like(f), f, span, hold="zoh")[0]
    ui = dyn.advance(u, w, v, ep, np.zeros_like(f), f, span, hold="interpolate")[0]
    assert uz[end, 2].mean() > 2 * ui[end, 2].mean() > 0  # ∝ t² (held) vs t³/(3 T) (ramp) from rest: 3× at t = T
    same_z = dyn.advance(u, w, v, ep, f, f, span, hold="zoh")[0]
    same_i = dyn.advance(u, w, v, ep, f, f, span, hold="interpolate")[0]
    assert np.array_equal(same_z, same_i)


def test_bad_inputs_are_rejected_with_their_names():
    disc, _ = _cantilever(0.5e-3, 0.2e-3)
    with pytest.raises(ModelInputError, match="density"):
        ShellDynamics(disc, -1.0)
    with pytest.raises(ModelInputError, match="rotary_scale"):
        ShellDynamics(disc, 8890.0, rotary_scale=0.5)
    with pytest.raises(ModelInputError, match="rotary_scale"):
        ShellDynamics(disc, 8890.0, rotary_scale="big")
    with pytest.raises(ModelInputError, match="damping"):
        ShellDynamics(disc, 8890.0, damping=-1.0)
    with pytest.raises(ModelInputError, match="cfl"):
        ShellDynamics(disc, 8890.0, cfl=1.5)
    dyn = ShellDynamics(disc, 8890.0)
    u, w, v, ep = _zeros(disc)
    f = np.zeros((disc.n, 3))
    with pytest.raises(ModelInputError, match="t_span"):
        dyn.advance(u, w, v, ep, f, f, 0.0)
    with pytest.raises(ModelInputError, match="hold"):
        dyn.advance(u, w, v, ep, f, f, 1e-6, hold="linear")
    with pytest.raises(ModelInputError, match="f_ext_new"):
        dyn.advance(u, w, v, ep, f, np.zeros((disc.n, 2)), 1e-6)
    with pytest.raises(ModelInputError, match="v must have shape"):
        dyn.advance(u, w, np.zeros((disc.n, 3)), ep, f, f, 1e-6)
    bad = f.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ModelInputError, match="f_ext_old"):
        dyn.advance(u, w, v, ep, bad, f, 1e-6)


# ------------------------------------------------------------------------------------------------- slow tests
def _rayleigh_shape_ratio(beta=BETA1, n=20001):
    """∫ φ′² dx / ∫ φ² dx · L² of the first clamped–free Euler–Bernoulli mode (numerical quadrature)."""
    x = np.linspace(0.0, 1.0, n)
    sig = (np.cosh(beta) + np.cos(beta)) / (np.sinh(beta) + np.sin(beta))
    phi = np.cosh(beta * x) - np.cos(beta * x) - sig * (np.sinh(beta * x) - np.sin(beta * x))
    dphi = beta * (np.sinh(beta * x) + np.sin(beta * x) - sig * (np.cosh(beta * x) - np.cos(beta * x)))
    return np.trapezoid(dphi**2, x) / np.trapezoid(phi**2, x)


@pytest.mark.slow
@pytest.mark.ci
def test_first_flexural_frequency_of_a_cantilever_strip():
    """Clamped–free strip L = 9 mm, b = 2 mm, t = 0.45 mm (L/t = 20: Timoshenko shear and rotary corrections
    −0.1 %), dx = 0.25 mm (36 × 8 particles), released from a static tip deflection of 1e-3 t.

    - The dynamic run's frequency (zero crossings over 2 periods) equals the discrete eigenfrequency of the same
      K and M to 0.3 % (velocity Verlet's period error (ωΔt)²/24 ≈ 1e-7; the released shape holds 2.5 % of
      mode 2, which moves the zero crossings by < 0.2 %; measured −0.16 %: 3880.0 vs 3886.3 Hz).
    - Both are within 5 % of f₁ = (1.8751²/2π) √(D/(ρ t))/L² = 4060.6 Hz (measured −4.3 %: the shell's first-order
      stiffness error at L/dx = 36, cf. test_shell_physics' static cantilever; −2.5 % at dx = 0.125 mm).
    - Rotary scaling: at the 'auto' s = 1.9 the eigenfrequency moves by < 0.1 % from s = 1 (measured −0.04 %),
      and at s = 50 by the Rayleigh estimate Δf/f = −½ (s − 1) (t²/12) ∫φ′²/∫φ² within 15 % (measured −2.20 % vs
      −2.37 %: the shell's mode is not exactly the Euler–Bernoulli shape). The first mode's kinetic energy is
      almost all translational, its rotary share being s (k t)²/12 ≈ 1e-3 at s = 1.9.
    """
    t = 0.45e-3
    disc, end = _cantilever(0.25e-3, t)
    f_th = _f1_theory(t)
    dyn = ShellDynamics(disc, MAT0.density)
    f_eig = _eigen(disc, dyn, "lowest") / (2 * np.pi)
    u, w = _released(disc, end, t)
    times, tips, stats = _run_free(dyn, u, w, periods=2.1, samples_per_period=40, f1=f_th)
    f_dyn = _frequency_from_crossings(times, tips)
    assert f_dyn == pytest.approx(f_eig, rel=3e-3)
    assert f_dyn == pytest.approx(f_th, rel=0.05)
    f_s1 = _eigen(disc, ShellDynamics(disc, MAT0.density, rotary_scale=1.0), "lowest") / (2 * np.pi)
    assert abs(f_eig / f_s1 - 1) < 1e-3
    s = 50.0
    f_s50 = _eigen(disc, ShellDynamics(disc, MAT0.density, rotary_scale=s), "lowest") / (2 * np.pi)
    rayleigh = -0.5 * (s - 1) * t**2 / 12 * _rayleigh_shape_ratio() / SPAN**2
    assert f_s50 / f_s1 - 1 == pytest.approx(rayleigh, rel=0.15)
    energy = np.array([st.kinetic_energy + st.strain_energy for st in stats])
    assert np.ptp(energy) < 0.01 * energy[0]  # (b) in passing: the undamped run's energy, checked below too


@pytest.mark.slow
def test_frequency_converges_with_resolution():
    """Discrete eigenfrequencies of the same strip at dx = 0.5, 0.25, 0.125 mm approach f₁ (measured −7.4 %,
    −4.3 %, −2.5 %) with a fitted order ≈ 0.8 (first order, the clamp line's O(dx) position, cf. the static
    cantilever; ±0.3 on three points)."""
    t = 0.45e-3
    dxs = np.array([0.5e-3, 0.25e-3, 0.125e-3])
    err = []
    for dx in dxs:
        disc, _ = _cantilever(dx, t)
        err.append(_eigen(disc, ShellDynamics(disc, MAT0.density), "lowest") / (2 * np.pi) / _f1_theory(t) - 1)
    err = np.array(err)
    assert np.all(err < 0) and abs(err[-1]) < 0.03
    order = np.polyfit(np.log(dxs), np.log(-err), 1)[0]
    assert 0.5 < order < 1.3, (err, order)


@pytest.mark.slow
@pytest.mark.ci
def test_undamped_elastic_run_conserves_energy_over_periods():
    """(b) Three periods of free vibration of the released cantilever (dx = 0.5 mm, t = 0.2 mm, 80 particles,
    8 500 steps): kinetic + strain energy stays within 1 % of the start (issue 5's bound; symplectic Verlet has
    no drift, its oscillation is O((ω Δt)²) ≈ 1e-5 for the first mode; measured 7e-7), and the energy error of
    every span is below 1e-5 (measured 5e-7)."""
    t = 0.2e-3
    disc, end = _cantilever(0.5e-3, t)
    u, w = _released(disc, end, t)
    f_th = _f1_theory(t)
    dyn = ShellDynamics(disc, MAT0.density)
    _, tips, stats = _run_free(dyn, u, w, periods=3, samples_per_period=20, f1=f_th)
    energy = np.array([st.kinetic_energy + st.strain_energy for st in stats])
    e0 = stats[0].kinetic_energy_start + stats[0].strain_energy_start
    assert np.abs(energy - e0).max() < 0.01 * e0
    assert max(abs(st.energy_error) for st in stats) < 1e-5 * e0
    assert tips.min() < -0.9 * tips.max()  # it swings through: an undamped oscillation of full amplitude


def _clamped_tape():
    """A short clamped–clamped tape under ShellModel (9 × 2 mm, t = 0.2 mm, clips 2 mm, dx = 0.5 mm, 4 × 18 cells)."""
    geometry = TapeGeometry(length=9e-3, width=2e-3, thickness=0.2e-3, clip_length=2e-3)
    grid = CouplingGrid(nw=4, nl=18, length=geometry.length, width=geometry.width)
    model = ShellModel(grid, geometry=geometry, config=ShellConfig(dx=0.5e-3, plasticity=False))
    i, _ = grid.cell_ij(np.arange(grid.n_cells))
    forces = np.zeros((grid.n_cells, 3))
    q = 2e3  # N/m edge line load: θ ≈ 0.03 rad at mid-span, deflection ≈ t/5 — mildly nonlinear
    forces[i == 0, 2] = -q * grid.hx
    forces[i == grid.nw - 1, 2] = q * grid.hx
    forces[:, 2] += 0.2 * q * grid.hx  # plus a uniform out-of-plane load: bending as well as twist
    return model, forces


@pytest.mark.slow
@pytest.mark.ci
def test_slow_ramp_with_damping_reaches_the_static_equilibrium():
    """(c) The dynamic solver with a load ramp over 5 periods T₁ of the tape's first mode, mass-proportional
    damping c = ω₁ (ζ = ½ on mode 1; every underdamped mode then decays as e^(−ct/2)) and a hold of 5 T₁ ends at
    the static solution of ShellModel (Newton) on the same tape: the ramp's quasi-static lag 2ζ/(ω₁ T_ramp) ≈ 3 %
    decays by e^(−5π) ≈ 1.5e-7 over the hold (to ≈ 5e-9), so θ per cell and the cell deflections agree to 1e-6
    relative to their maxima (Newton stops at a residual of 1e-8; measured 7e-10 and 4e-9); the kinetic energy at
    the end is below 1e-8 of the strain energy (measured 3e-17)."""
    model, forces = _clamped_tape()
    model.step(0.0, 1.0, forces)
    theta_s = model.theta()
    defl_s = model.cell_displacements()[:, 2]
    disc = model.disc
    g = model.geometry
    # clamped–clamped plate strip: f₁ = (4.730²/2π) √(D/(ρ t))/L², D = E t³/(12(1 − ν²))
    mat = model.material
    d_plate = mat.youngs_modulus * g.thickness**3 / (12 * (1 - mat.poisson_ratio**2))
    omega1 = 4.730**2 * np.sqrt(d_plate / (mat.density * g.thickness)) / g.free_span**2
    period = 2 * np.pi / omega1
    dyn = ShellDynamics(disc, mat.density, damping=omega1)
    f_part = model.angles.cells.spread(forces)
    u, w, v, ep = _zeros(disc)
    u, w, v, ep, _, st_ramp = dyn.advance(u, w, v, ep, np.zeros_like(f_part), f_part, 5 * period)
    u, w, v, ep, _, st_hold = dyn.advance(u, w, v, ep, f_part, f_part, 5 * period, hold="zoh")
    theta_d = model.angles.theta(u, w)
    defl_d = model.angles.cells.centroids(u)[:, 2]
    assert np.abs(theta_s).max() > 1e-3
    assert np.abs(theta_d - theta_s).max() < 1e-6 * np.abs(theta_s).max()
    assert np.abs(defl_d - defl_s).max() < 1e-6 * np.abs(defl_s).max()
    assert st_hold.kinetic_energy < 1e-8 * st_hold.strain_energy
    # energy balance of the whole history: W = U + D_c (+ T) to the integrator's error (measured 2e-7)
    work = st_ramp.external_work + st_hold.external_work
    lost = st_ramp.damping_dissipation + st_hold.damping_dissipation
    assert st_hold.strain_energy + st_hold.kinetic_energy + lost == pytest.approx(work, rel=1e-3)


@pytest.mark.slow
def test_plastic_dynamic_run_commits_and_balances_energy():
    """A ramped edge load well into the plastic range (σ_y lowered to 200 MPa; 36 % of the points yield, ε̄_p up to
    0.4 %): the plastic state is committed per step (ε̄_p > 0 at the end, ep returned), and W = T + U + D_c + D_p
    holds to 1e-5 of W — the backward-Euler return mapping dissipates σ_y Δε̄_p per step, which the balance counts
    (D_p is 55 % of W here, so a missed or doubled commit would show at that size; measured 4e-8)."""
    geometry = TapeGeometry(length=9e-3, width=2e-3, thickness=0.2e-3, clip_length=2e-3)
    grid = CouplingGrid(nw=4, nl=18, length=geometry.length, width=geometry.width)
    mat = TapeMaterial(yield_stress=200e6)
    model = ShellModel(grid, geometry=geometry, material=mat, config=ShellConfig(dx=0.5e-3, plasticity=True))
    _, forces = _clamped_tape()
    disc = model.disc
    d_plate = mat.youngs_modulus * geometry.thickness**3 / (12 * (1 - mat.poisson_ratio**2))
    omega1 = 4.730**2 * np.sqrt(d_plate / (mat.density * geometry.thickness)) / geometry.free_span**2
    dyn = ShellDynamics(disc, mat.density, damping=omega1)
    f_part = model.angles.cells.spread(forces)
    u, w, v, ep = _zeros(disc)
    u, w, v, ep, depbar, st = dyn.advance(u, w, v, ep, np.zeros_like(f_part), f_part, 10 * 2 * np.pi / omega1)
    assert depbar.max() > 0 and np.abs(ep).max() > 0 and st.plastic_dissipation > 0
    total = st.kinetic_energy + st.strain_energy + st.damping_dissipation + st.plastic_dissipation
    assert st.plastic_dissipation > 0.1 * st.external_work
    assert total == pytest.approx(st.external_work, rel=1e-5)


@pytest.mark.slow
def test_dynamic_with_the_torsional_spring_reaches_the_static_equilibrium():
    """As the quasi-static test above, with ShellModel's linearised magnetic spring ½ Σ kmag (θ − θ_ref)² passed
    as ``extra`` (the hook the FMU's `dynamic` mode uses): the damped dynamic end state is the Newton solution of
    ``step(..., kmag=...)`` to 1e-6 of θ (same error budget), and the spring at least halves the twist (kmag
    0.1 N·m/rad per 0.5 mm cell, 200 N·m/(rad·m), against the tape's G J (π/L)² ≈ 140 N·m/(rad·m))."""
    model, forces = _clamped_tape()
    model.step(0.0, 1.0, forces)
    theta_free = model.theta()
    model, _ = _clamped_tape()
    kmag = np.full(model.grid.n_cells, 0.1)
    model.step(0.0, 1.0, forces, kmag=kmag, theta_ref=np.zeros(model.grid.n_cells))
    theta_s = model.theta()
    assert np.abs(theta_s).max() < 0.5 * np.abs(theta_free).max()
    mat, g, disc = model.material, model.geometry, model.disc
    d_plate = mat.youngs_modulus * g.thickness**3 / (12 * (1 - mat.poisson_ratio**2))
    omega1 = 4.730**2 * np.sqrt(d_plate / (mat.density * g.thickness)) / g.free_span**2
    period = 2 * np.pi / omega1
    dyn = ShellDynamics(disc, mat.density, damping=omega1)
    f_part = model.angles.cells.spread(forces)
    spring = model._spring(kmag, np.zeros(model.grid.n_cells))
    u, w, v, ep = _zeros(disc)
    u, w, v, ep, _, _ = dyn.advance(u, w, v, ep, np.zeros_like(f_part), f_part, 5 * period, extra=spring)
    u, w, v, ep, _, st = dyn.advance(u, w, v, ep, f_part, f_part, 5 * period, hold="zoh", extra=spring)
    theta_d = model.angles.theta(u, w)
    assert np.abs(theta_d - theta_s).max() < 1e-6 * np.abs(theta_s).max()
