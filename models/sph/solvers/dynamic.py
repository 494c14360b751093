"""Explicit dynamics: one velocity-Verlet loop (kick–drift–kick, symplectic) for every discretisation
(docs/theory/sph.md §5.5).

:func:`velocity_verlet` runs, for n = 1 … N, t_n = t₀ + n Δt,

    v^{n−½} = v^{n−1} + ½Δt M⁻¹ f^{n−1},   q^n = q^{n−1} + Δt v^{n−½}   (:meth:`.problem.VerletSteps.kick_drift`)
    f^n = f(q^n, t_n)                                                  (``forces``; status ≠ 0 stops)
    commit the plastic state of the step,  v^n = v^{n−½} + ½Δt M⁻¹ f^n   (``commit_kick``)

on a problem's :class:`.problem.VerletSteps`, which holds q, v, the masses, the loads and the energy accounts:

- the continuum (:func:`run_dynamic`): the model's lumped masses, loads and prescribed values λ(t) × the
  boundary's, the constrained DOFs following λ(t) · value, Δt = cfl · h / c_P (cfl 0.3 by default,
  docs/theory/sph.md §2.6); it records kinetic, elastic, hourglass energy, plastic dissipation and the work of the
  external forces and supports, so the balance KE + U + D − W = const can be checked (docs/theory/sph.md §6.1:
  drift < 1 %);
- the shell (:class:`.shell_dynamic.ShellDynamics`): translational and scaled rotary masses, mass-proportional
  damping split between the two half-kicks, its numba kick/drift and commit/kick kernels, the loads ramped or held
  over a span.

The plastic state is committed after every step (explicit: every step is accepted).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ...common.errors import ConvergenceError, ModelInputError
from ..core.boundary import Boundary
from .problem import Forces, VerletSteps


def velocity_verlet(steps: VerletSteps, n_steps: int, dt: float, t0: float = 0.0,
                    observe: Callable[[int, float], None] | None = None) -> Forces:  # fmt: skip
    """``n_steps`` steps of Δt = ``dt`` [s] from t₀ = ``t0`` [s] (module docstring); returns the last forces.

    observe : called as ``observe(n, t_n)`` after the start's evaluation (n = 0) and after every step.
    Raises ``steps.failure(n)`` (a ConvergenceError) where an evaluation fails, at the start with n = 0.
    """
    ev = steps.start()
    if ev.status != 0:
        raise steps.failure(0)
    if observe is not None:
        observe(0, t0)
    for n in range(1, n_steps + 1):
        t = t0 + n * dt
        steps.kick_drift(ev, n, t)
        ev = steps.forces(n, t)
        if ev.status != 0:
            raise steps.failure(n)
        steps.commit_kick(ev, n, t)
        if observe is not None:
            observe(n, t)
    return ev


@dataclass
class DynamicResult:
    """Time series recorded every ``record_every`` steps (arrays of equal length)."""

    dt: float
    steps: int
    t: np.ndarray
    kinetic: np.ndarray
    elastic: np.ndarray
    hourglass: np.ndarray
    dissipation: np.ndarray
    work: np.ndarray  # work done on the body by external forces and supports [J]
    probes: dict = field(default_factory=dict)  # name → (n_records, ...) arrays from ``probe``

    @property
    def total(self) -> np.ndarray:
        """KE + elastic + hourglass + dissipation − work [J]: constant for an exact integrator."""
        return self.kinetic + self.elastic + self.hourglass + self.dissipation - self.work


class ContinuumSteps:
    """:class:`.problem.VerletSteps` of a continuum model under a boundary with the load factor λ(t).

    f = f_int(q) + λ(t) f_ext on every DOF [N]; the free DOFs are kicked with the lumped masses, the prescribed ones
    set to λ(t) · value with the velocity of that motion. ``work`` [J] accumulates the work of the external forces
    on the free DOFs and of the supports on the prescribed ones (trapezoidal rule per step).
    """

    def __init__(self, model, boundary: Boundary, dt: float, lam: Callable[[float], float]):
        self.model, self.dt, self.lam = model, dt, lam
        self.free, self.fixed = boundary.free_dofs(), boundary.fixed_dofs()
        self.inv_m = 1.0 / model.dof_mass()
        self.force, self.value = boundary.force.ravel(), boundary.value.ravel()
        self.q, self.v = model.q.copy(), model.qdot.copy()
        self.t0 = model.t
        self.work = 0.0

    def start(self) -> Forces:
        q, fixed = self.q, self.fixed
        q[fixed] = self.lam(self.t0) * self.value[fixed]
        self.f = self.model.internal_forces(q) + self.lam(self.t0) * self.force
        return Forces(self.f, 0, np.nan, None)

    def kick_drift(self, ev, n, t) -> None:
        q, v, f, free, fixed, dt = self.q, self.v, self.f, self.free, self.fixed, self.dt
        self.q_old = q.copy()
        v[free] += 0.5 * dt * self.inv_m[free] * f[free]
        self.f_fixed_old = f[fixed]
        q[free] += dt * v[free]
        q[fixed] = self.lam(t) * self.value[fixed]
        v[fixed] = (q[fixed] - self.q_old[fixed]) / dt

    def forces(self, n, t) -> Forces:
        return Forces(self.model.internal_forces(self.q) + self.lam(t) * self.force, 0, np.nan, None)

    def commit_kick(self, ev, n, t) -> None:
        f_new, free, fixed, dt, lam, force = ev.force, self.free, self.fixed, self.dt, self.lam, self.force
        self.model.commit()
        # work of external forces on free DOFs (trapezoid) and of the supports on constrained DOFs
        dq = self.q - self.q_old
        fe_old, fe_new = lam(t - dt) * force[free], lam(t) * force[free]
        self.work += 0.5 * np.dot(fe_old + fe_new, dq[free])
        self.work -= 0.5 * np.dot(self.f_fixed_old + f_new[fixed] - lam(t - dt) * force[fixed] - lam(t) * force[fixed],
                                  dq[fixed])  # fmt: skip
        self.f = f_new
        self.v[free] += 0.5 * dt * self.inv_m[free] * self.f[free]

    def failure(self, n):
        """Never raised: the model raises ModelInputError itself on an invalid state, no status is set."""
        return ConvergenceError(f"dynamics: the evaluation of step {n} failed")


def run_dynamic(model, boundary: Boundary, t_end: float, *, dt: float | None = None, cfl: float = 0.3,
                ramp: Callable[[float], float] | None = None, record_every: int = 1,
                probe: Callable[[object], dict] | None = None) -> DynamicResult:  # fmt: skip
    """Integrate the continuum ``model`` from its state (q, qdot, t) to t + ``t_end`` [s] (module docstring).

    :func:`velocity_verlet` on :class:`ContinuumSteps`, Δt = ``dt`` or cfl · h/c_P [s], ⌈t_end/Δt⌉ steps.
    ramp : load factor λ(t) [-] for the boundary's forces and prescribed values (default 1)
    probe : called with the model at each record; returns a dict of arrays to record
    """
    if boundary.n * boundary.k != model.n_dof:
        raise ModelInputError(f"boundary has {boundary.n}×{boundary.k} DOFs, model {model.n_dof}")
    if not t_end > 0:
        raise ModelInputError(f"t_end must be a positive duration in seconds, got {t_end!r}")
    dt = model.critical_dt(cfl) if dt is None else float(dt)
    if not dt > 0:
        raise ModelInputError(f"dt must be positive [s], got {dt!r}")
    lam = (lambda t: 1.0) if ramp is None else ramp
    n_steps = int(np.ceil(t_end / dt - 1e-9))
    steps = ContinuumSteps(model, boundary, dt, lam)
    t0 = steps.t0
    rec = {k: [] for k in ("t", "kinetic", "elastic", "hourglass", "dissipation", "work")}
    probes: dict = {}

    def record(t):
        model.q, model.qdot, model.t = steps.q, steps.v, t
        e = {**model.energy(), "t": t, "work": steps.work}
        for key, val in rec.items():
            val.append(e[key])
        if probe is not None:
            for key, val in probe(model).items():
                probes.setdefault(key, []).append(np.array(val, copy=True))

    def observe(n, t):
        if n == 0 or n % record_every == 0 or n == n_steps:
            record(t)

    velocity_verlet(steps, n_steps, dt, t0, observe)
    model.q, model.qdot, model.t = steps.q, steps.v, t0 + n_steps * dt
    model.internal_forces(steps.q)
    arrays = {k: np.asarray(val) for k, val in rec.items()}
    return DynamicResult(dt, n_steps, probes={k: np.asarray(val) for k, val in probes.items()}, **arrays)
