"""Kinetic-damping dynamic relaxation to static equilibrium [Cundall1976; Barnes1999] (docs/theory/sph.md §5.4).

Undamped leapfrog on the model's lumped masses, v ← v + Δt M⁻¹(f_int + λ f_ext), q ← q + Δt v; whenever
the total kinetic energy falls (a peak has passed) every velocity is zeroed and the positions step back by
½Δt·v, close to the kinetic-energy peak. No damping parameter; robust with plasticity. Stops when
‖R_free‖₂ ≤ rtol · max(‖λ f_ext‖₂, ‖reactions‖₂) and KE ≤ ke_tol · (elastic + hourglass energy)
(by default 1e-6 and 1e-6, docs/theory/sph.md §5.4). The plastic state is committed once, at convergence (the trial
state is always evaluated from the committed one, so the result is one plastic step, as in ``static``).

References
----------
[Cundall1976] P. A. Cundall, "Explicit finite-difference methods in geomechanics", Proc. 2nd Int. Conf.
Numerical Methods in Geomechanics (1976) 132–150.
[Barnes1999] M. R. Barnes, "Form finding and analysis of tension structures by dynamic relaxation",
Int. J. Space Struct. 14 (1999) 89–104.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...common.errors import ConvergenceError, ModelInputError
from ..core.boundary import Boundary


@dataclass
class RelaxResult:
    converged: bool
    steps: int
    peaks: int
    residual: float  # ‖R_free‖₂ [N]
    reference: float  # [N]


def relax(model, boundary: Boundary, load_factor: float = 1.0, *, rtol: float = 1e-6, ke_tol: float = 1e-6,
          cfl: float = 0.6, max_steps: int = 1_000_000, check_every: int = 10) -> RelaxResult:  # fmt: skip
    """Relax ``model`` to equilibrium under λ = ``load_factor`` (module docstring); warm-starts from model.q.

    cfl : time step as a fraction of h/c_P [-] (0.6, the SPHinXsys acoustic factor).
    Raises ``ConvergenceError`` (model restored) after ``max_steps``.
    """
    if boundary.n * boundary.k != model.n_dof:
        raise ModelInputError(f"boundary has {boundary.n}×{boundary.k} DOFs, model {model.n_dof}")
    saved = model.get_state()
    free, fixed = boundary.free_dofs(), boundary.fixed_dofs()
    inv_m = 1.0 / model.dof_mass()[free]
    f_ext = load_factor * boundary.force.ravel()
    q = model.q.copy()
    q[fixed] = load_factor * boundary.value.ravel()[fixed]
    v = np.zeros(free.size)
    dt = model.critical_dt(cfl)
    f = model.internal_forces(q)
    ke_old = 0.0
    peaks = 0
    res = ref = np.inf
    for step in range(1, max_steps + 1):
        v += dt * inv_m * (f[free] + f_ext[free])
        q[free] += dt * v
        try:
            f = model.internal_forces(q)
        except ModelInputError as exc:
            model.set_state(saved)
            raise ConvergenceError(f"relaxation diverged at step {step}: {exc}") from exc
        ke = 0.5 * np.sum(v * v / inv_m)
        if ke < ke_old:
            q[free] -= 0.5 * dt * v
            v[:] = 0.0
            f = model.internal_forces(q)
            ke = 0.0
            peaks += 1
        ke_old = ke
        if step % check_every == 0:
            r = f[free] + f_ext[free]
            res = np.linalg.norm(r)
            ref = max(np.linalg.norm(f_ext[free]), np.linalg.norm(f[fixed]), 1e-300)
            if res <= rtol * ref and ke <= ke_tol * max(model.strain_energy(), 1e-300):
                model.q = q
                model.internal_forces(q)
                model.commit()
                return RelaxResult(True, step, peaks, float(res), float(ref))
    model.set_state(saved)
    raise ConvergenceError(f"relaxation did not converge in {max_steps} steps: ‖R‖ = {res:.3e} N, ref {ref:.3e} N")


class RelaxSolver:
    """:func:`relax` behind the ``solve(load_factor)`` interface of :class:`.static.StaticSolver`."""

    def __init__(self, model, boundary: Boundary, **options):
        self.model, self.boundary, self.options = model, boundary, options

    def solve(self, load_factor: float = 1.0) -> RelaxResult:
        return relax(self.model, self.boundary, load_factor, **self.options)
