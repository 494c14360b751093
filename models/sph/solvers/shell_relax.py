"""The `relax` equilibrium solver of the SPH shell (docs/theory/sph.md §5.4): kinetic-damping dynamic relaxation.

:func:`kinetic_relaxation` finds the equilibrium :class:`.shell_newton.NewtonSolver` finds (`static`),
R(x, d) = f_int(x, d; ε_p,n) + f_spring − f_ext = 0 with the plastic state held at its committed value, by explicit
pseudo-time integration with fictitious masses from the Gershgorin bound of the tangent (so Δt = 1 is stable),
velocities zeroed at each kinetic-energy peak [Cundall1976; Barnes1999]. A cross-check of the Newton solver.

Convergence: ‖R‖ ≤ rtol · max(‖f_ext‖, ‖f_int‖) in the norm that divides the director rows (moments [N·m]) by the
thickness, so both parts are forces [N].

References
----------
[Cundall1976] P. A. Cundall, "Explicit finite difference methods in geomechanics", Proc. 2nd Int. Conf. Numer.
    Methods Geomech. (1976).
[Barnes1999] M. R. Barnes, "Form finding and analysis of tension structures by dynamic relaxation", IJSS 14 (1999).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ...common.errors import ConvergenceError
from .shell_newton import SolveStats


def kinetic_relaxation(disc, x, d, ep_old, f_ext, extra=None, rtol=1e-6, max_steps=200_000, t=None, dt=None):
    """Kinetic-damping dynamic relaxation to ‖R‖ ≤ rtol·max(‖f_ext‖, ‖f_int‖); returns (x, d, pts, stats).

    Fictitious masses m_i = ½ Σ_j |K_ij| (Gershgorin: the undamped central-difference scheme is then stable with
    Δt = 1), from the tangent at the start; at each peak of the kinetic energy the velocities are zeroed and the
    positions moved back by ½ v (the peak lies half a step behind) [Barnes1999].
    """
    free = disc.free_ids
    x = x.copy()
    d = d.copy()
    stats = SolveStats()
    fx = np.zeros((disc.n, 6))
    fx[:, :3] = f_ext
    scale = np.tile(np.r_[np.ones(3), np.full(3, 1.0 / disc.thickness)], free.size)

    def residual(xc, dc, want_tangent):
        if want_tangent:
            r, _, status, pts, k = disc.tangent(xc, dc, ep_old)
        else:
            r, _, status, pts = disc.forces(xc, dc, ep_old)
            k = None
        fint = float(np.linalg.norm(r[free].ravel() * scale))
        r = r - fx
        if extra is not None:
            re, ke, _ = extra(xc, dc, want_tangent)
            r = r + re
            if k is not None and ke is not None:
                k = k.tocsr() + ke
        return r[free].ravel(), status, pts, k, fint

    res, status, pts, k, fint = residual(x, d, True)
    mass = 0.5 * np.asarray(abs(sp.csr_matrix(k)).sum(axis=1)).ravel()
    mass = np.maximum(mass, 1e-30)
    fnorm = float(np.linalg.norm(fx[free].ravel() * scale))
    v = np.zeros_like(res)
    ke_old = 0.0
    for step in range(max_steps):
        rnorm = float(np.linalg.norm(res * scale))
        stats.residual = rnorm
        if status != 0 or not np.isfinite(rnorm):
            break
        if rnorm <= rtol * max(fnorm, fint) + 1e-300:
            stats.iterations = step
            return x, d, pts, stats
        v -= res / mass
        ke = float(0.5 * np.dot(mass, v * v))
        if ke < ke_old:
            # kinetic-energy peak passed: step back half a step and restart from rest
            back = -0.5 * v
            v[:] = 0.0
            ke = 0.0
            u = back.reshape(-1, 6)
        else:
            u = v.reshape(-1, 6)
        ke_old = ke
        x[free] += u[:, :3]
        d[free] += u[:, 3:]
        res, status, pts, _, fint = residual(x, d, False)
    raise ConvergenceError(
        f"shell relaxation did not converge: |R| = {stats.residual:.3e} after {max_steps} steps", t=t, dt=dt
    )
