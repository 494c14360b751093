"""What the solvers see of a discretisation (docs/theory/sph.md §5.3–§5.5).

Newton (:func:`.newton.newton`, through its adapters in :mod:`.static` and :mod:`.shell_newton`) and kinetic
relaxation (:func:`.relax.kinetic_damping`) run on a :class:`MechanicalProblem`: the out-of-balance force at a
trial state with its status, its incremental potential and the trial plastic state to commit, the tangent with
its status where the discretisation has one, the total potential with the loads' work (Newton's line searches),
the free and prescribed DOFs, the lumped masses (the fictitious ones are a strategy of the loop built from the
tangent), the norm and reference force of a residual, and the commit of the plastic state. Two discretisations
implement it:

- the 3-D continuum (:class:`ContinuumProblem` over :class:`..solid.tlsph.TLSPHSolid` and a
  :class:`..core.boundary.Boundary`): the state is the DOF vector q [m], the masses the particles' lumped masses;
- the shell (:class:`ShellProblem` over :class:`..shell.discretisation.ShellDiscretisation`): the state is the pair
  (u, w) of displacements [m] and director changes [-], 6 DOFs per particle, the norm of a residual divides its
  director rows (moments [N·m]) by the thickness so that both parts are forces [N].

The state is opaque to the explicit solvers: they change it only through :meth:`MechanicalProblem.displace`, by
an increment over the free DOFs; Newton's adapters build their update paths on it (the continuum's straight
q + α Δq, the shell's rotation-consistent one). What a Newton adapter takes beyond the protocol is the
continuum's :meth:`ContinuumProblem.stiffness` on every DOF (the coupling of the free to the prescribed DOFs that
lifts the prescribed values, and the Krylov solvers' block diagonal) and its matrix-free
:meth:`ContinuumProblem.stiffness_operator`.

The Gray–Monaghan ULSPH (:class:`..solid.gray.GraySolid`) implements no part of it, nor :class:`VerletSteps`,
because none of their quantities exists for it: its unknowns are the positions, velocities, densities and
deviatoric stresses (x, v, ρ, S), advanced by their rates in one symplectic-Euler step. ρ and S are state
variables integrated in time, not functions of the positions, so there is no residual R(q) at a trial state with
the plastic state held (what Newton and kinetic relaxation iterate on), no potential and no tangent; the rates
depend on the velocities (artificial viscosity, XSPH, ∇v in the Jaumann rate), so its force is not the f(q^n) of
:meth:`VerletSteps.forces`; the radial return acts on S after each step, with no trial state to commit; and its
clamps are a mask of particles held still, not a partition of DOFs. What it shares with the continuum is the core
(kernels, neighbour search), the material, particle masses m = ρ₀ dx^dim [kg] and an acoustic step limit
(:meth:`..solid.gray.GraySolid.critical_dt`); its explicit step is :meth:`..solid.gray.GraySolid.step`
(docs/theory/sph.md §3).

Velocity Verlet (:func:`.dynamic.velocity_verlet`) runs on the phases of a step, :class:`VerletSteps`, which
each discretisation provides on its own state: the continuum's (:class:`.dynamic.ContinuumSteps`) with the load
factor λ(t) and driven supports, the shell's (:class:`.shell_dynamic.ShellSteps`) with its damping, scaled rotary
inertia and numba kernels.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol

import numpy as np
import scipy.sparse as sp

from ...common.errors import ModelInputError


class Forces(NamedTuple):
    """The out-of-balance force at one trial state."""

    force: np.ndarray  # f_ext − ∂Π/∂q over the free DOFs, i.e. −R (n_free,) [N; N·m on director rows]
    status: int  # 0, or the discretisation's failure (a plastic point that did not return, an invalid state)
    energy: float  # incremental potential Π of the internal forces at the state [J] (nan where none is kept)
    detail: object  # what the discretisation keeps of the trial: the continuum's f_int (n_dof,) [N] (its trial
    # plastic state stays in the model until :meth:`MechanicalProblem.commit`), the shell's :class:`ShellTrial`


class ShellTrial(NamedTuple):
    """What :class:`ShellProblem` keeps of a trial state (``Forces.detail``)."""

    points: tuple  # the trial point state (σ, ε_p, Δε̄_p, status) of the return map, to commit
    fint: float  # ‖f_int‖ over the free DOFs in the problem's norm [N]
    internal: np.ndarray  # internal forces ∂Π/∂(x, d) (n, 6) [N, N·m]
    energy: float  # Π of the internal forces [J]
    extra_energy: float  # energy of the added term [J] (0 without one)


class MechanicalProblem(Protocol):
    """A discretised body under its loads, as the explicit solvers see it (module docstring)."""

    free: np.ndarray  # indices of the free DOFs in the flattened state
    prescribed: np.ndarray  # indices of the prescribed (clamped or driven) DOFs

    def forces(self, state) -> Forces:
        """The out-of-balance force at ``state`` (plastic state held at its committed value)."""

    def tangent(self, state) -> tuple[Forces, object]:
        """(forces, K): K = ∂R/∂q over the free DOFs (sparse) [N/m], or None where the discretisation has none or
        ``forces.status`` ≠ 0."""

    def potential(self, state, ev: Forces) -> float:
        """Π − f_ext · x at ``state`` (its forces ``ev``), the added terms' energy included [J]: the merit of
        Newton's line searches (nan where the discretisation keeps no potential)."""

    def displace(self, state, dq: np.ndarray) -> None:
        """state ← state + dq on the free DOFs, in place (dq (n_free,) [m; -])."""

    def lumped_masses(self) -> np.ndarray:
        """The physical lumped masses of the free DOFs (n_free,) [kg; kg·m² on director rows]."""

    def norm(self, force: np.ndarray) -> float:
        """‖force‖ over the free DOFs in the solver's norm [N]."""

    def reference(self, ev: Forces) -> float:
        """The force a residual is measured against [N] (the loads, the reactions or the internal forces)."""

    def commit(self, state, ev: Forces) -> None:
        """Accept ``state`` (its forces ``ev``): the plastic state of the trial becomes the committed one."""


class VerletSteps(Protocol):
    """The phases of one velocity-Verlet step (:func:`.dynamic.velocity_verlet`) on a problem's own state.

    The problem holds q, v, the masses M, the loads of the step and the energy accounts; the phases are kept apart
    so that the shell's damped half-kicks run in its numba kernels. The loop reads only ``status`` of the
    :class:`Forces` it is given (the continuum's ``force`` is f on every DOF, the shell's forces stay in its kernel
    arrays).
    """

    def start(self) -> Forces:
        """The forces f⁰ at the start state (``status`` ≠ 0: not returnable)."""

    def kick_drift(self, ev: Forces, n: int, t: float) -> None:
        """First half-kick v ← v + ½Δt M⁻¹ f^{n−1} and drift q^n = q^{n−1} + Δt v to step ``n`` at t_n = t [s]
        (prescribed DOFs to their values at t_n)."""

    def forces(self, n: int, t: float) -> Forces:
        """The forces f^n = f(q^n, t_n), the plastic state held at its committed value."""

    def commit_kick(self, ev: Forces, n: int, t: float) -> None:
        """Commit the plastic state of step ``n`` and the second half-kick v ← v + ½Δt M⁻¹ f^n."""

    def failure(self, n: int) -> Exception:
        """The ConvergenceError to raise where the evaluation of step ``n`` (0: the start) failed."""


# --------------------------------------------------------------------------------------------- continuum
class ContinuumProblem:
    """:class:`MechanicalProblem` of a continuum model (TLSPH) under a :class:`..core.boundary.Boundary` at load
    factor λ: f = f_int(q) + λ f_ext, prescribed DOFs at λ × their value.

    model : has ``n_dof``, ``internal_forces(q)`` (raises ModelInputError on an invalid state), ``tangent(q)``
        (= ∂f_int/∂q), ``dof_mass()``, ``critical_dt(cfl)``, ``commit()``, ``strain_energy()``; optionally
        ``tangent_operator(q)`` (matrix-free ∂f_int/∂q)
    jacobian : optional callable q ↦ ∂f_int/∂q (n_dof × n_dof, sparse) [N/m] in place of ``model.tangent`` (the
        static solver's coloured finite differences, :class:`.static.FDJacobian`)
    The state is the DOF vector q (n_dof,) [m]; :meth:`start_state` is the model's q with the prescribed values.
    """

    def __init__(self, model, boundary, load_factor: float = 1.0, jacobian=None):
        if boundary.n * boundary.k != model.n_dof:
            raise ModelInputError(f"boundary has {boundary.n}×{boundary.k} DOFs, model {model.n_dof}")
        self.model = model
        self.analytic = jacobian is None
        self.jacobian = model.tangent if jacobian is None else jacobian
        self.free, self.prescribed = boundary.free_dofs(), boundary.fixed_dofs()
        self.load_factor = load_factor
        self.f_ext = load_factor * boundary.force.ravel()
        self.value = load_factor * boundary.value.ravel()
        self.failure = None  # the ModelInputError of the last failed evaluation

    def start_state(self):
        q = self.model.q.copy()
        q[self.prescribed] = self.value[self.prescribed]
        return q

    def forces(self, q) -> Forces:
        """f_int(q)[free] + λ f_ext[free]; status 1 (and :attr:`failure`) where the model rejects the state."""
        try:
            f = self.model.internal_forces(q)
        except ModelInputError as exc:
            self.failure = exc
            return Forces(None, 1, np.nan, None)
        return Forces(f[self.free] + self.f_ext[self.free], 0, np.nan, f)

    def tangent(self, q):
        ev = self.forces(q)
        if ev.status != 0:
            return ev, None
        return ev, -self.jacobian(q).tocsr()[self.free][:, self.free]

    def stiffness(self, q):
        """J = ∂f_int/∂q on every DOF (n_dof × n_dof, sparse) [N/m] (= −K on the free DOFs; the free rows' prescribed
        columns lift the prescribed values); leaves the model's trial state at q."""
        return self.jacobian(q)

    def stiffness_operator(self, q):
        """The model's matrix-free J = ∂f_int/∂q at q (``matvec`` on n_dof vectors [N/m], ``block_diagonal()``), or
        None where the tangent is not the model's own or the model has none."""
        if self.analytic and callable(getattr(self.model, "tangent_operator", None)):
            return self.model.tangent_operator(q)
        return None

    def potential(self, q, ev) -> float:
        """nan: the continuum keeps no potential (its line search is on ‖R‖)."""
        return np.nan

    def critical_dt(self, cfl: float) -> float:
        """cfl · h / c_P [s]."""
        return self.model.critical_dt(cfl)

    def displace(self, q, dq) -> None:
        q[self.free] += dq

    def lumped_masses(self) -> np.ndarray:
        return self.model.dof_mass()[self.free]

    def norm(self, force) -> float:
        return np.linalg.norm(force)

    def reference(self, ev: Forces) -> float:
        """max(‖λ f_ext‖, ‖reactions‖, 1e-300) [N]."""
        return max(np.linalg.norm(self.f_ext[self.free]), np.linalg.norm(ev.detail[self.prescribed]), 1e-300)

    def strain_energy(self) -> float:
        return self.model.strain_energy()

    def commit(self, q, ev=None) -> None:
        self.model.q = q
        self.model.internal_forces(q)
        self.model.commit()


# ------------------------------------------------------------------------------------------------- shell
class ShellProblem:
    """:class:`MechanicalProblem` of a :class:`..shell.discretisation.ShellDiscretisation` at a committed plastic
    state: R(u, w) = ∂Π/∂(x, d)(u, w; ε_p,n) + r_extra − f_ext, f = −R on the free particles' 6 DOFs.

    The state is the pair (u (n, 3) [m], w (n, 3) [-]); the DOFs are numbered 6 a + i (x then d of particle a).
    ep_old : (n, ng, 3) committed plastic strain; f_ext : (n, 3) [N] or (n, 6) [N, N·m];
    extra : optional added term ``extra(u, w, want_tangent) -> (r (n, 6), K or None, energy)`` (the torsional
        spring of :class:`..shell.model.ShellModel`);
    density : ρ [kg/m³] and rotary_scale : s [-], only for :meth:`lumped_masses`;
    euclid : the Euclidean norm v ↦ ‖v‖ of :meth:`norm` and of ``fint`` (default ``np.linalg.norm``; the Newton
        solver's is numpy's pairwise sum, :func:`.shell_newton._norm2`).
    The plastic state is committed by the caller from the point state of the solution (``ev.detail.points``).
    """

    def __init__(self, disc, ep_old, f_ext, extra=None, density=None, rotary_scale=1.0, euclid=np.linalg.norm):
        self.disc, self.ep_old, self.extra, self.euclid = disc, ep_old, extra, euclid
        self.density, self.rotary_scale = density, rotary_scale
        self.particles = disc.free_ids
        fx = np.zeros((disc.n, 6))
        fx[:, : np.shape(f_ext)[1]] = f_ext
        self.fx = fx
        dofs = 6 * self.particles[:, None] + np.arange(6)[None, :]
        self.free = dofs.ravel()
        self.prescribed = np.setdiff1d(np.arange(6 * disc.n), self.free)
        self.scale = np.tile(np.r_[np.ones(3), np.full(3, 1.0 / disc.thickness)], self.particles.size)
        self.f_ext_norm = float(euclid(fx[self.particles].ravel() * self.scale))

    def _evaluate(self, state, want_tangent):
        u, w = state
        if want_tangent:
            r_int, energy_int, status, pts, k = self.disc.tangent(u, w, self.ep_old)
        else:
            r_int, energy_int, status, pts = self.disc.forces(u, w, self.ep_old)
            k = None
        free = self.particles
        fint = float(self.euclid(r_int[free].ravel() * self.scale))
        r = r_int - self.fx
        energy, e_extra = energy_int, 0.0
        if self.extra is not None:
            re, ke, e_extra = self.extra(u, w, want_tangent)
            r = r + re
            energy = energy + e_extra
            if k is not None and ke is not None:
                k = k.tocsr() + ke
        trial = ShellTrial(pts, fint, r_int, energy_int, e_extra)
        return Forces(-r[free].ravel(), status, energy, trial), k

    def forces(self, state) -> Forces:
        return self._evaluate(state, False)[0]

    def tangent(self, state):
        return self._evaluate(state, True)

    def displace(self, state, dq) -> None:
        u, w = state
        step = dq.reshape(-1, 6)
        u[self.particles] += step[:, :3]
        w[self.particles] += step[:, 3:]

    def lumped_masses(self) -> np.ndarray:
        """m = ρ t A on the position rows, J = s ρ t³ A / 12 on the director rows (:func:`shell_masses`); needs the
        ``density`` (the shell's relaxation uses fictitious masses, :class:`.relax.GershgorinMasses`)."""
        if self.density is None:
            raise ModelInputError("the shell's lumped masses need its density [kg/m³]")
        return shell_masses(self.disc, self.density, self.rotary_scale)[self.particles].ravel()

    def potential(self, state, ev: Forces) -> float:
        """Π(u, w; ε_p,n) − f_ext · u (+ the added term's energy) [J]."""
        merit = ev.detail.energy - float(np.sum(self.fx[:, :3] * state[0]))
        if self.extra is not None:
            merit += ev.detail.extra_energy
        return merit

    def norm(self, force) -> float:
        """‖f‖ with the director rows divided by the thickness [N]."""
        return float(self.euclid(force * self.scale))

    def reference(self, ev: Forces) -> float:
        """max(‖f_ext‖, ‖f_int‖) in :meth:`norm` [N]."""
        return max(self.f_ext_norm, ev.detail.fint)

    def commit(self, state, ev=None) -> None:
        """Nothing: the shell's plastic state is committed by its model from ``ev.detail.points``."""


def gershgorin_masses(k) -> np.ndarray:
    """m_i = max(½ Σ_j |K_ij|, 1e-30): fictitious masses with which Δt = 1 is stable (the Gershgorin bound)."""
    mass = 0.5 * np.asarray(abs(sp.csr_matrix(k)).sum(axis=1)).ravel()
    return np.maximum(mass, 1e-30)


def shell_masses(disc, density: float, rotary_scale: float) -> np.ndarray:
    """Lumped masses (n, 6) of the shell's particles: m_a = ρ t A_a [kg] on x, J_a = s ρ t³ A_a / 12 [kg·m²] on d
    (the through-thickness integral of ½ ρ |ẋ + ζ ḋ|², docs/theory/sph.md §4.4)."""
    t, area = disc.thickness, disc.area
    mass = np.empty((disc.n, 6))
    mass[:, :3] = (density * t * area)[:, None]
    mass[:, 3:] = (rotary_scale * density * t**3 / 12.0 * area)[:, None]
    return mass
