"""Explicit time integration of the SPH shell (`dynamic` solver, docs/theory/sph.md §4.4, §5.5).

Equations of motion of the mid-surface particles of :mod:`..shell.discretisation` (6 DOFs each: position x_a and
director d_a):

    m_a ẍ_a = f_ext,a − ∂Π/∂x_a − c m_a ẋ_a,      J_a d̈_a = g_ext,a − ∂Π/∂d_a − c J_a ḋ_a,

with the through-thickness integral of the kinetic energy of the Uflyand–Mindlin kinematics x(ζ) = x + ζ d
(ζ ∈ [−t/2, t/2]; the cross term vanishes by symmetry):

    T = Σ_a ½ ρ t A_a |ẋ_a|² + ½ s ρ (t³/12) A_a |ḋ_a|²,   so  m_a = ρ t A_a,  J_a = s ρ t³ A_a / 12.

Rotary-inertia scaling s ≥ 1 (as explicit shell codes do, e.g. LS-DYNA's scaled rotary inertia;
docs/theory/sph.md §4.4). Without it the director modes set the step: the director stretch (modulus E) and the
transverse shear (κ_s G) against the rotary inertia give ω_d² ≈ 12 E/(ρ t² s), far above the membrane modes when t < h
(measured on the shell's tangent: ω_d = √(12 E/(ρ t²)) × 1.006 at s = 1). Scaling J by s lowers those modes by
√s and leaves the physics of interest alone: the kinetic energy of a bending wave of wavenumber k is almost all
translational, the rotary part being the fraction s (k t)²/12 of it, so the Rayleigh beam result
ω² = ω_EB² / (1 + s (k t)²/12) shifts the first cantilever mode by ≈ −s (k₁ t)²/24 (k₁ L = 1.875): −0.1 % for
L/t = 45 and s = 18 (verified in the tests from the discrete eigenfrequencies). Only the thickness-shear and
director-stretch modes (periods ~t/c, far above every frequency of the coupled problem) are slowed.

CFL estimate. Velocity Verlet is stable for ω_max Δt ≤ 2. Two bounds, from the plane-stress P-wave speed
c_P = √(E/(ρ(1 − ν²))) and the scaled inertia:

    ω_m = 2 c_P / h                          (membrane and bending of the mid-surface; the shell's tangent gives
                                              1.63–1.66 c_P/h at h = 0.98 dx, so the factor 2 has ~20 % margin),
    ω_d = √((12 E/(ρ t²) + ω_m²) / s)         (director modes; ≥ the measured value by 2.5 % at s = 1),

    Δt_est = 2 / max(ω_m, ω_d),   Δt = cfl · Δt_est   (cfl = 0.8 by default).

``rotary_scale="auto"`` takes s = 1 + 12 E/(ρ t² ω_m²) = 1 + 3 (1 − ν²) h²/t², which makes ω_d = ω_m: the
step is then the membrane one, h/c_P (at the tape's t = 50 µm and dx = 250 µm: s ≈ 66, Δt 8× larger).

Damping (optional): mass-proportional, c [1/s] on every DOF (Rayleigh damping C = c M; critical for a mode of
angular frequency ω at c = 2ω). Integrator: the kick–drift–kick velocity Verlet loop of :mod:`.dynamic`
(:func:`.dynamic.velocity_verlet`, on this module's :class:`ShellSteps`), the damping split between the half-kicks
(numba kernels :func:`_kick_drift` and :func:`_commit_kick`) so that the scheme is the classical damped central
difference
v_{n+½} = [(1 − cΔt/2) v_{n−½} + Δt M⁻¹ f_n] / (1 + cΔt/2); symplectic (energy error bounded, no drift) at c = 0.

Plasticity: every step evaluates the forces at the new configuration from the committed plastic state (the
return mapping of :mod:`..shell.discretisation` with ep_old = the last committed state) and commits the new state
at once (explicit dynamics takes every step as accepted). Clamped particles (``disc.fixed``) keep their position,
director and zero velocity.

Load history over a span [t₀, t₀ + T]: ``hold="interpolate"`` ramps f_ext linearly from ``f_ext_old`` to
``f_ext_new``; ``hold="zoh"`` holds ``f_ext_new`` (FMI zero-order hold, docs/design.md §3.3). Energies per span: kinetic
T, stored strain energy U (elastic with hourglass terms), external work W (trapezoidal rule per step), damping
and plastic dissipation; ``stats.energy_error`` = (T + U + D_c + D_p)_end − (T + U)_start − W. An optional
conservative ``extra`` term (the torsional spring of :class:`..shell.model.ShellModel`) is added to the forces and to U.

Verified (tests/models/sph/test_shell_dynamic.py; figures in BENCHMARKS.md, "Tape shell"): the step estimate
against the exact 2/ω_max of (K, M); the first cantilever frequency against the discrete eigenfrequency (−0.16 %)
and Euler–Bernoulli (−4.3 % at L/dx = 36, first-order convergence); energy conservation (7e-7 over 3 periods);
the damped slow ramp against the Newton solution of :class:`..shell.model.ShellModel` (θ to 7e-10); the plastic energy
balance (4e-8 with 55 % of the work dissipated).

References
----------
[Belytschko2000] T. Belytschko, W. K. Liu, B. Moran, *Nonlinear Finite Elements for Continua and Structures*
    (Wiley 2000) §6.2 (central difference, its stability limit and damping) and §9.5 (rotary-inertia scaling of
    explicit shells).
[Rayleigh1877] Lord Rayleigh, *The Theory of Sound* §186 (rotary inertia of a vibrating bar).

>>> round(auto_rotary_scale(0.319, 245e-6, 50e-6), 1)
65.7
"""

from __future__ import annotations

import dataclasses
import math
import time

import numba
import numpy as np
from numba import njit

from ...common.errors import ConvergenceError, ModelInputError
from ..shell.discretisation import M_E, M_NU, M_SY, M_T, shell_forces
from .dynamic import velocity_verlet
from .problem import Forces, shell_masses

HOLDS = ("interpolate", "zoh")
_OK = 0


def auto_rotary_scale(poisson_ratio: float, h: float, thickness: float) -> float:
    """s = 1 + 3 (1 − ν²) h²/t² [-]: the rotary-inertia scale at which the director modes no longer set the step.

    poisson_ratio : ν [-]; h : smoothing length [m]; thickness : t [m].
    """
    return 1.0 + 3.0 * (1.0 - poisson_ratio**2) * (h / thickness) ** 2


@dataclasses.dataclass
class DynamicStats:
    """What one :meth:`ShellDynamics.advance` did. Energies in J, times in s."""

    steps: int = 0
    dt: float = 0.0  # the step used [s] (t_span / steps)
    kinetic_energy: float = 0.0  # at the end of the span
    strain_energy: float = 0.0  # stored (elastic + hourglass) at the end of the span
    strain_energy_start: float = 0.0
    kinetic_energy_start: float = 0.0
    external_work: float = 0.0  # over the span (trapezoidal per step)
    damping_dissipation: float = 0.0
    plastic_dissipation: float = 0.0
    wall_time: float = 0.0
    sig: np.ndarray = None  # (n, ng, 6) 2nd Piola–Kirchhoff point stresses at the end [Pa]

    @property
    def energy_error(self) -> float:
        """(T + U + D_c + D_p)_end − (T + U)_start − W [J]; O(Δt²) and bounded for the undamped scheme."""
        end = self.kinetic_energy + self.strain_energy + self.damping_dissipation + self.plastic_dissipation
        return end - self.kinetic_energy_start - self.strain_energy_start - self.external_work


@njit(cache=True)
def _kick_drift(v, u, w, free, inv_m, mass, f_a, f_b, r, dt, damping):
    """First half-kick (with the explicit half of the damping) and drift on the free particles.

    v ← (1 − cΔt/2) v + (Δt/2) M⁻¹ (f_a − r); (u, w) ← (u, w) + Δt v. Returns (external work of the step by the
    trapezoidal rule with the loads f_a, f_b at its ends [J], damping dissipation c Σ m v² Δt [J]).
    """
    half = 0.5 * dt
    pre = 1.0 - damping * half
    work = 0.0
    damp = 0.0
    for a in free:
        for i in range(6):
            v[a, i] = pre * v[a, i] + half * inv_m[a, i] * (f_a[a, i] - r[a, i])
            damp += damping * mass[a, i] * v[a, i] * v[a, i] * dt
        for i in range(3):
            du = dt * v[a, i]
            dw = dt * v[a, 3 + i]
            u[a, i] += du
            w[a, i] += dw
            work += 0.5 * ((f_a[a, i] + f_b[a, i]) * du + (f_a[a, 3 + i] + f_b[a, 3 + i]) * dw)
    return work, damp


@njit(cache=True)
def _commit_kick(v, free, active, inv_m, f_b, r, dt, damping, ep, ep_new, epbar_inc, dep, vol_w):
    """Commit the plastic state of the step (ep ← ep_new, ε̄_p += Δε̄_p) and the second half-kick,
    v ← (v + (Δt/2) M⁻¹ (f_b − r)) / (1 + cΔt/2). Returns Σ Δε̄_p V [m³]."""
    acc = 0.0
    for a in active:
        for g in range(ep.shape[1]):
            for k in range(3):
                ep[a, g, k] = ep_new[a, g, k]
            epbar_inc[a, g] += dep[a, g]
            acc += dep[a, g] * vol_w[a, g]
    half = 0.5 * dt
    post = 1.0 / (1.0 + damping * half)
    for a in free:
        for i in range(6):
            v[a, i] = (v[a, i] + half * inv_m[a, i] * (f_b[a, i] - r[a, i])) * post
    return acc


class ShellDynamics:
    """Explicit dynamics of a :class:`..shell.discretisation.ShellDiscretisation` (module docstring).

    Parameters
    ----------
    disc : ShellDiscretisation — the shell (its thickness, material vector, areas, clamps)
    density : float — ρ [kg/m³]
    rotary_scale : float ≥ 1 or "auto" — s, the factor on the rotary inertia ρ t³ A/12 [-]
    damping : float — mass-proportional damping coefficient c [1/s] (0: undamped, energy-conserving)
    cfl : float in (0, 1] — safety factor on the step estimate Δt_est [-]
    threads : int or None — numba threads of the force kernel during :meth:`advance` (None: 1 below
        ``SERIAL_BELOW`` particles, else numba's setting). The parallel kernel synchronises twice per call (its two
        phases, :func:`..shell.discretisation.stencil_chunks`); on small shells that costs more than it gains: per
        step, 2 threads against 1 were 0.77× as fast at 288 particles and 1.3–1.4× faster at 720–2 880
        (BENCHMARKS.md, "Dynamic solver")
    """

    SERIAL_BELOW = 500

    def __init__(self, disc, density: float, rotary_scale="auto", damping: float = 0.0, cfl: float = 0.8,
                 threads=None):  # fmt: skip
        if not (np.isfinite(density) and density > 0):
            raise ModelInputError(f"density = {density!r} kg/m³: expected a positive value")
        if not (np.isfinite(damping) and damping >= 0):
            raise ModelInputError(f"damping = {damping!r} 1/s: expected a finite value ≥ 0")
        if not (np.isfinite(cfl) and 0 < cfl <= 1):
            raise ModelInputError(f"cfl = {cfl!r}: expected a safety factor in (0, 1]")
        mat = disc.mat
        t, young, nu = mat[M_T], mat[M_E], mat[M_NU]
        if isinstance(rotary_scale, str):
            if rotary_scale != "auto":
                raise ModelInputError(f"rotary_scale = {rotary_scale!r}: expected 'auto' or a number ≥ 1")
            rotary_scale = auto_rotary_scale(nu, disc.h, t)
        if not (np.isfinite(rotary_scale) and 1.0 <= rotary_scale <= 1e6):
            raise ModelInputError(f"rotary_scale = {rotary_scale!r}: expected a factor in [1, 1e6]")
        if threads is not None and (int(threads) != threads or threads < 1):
            raise ModelInputError(f"threads = {threads!r}: expected a positive integer or None")
        self.threads = threads if threads is not None else (1 if disc.n < self.SERIAL_BELOW else None)
        self.disc = disc
        self.density = float(density)
        self.rotary_scale = float(rotary_scale)
        self.damping = float(damping)
        self.cfl = float(cfl)
        area = disc.area
        self.mass = shell_masses(disc, self.density, self.rotary_scale)  # (n, 6) [kg, kg·m²]
        self.inv_mass = 1.0 / self.mass
        self.free = np.ascontiguousarray(np.flatnonzero(~disc.fixed).astype(np.int64))
        self._vol_w = np.ascontiguousarray(area[:, None] * 0.5 * t * disc.wq[None, :])
        self.wave_speed = math.sqrt(young / (self.density * (1.0 - nu * nu)))
        self.omega_membrane = 2.0 * self.wave_speed / disc.h
        self.omega_director = math.sqrt((12.0 * young / (self.density * t * t) + self.omega_membrane**2) / rotary_scale)

    @property
    def critical_dt(self) -> float:
        """Δt_est = 2 / max(ω_m, ω_d) [s] (module docstring)."""
        return 2.0 / max(self.omega_membrane, self.omega_director)

    @property
    def dt(self) -> float:
        """The step bound cfl · Δt_est [s]; a span is cut into ⌈T/Δt⌉ equal steps."""
        return self.cfl * self.critical_dt

    def kinetic_energy(self, v) -> float:
        """T = ½ Σ m v² [J] of velocities v (n, 6) [m/s, 1/s]."""
        return float(0.5 * np.sum(self.mass * np.asarray(v) ** 2))

    def _loads(self, f, name):
        f = np.asarray(f, dtype=float)
        n = self.disc.n
        if f.shape not in ((n, 3), (n, 6)):
            raise ModelInputError(f"{name} must have shape ({n}, 3) [N] or ({n}, 6) [N, N·m], got {f.shape}")
        if not np.all(np.isfinite(f)):
            raise ModelInputError(f"{name} contains {int((~np.isfinite(f)).sum())} non-finite value(s)")
        out = np.zeros((n, 6))
        out[:, : f.shape[1]] = f
        return out

    def _state(self, u, w, v, ep):
        n, ng = self.disc.n, self.disc.n_points
        shapes = {"u": (u, (n, 3)), "w": (w, (n, 3)), "v": (v, (n, 6)), "ep": (ep, (n, ng, 3))}
        out = {}
        for key, (arr, shape) in shapes.items():
            arr = np.array(arr, dtype=float)
            if arr.shape != shape:
                raise ModelInputError(f"{key} must have shape {shape}, got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise ModelInputError(f"{key} contains non-finite values")
            out[key] = arr
        out["v"][self.disc.fixed] = 0.0
        return out["u"], out["w"], out["v"], out["ep"]

    def advance(self, u, w, v, ep, f_ext_old, f_ext_new, t_span, hold="interpolate", t=None, extra=None):
        """Integrate over a span of t_span [s]; returns (u, w, v, ep, depbar, stats) — new arrays, inputs untouched.

        u, w : (n, 3) displacements x − X [m] and director changes d − ẑ [-]
        v : (n, 6) velocities (ẋ [m/s], ḋ [1/s])
        ep : (n, ng, 3) committed plastic strain [-]
        f_ext_old, f_ext_new : (n, 3) forces [N] (or (n, 6) with director moments [N·m]) at the span's start and end
        hold : "interpolate" (linear ramp) or "zoh" (f_ext_new over the whole span)
        t : start time [s], only for error messages
        extra : optional conservative term, called as ``extra(u, w, False) -> (r (n, 6) [N, N·m], _, energy [J])``
            every step (the signature of the torsional spring of :class:`..shell.model.ShellModel`); r is added to the
            internal forces and its energy to U
        depbar : (n, ng) equivalent plastic strain accumulated over the span [-]; stats : :class:`DynamicStats`.
        Raises ModelInputError on bad inputs, ConvergenceError if the return mapping fails (a step far too large).
        """
        if hold not in HOLDS:
            raise ModelInputError(f"hold = {hold!r}: expected one of {HOLDS}")
        if not (np.isfinite(t_span) and t_span > 0):
            raise ModelInputError(f"t_span = {t_span!r} s: expected a positive span")
        u, w, v, ep = self._state(u, w, v, ep)
        f_old = self._loads(f_ext_old, "f_ext_old")
        f_new = self._loads(f_ext_new, "f_ext_new")
        saved_threads = numba.get_num_threads()
        if self.threads is not None:
            numba.set_num_threads(min(int(self.threads), numba.config.NUMBA_NUM_THREADS))
        try:
            return self._advance(u, w, v, ep, f_old, f_new, t_span, hold, t, extra)
        finally:
            numba.set_num_threads(saved_threads)

    def _advance(self, u, w, v, ep, f_old, f_new, t_span, hold, t, extra):
        t0 = time.perf_counter()
        nsteps = max(1, int(math.ceil(t_span / self.dt * (1.0 - 1e-12))))
        dt = t_span / nsteps
        steps = ShellSteps(self, u, w, v, ep, f_old, f_new, nsteps, dt, hold, t, t_span, extra)
        velocity_verlet(steps, nsteps, dt)
        if not (np.all(np.isfinite(u)) and np.all(np.isfinite(v))):
            raise ConvergenceError(f"shell dynamics diverged (Δt = {dt:.3e} s): lower cfl", t, t_span)
        stats = steps.stats
        stats.external_work, stats.damping_dissipation = steps.work, steps.damp
        stats.plastic_dissipation = steps.plastic
        stats.strain_energy = steps.stored
        stats.kinetic_energy = self.kinetic_energy(v)
        stats.sig = steps.pts[0]
        stats.wall_time = time.perf_counter() - t0
        return u, w, v, ep, steps.epbar_inc, stats


class ShellSteps:
    """:class:`.problem.VerletSteps` of a :class:`ShellDynamics` over one span, on the arrays u, w, v, ep (changed in
    place): the loads f_a, f_b at the ends of step n (ramped from ``f_old`` to ``f_new``, or ``f_new`` held), the
    damped half-kicks and the drift in :func:`_kick_drift`, the commit and second half-kick in :func:`_commit_kick`;
    it accumulates the external work, the damping and plastic dissipation and the stored energy [J]."""

    def __init__(self, dyn, u, w, v, ep, f_old, f_new, nsteps, dt, hold, t, t_span, extra):
        disc = dyn.disc
        self.dyn, self.disc, self.u, self.w, self.v, self.ep, self.extra = dyn, disc, u, w, v, ep, extra
        self.nsteps, self.dt, self.t, self.t_span = nsteps, dt, t, t_span
        self.r = np.empty((disc.n, 6))
        self.pts = disc.new_point_arrays()
        self._point_arrays = tuple(self.pts)
        self.interpolate = hold == "interpolate"
        self.f_old, self.f_new = f_old, f_new
        self.f_a = f_old.copy() if self.interpolate else f_new
        self.f_b = np.empty_like(f_new)
        self.df = f_new - f_old
        self.sy = disc.mat[M_SY]
        self.epbar_inc = np.zeros((disc.n, disc.n_points))
        self.stats = DynamicStats(steps=nsteps, dt=dt)
        self.work = self.damp = self.plastic = 0.0

    def _forces(self):
        """Internal forces into ``r`` (with the added term), the incremental potential [J] and the status."""
        energy, status = shell_forces(self.disc.kernel_stencil, self.u, self.w, self.ep, self.r, self._point_arrays)
        if self.extra is not None:
            r_extra, _, e_extra = self.extra(self.u, self.w, False)
            self.r[:] += r_extra
            energy += e_extra
        return Forces(None, status, energy, None)

    def start(self) -> Forces:
        ev = self._forces()
        if ev.status == _OK:
            stats = self.stats
            stats.strain_energy_start = ev.energy - self.sy * float(np.sum(self.pts.dep * self.dyn._vol_w))
            stats.kinetic_energy_start = self.dyn.kinetic_energy(self.v)
            self.stored = stats.strain_energy_start
        return ev

    def kick_drift(self, ev, n, t) -> None:
        if self.interpolate:
            np.multiply(self.df, n / self.nsteps, out=self.f_b)
            self.f_b += self.f_old
        else:
            self.f_b = self.f_new
        dyn = self.dyn
        dwork, ddamp = _kick_drift(self.v, self.u, self.w, dyn.free, dyn.inv_mass, dyn.mass, self.f_a, self.f_b, self.r,
                                   self.dt, dyn.damping)  # fmt: skip
        self.work += dwork
        self.damp += ddamp

    def forces(self, n, t) -> Forces:
        return self._forces()

    def commit_kick(self, ev, n, t) -> None:
        dyn, pts = self.dyn, self.pts
        vol_dep = _commit_kick(self.v, dyn.free, self.disc.active, dyn.inv_mass, self.f_b, self.r, self.dt,
                               dyn.damping, self.ep, pts.ep_new, self.epbar_inc, pts.dep, dyn._vol_w)  # fmt: skip
        self.plastic += self.sy * vol_dep
        self.stored = ev.energy - self.sy * vol_dep
        if self.interpolate:
            self.f_a, self.f_b = self.f_b, self.f_a

    def failure(self, n) -> ConvergenceError:
        if n == 0:
            return ConvergenceError(
                "shell dynamics: the start state is not returnable (plastic map failed)", self.t, self.t_span
            )
        return ConvergenceError(
            f"shell dynamics: plastic return mapping failed at step {n} of {self.nsteps} (Δt = {self.dt:.3e} s); "
            "the state is far outside the elastic range of one step — lower cfl",
            self.t,
            self.t_span,
        )
