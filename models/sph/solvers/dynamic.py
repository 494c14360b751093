"""Explicit dynamics: velocity Verlet (kick–drift–kick, symplectic) on the model's lumped masses.

    v^{n+½} = v^n + ½Δt M⁻¹ (f_int(q^n) + λ(t_n) f_ext),  q^{n+1} = q^n + Δt v^{n+½},
    v^{n+1} = v^{n+½} + ½Δt M⁻¹ (f_int(q^{n+1}) + λ(t_{n+1}) f_ext).

Δt = cfl · h / c_P with the P-wave speed (docs/theory/sph.md §2.6: cfl 0.3 default). Constrained DOFs follow
λ(t)·value. The plastic state is committed after every step (explicit: every step is accepted). The run
records kinetic, elastic, hourglass energy, plastic dissipation and the work of external forces and
supports, so the energy balance KE + U + D − W = const can be checked (docs/theory/sph.md §6.1: drift < 1 %).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ...common.errors import ModelInputError
from ..core.boundary import Boundary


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


def run_dynamic(model, boundary: Boundary, t_end: float, *, dt: float | None = None, cfl: float = 0.3,
                ramp: Callable[[float], float] | None = None, record_every: int = 1,
                probe: Callable[[object], dict] | None = None) -> DynamicResult:  # fmt: skip
    """Integrate ``model`` from its state (q, qdot, t) to t + ``t_end`` [s] (module docstring).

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
    free, fixed = boundary.free_dofs(), boundary.fixed_dofs()
    inv_m = 1.0 / model.dof_mass()
    force, value = boundary.force.ravel(), boundary.value.ravel()
    q, v = model.q.copy(), model.qdot.copy()
    t0 = model.t
    q[fixed] = lam(t0) * value[fixed]
    f = model.internal_forces(q) + lam(t0) * force
    work = 0.0
    rec = {k: [] for k in ("t", "kinetic", "elastic", "hourglass", "dissipation", "work")}
    probes: dict = {}

    def record(t):
        model.q, model.qdot, model.t = q, v, t
        e = model.energy()
        for key, val in (("t", t), ("kinetic", e["kinetic"]), ("elastic", e["elastic"]),
                         ("hourglass", e["hourglass"]), ("dissipation", e["dissipation"]), ("work", work)):  # fmt: skip
            rec[key].append(val)
        if probe is not None:
            for key, val in probe(model).items():
                probes.setdefault(key, []).append(np.array(val, copy=True))

    record(t0)
    for n in range(1, n_steps + 1):
        t = t0 + n * dt
        q_old = q.copy()
        v[free] += 0.5 * dt * inv_m[free] * f[free]
        f_fixed_old = f[fixed]
        q[free] += dt * v[free]
        q[fixed] = lam(t) * value[fixed]
        v[fixed] = (q[fixed] - q_old[fixed]) / dt
        f_new = model.internal_forces(q) + lam(t) * force
        model.commit()
        # work of external forces on free DOFs (trapezoid) and of the supports on constrained DOFs
        dq = q - q_old
        fe_old, fe_new = lam(t - dt) * force[free], lam(t) * force[free]
        work += 0.5 * np.dot(fe_old + fe_new, dq[free])
        work -= 0.5 * np.dot(f_fixed_old + f_new[fixed] - lam(t - dt) * force[fixed] - lam(t) * force[fixed],
                             dq[fixed])  # fmt: skip
        f = f_new
        v[free] += 0.5 * dt * inv_m[free] * f[free]
        if n % record_every == 0 or n == n_steps:
            record(t)
    model.q, model.qdot, model.t = q, v, t0 + n_steps * dt
    model.internal_forces(q)
    arrays = {k: np.asarray(val) for k, val in rec.items()}
    return DynamicResult(dt, n_steps, probes={k: np.asarray(val) for k, val in probes.items()}, **arrays)
