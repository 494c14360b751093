"""Kinetic-damping dynamic relaxation to static equilibrium [Cundall1976; Barnes1999] (docs/theory/sph.md §5.4).

One loop, :func:`kinetic_damping`, for every discretisation (a :class:`.problem.MechanicalProblem`). Undamped
leapfrog in pseudo-time on masses M,

    v ← v + Δt M⁻¹ f(q),    q ← q + Δt v,    f = f_ext − ∂Π/∂q (= −R) on the free DOFs,

the plastic state held at its committed value; whenever the kinetic energy ½ vᵀM v falls (a peak has passed) every
velocity is zeroed and the state moved back by ½Δt v, close to the kinetic-energy peak. No damping parameter;
robust with plasticity. The parts that differ between the discretisations are small strategy objects:

- the masses and the step (:class:`LumpedMasses`: the body's lumped masses, Δt = cfl · h/c_P, the continuum;
  :class:`GershgorinMasses`: fictitious masses m_i = ½ Σ_j |K_ij| from the tangent at the start, Δt = 1, the
  shell);
- where a peak puts the state (:class:`StepBackAfterDrift`: the full drift, then back by ½Δt v; :class:`StepBack`:
  back by ½Δt v in place of the drift);
- when it has converged (:class:`ResidualAndKineticEnergy`: ‖R‖ ≤ rtol · max(‖λ f_ext‖, ‖reactions‖) and
  KE ≤ ke_tol · (elastic + hourglass energy), checked every few steps, the continuum; :class:`Residual`:
  ‖R‖ ≤ rtol · max(‖f_ext‖, ‖f_int‖) + 1e-300 at every step, the shell). The norm is the problem's
  (:meth:`.problem.MechanicalProblem.norm`: the shell's divides the director rows by the thickness).

:func:`relax` (the continuum, :class:`RelaxSolver` behind the ``solve(load_factor)`` interface) commits the plastic
state once, at convergence (the trial is always evaluated from the committed state, so the result is one plastic
step, as in ``static``); :func:`.shell_relax.kinetic_relaxation` returns the shell's point state for its model to
commit.

References
----------
[Cundall1976] P. A. Cundall, "Explicit finite-difference methods in geomechanics", Proc. 2nd Int. Conf.
Numerical Methods in Geomechanics (1976) 132–150.
[Barnes1999] M. R. Barnes, "Form finding and analysis of tension structures by dynamic relaxation",
Int. J. Space Struct. 14 (1999) 89–104.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ...common.errors import ConvergenceError
from ..core.boundary import Boundary
from .problem import ContinuumProblem, Forces, MechanicalProblem, gershgorin_masses


# ----------------------------------------------------------------------------------------------- strategies
class LumpedMasses:
    """The body's lumped masses M [kg] and the acoustic step Δt = cfl · h/c_P [s] (``problem.critical_dt``)."""

    def __init__(self, cfl: float = 0.6):
        self.cfl = cfl

    def start(self, problem, state) -> Forces:
        """Set M and Δt; the forces at the start."""
        self.inv_m = 1.0 / problem.lumped_masses()
        self.dt = problem.critical_dt(self.cfl)
        return problem.forces(state)

    def velocity_change(self, force) -> np.ndarray:
        """Δt M⁻¹ f [m/s]."""
        return self.dt * self.inv_m * force

    def kinetic_energy(self, v) -> float:
        """½ vᵀ M v [J]."""
        return 0.5 * np.sum(v * v / self.inv_m)


class GershgorinMasses:
    """Fictitious masses m_i = max(½ Σ_j |K_ij|, 1e-30) from the tangent at the start, with Δt = 1: the undamped
    central-difference scheme is then stable (Gershgorin's bound on the eigenvalues of M⁻¹K) [Barnes1999]."""

    dt = 1.0

    def start(self, problem, state) -> Forces:
        ev, k = problem.tangent(state)
        self.mass = gershgorin_masses(k)
        return ev

    def velocity_change(self, force) -> np.ndarray:
        return force / self.mass

    def kinetic_energy(self, v) -> float:
        return float(0.5 * np.dot(self.mass, v * v))


class StepBackAfterDrift:
    """q ← q + Δt v; past a peak, then q ← q − ½Δt v and v ← 0 (the peak lies half a step behind the drifted
    state; one more evaluation). The continuum's rule."""

    def move(self, problem, state, v, dt, peak) -> Forces:
        problem.displace(state, dt * v)
        ev = problem.forces(state)
        if ev.status != 0 or not peak:
            return ev
        problem.displace(state, -0.5 * dt * v)
        v[:] = 0.0
        return problem.forces(state)


class StepBack:
    """Past a peak, q ← q − ½Δt v and v ← 0 in place of the drift (the peak lies half a step behind the current
    state); else q ← q + Δt v. The shell's rule."""

    def move(self, problem, state, v, dt, peak) -> Forces:
        if peak:
            back = -0.5 * dt * v
            v[:] = 0.0
            problem.displace(state, back)
        else:
            problem.displace(state, dt * v)
        return problem.forces(state)


class ResidualAndKineticEnergy:
    """Every ``every`` steps: ‖R‖ ≤ rtol · ref and KE ≤ ke_tol · max(U, 1e-300), U the problem's
    ``strain_energy()`` (elastic + hourglass) [J]."""

    def __init__(self, rtol: float = 1e-6, ke_tol: float = 1e-6, every: int = 10):
        self.rtol, self.ke_tol, self.every = rtol, ke_tol, every

    def due(self, step: int) -> bool:
        return step > 0 and step % self.every == 0

    def converged(self, problem, rnorm, ref, ke) -> bool:
        return rnorm <= self.rtol * ref and ke <= self.ke_tol * max(problem.strain_energy(), 1e-300)


class Residual:
    """At every step: ‖R‖ ≤ rtol · ref + 1e-300."""

    def __init__(self, rtol: float = 1e-6):
        self.rtol = rtol

    def due(self, step: int) -> bool:
        return True

    def converged(self, problem, rnorm, ref, ke) -> bool:
        return rnorm <= self.rtol * ref + 1e-300


# --------------------------------------------------------------------------------------------------- loop
class RelaxOutcome(NamedTuple):
    """How :func:`kinetic_damping` ended."""

    converged: bool
    reason: str  # "converged", "invalid" (an evaluation failed or ‖R‖ is not finite), "max_steps"
    steps: int  # pseudo-time steps taken
    peaks: int  # kinetic-energy peaks (restarts from rest)
    residual: float  # ‖R‖ at the last check [N]
    reference: float  # its reference force [N]
    ev: Forces  # the forces at the last state


def kinetic_damping(problem: MechanicalProblem, state, masses, restart, criterion, max_steps: int) -> RelaxOutcome:
    """Relax ``state`` (changed in place) to equilibrium (module docstring); at most ``max_steps`` steps.

    masses : :class:`LumpedMasses` or :class:`GershgorinMasses`; restart : :class:`StepBackAfterDrift` or
    :class:`StepBack`; criterion : :class:`ResidualAndKineticEnergy` or :class:`Residual`.
    Raises nothing of its own (the problem's exceptions pass through).
    """
    ev = masses.start(problem, state)
    v = np.zeros(problem.free.size)
    dt = masses.dt
    ke = ke_old = 0.0
    peaks = 0
    rnorm = ref = np.inf
    for step in range(max_steps + 1):
        if ev.status != 0:
            return RelaxOutcome(False, "invalid", step, peaks, rnorm, ref, ev)
        if criterion.due(step):
            rnorm, ref = problem.norm(ev.force), problem.reference(ev)
            if not np.isfinite(rnorm):
                return RelaxOutcome(False, "invalid", step, peaks, rnorm, ref, ev)
            if criterion.converged(problem, rnorm, ref, ke):
                return RelaxOutcome(True, "converged", step, peaks, rnorm, ref, ev)
        if step == max_steps:
            break
        v += masses.velocity_change(ev.force)
        ke = masses.kinetic_energy(v)
        peak = ke < ke_old
        ev = restart.move(problem, state, v, dt, peak)
        if peak:
            ke = 0.0
            peaks += 1
        ke_old = ke
    return RelaxOutcome(False, "max_steps", max_steps, peaks, rnorm, ref, ev)


# ---------------------------------------------------------------------------------------------- continuum
@dataclass
class RelaxResult:
    converged: bool
    steps: int
    peaks: int
    residual: float  # ‖R_free‖₂ [N]
    reference: float  # [N]


def relax(model, boundary: Boundary, load_factor: float = 1.0, *, rtol: float = 1e-6, ke_tol: float = 1e-6,
          cfl: float = 0.6, max_steps: int = 1_000_000, check_every: int = 10) -> RelaxResult:  # fmt: skip
    """Relax the continuum ``model`` to equilibrium under λ = ``load_factor``; warm-starts from model.q.

    :func:`kinetic_damping` with :class:`LumpedMasses`, :class:`StepBackAfterDrift` and
    :class:`ResidualAndKineticEnergy` (rtol, ke_tol [-], checked every ``check_every`` steps).
    cfl : time step as a fraction of h/c_P [-] (0.6, the SPHinXsys acoustic factor).
    Raises ``ConvergenceError`` (model restored) after ``max_steps`` or when the model rejects a state.
    """
    problem = ContinuumProblem(model, boundary, load_factor)
    saved = model.get_state()
    q = problem.start_state()
    out = kinetic_damping(problem, q, LumpedMasses(cfl), StepBackAfterDrift(),
                          ResidualAndKineticEnergy(rtol, ke_tol, check_every), max_steps)  # fmt: skip
    if out.converged:
        problem.commit(q, out.ev)
        return RelaxResult(True, out.steps, out.peaks, float(out.residual), float(out.reference))
    model.set_state(saved)
    if out.reason == "invalid":
        if out.steps == 0 and problem.failure is not None:
            raise problem.failure
        raise ConvergenceError(f"relaxation diverged at step {out.steps}: {problem.failure}") from problem.failure
    raise ConvergenceError(
        f"relaxation did not converge in {max_steps} steps: ‖R‖ = {out.residual:.3e} N, ref {out.reference:.3e} N"
    )


class RelaxSolver:
    """:func:`relax` behind the ``solve(load_factor)`` interface of :class:`.static.StaticSolver`."""

    def __init__(self, model, boundary: Boundary, **options):
        self.model, self.boundary, self.options = model, boundary, options

    def solve(self, load_factor: float = 1.0) -> RelaxResult:
        return relax(self.model, self.boundary, load_factor, **self.options)
