"""The `relax` equilibrium solver of the SPH shell (docs/theory/sph.md §5.4): the shell's adapter of the one
kinetic-damping loop, :func:`.relax.kinetic_damping`.

:func:`kinetic_relaxation` finds the equilibrium :class:`.shell_newton.NewtonSolver` finds (`static`),
R(x, d) = f_int(x, d; ε_p,n) + f_spring − f_ext = 0 with the plastic state held at its committed value, on the
shell's :class:`.problem.ShellProblem` with fictitious masses from the Gershgorin bound of the tangent (so Δt = 1 is
stable, :class:`.relax.GershgorinMasses`), the state moved back by ½ v in place of the drift at each kinetic-energy
peak (:class:`.relax.StepBack`) [Cundall1976; Barnes1999]. A cross-check of the Newton solver.

Convergence (:class:`.relax.Residual`): ‖R‖ ≤ rtol · max(‖f_ext‖, ‖f_int‖) in the norm that divides the director
rows (moments [N·m]) by the thickness, so both parts are forces [N].

References
----------
[Cundall1976] P. A. Cundall, "Explicit finite difference methods in geomechanics", Proc. 2nd Int. Conf. Numer.
    Methods Geomech. (1976).
[Barnes1999] M. R. Barnes, "Form finding and analysis of tension structures by dynamic relaxation", IJSS 14 (1999).
"""

from __future__ import annotations

from ...common.errors import ConvergenceError
from .problem import ShellProblem
from .relax import GershgorinMasses, Residual, StepBack, kinetic_damping
from .shell_newton import SolveStats


def kinetic_relaxation(disc, x, d, ep_old, f_ext, extra=None, rtol=1e-6, max_steps=200_000, t=None, dt=None):
    """Kinetic-damping dynamic relaxation to ‖R‖ ≤ rtol·max(‖f_ext‖, ‖f_int‖); returns (x, d, pts, stats).

    x, d : (n, 3) displacements [m] and director changes [-] of the start (not modified); ep_old : (n, ng, 3)
    committed plastic strain; f_ext : (n, 3) forces [N]; extra : the added term of :class:`.problem.ShellProblem`;
    at most ``max_steps`` pseudo-time steps. pts: the point state of the solution; stats.iterations: the steps.
    Raises ConvergenceError (with t, dt [s] of the step, for the model's messages) when it does not converge.
    """
    state = (x.copy(), d.copy())
    out = kinetic_damping(ShellProblem(disc, ep_old, f_ext, extra), state, GershgorinMasses(), StepBack(),
                          Residual(rtol), max_steps)  # fmt: skip
    stats = SolveStats()
    stats.residual = float(out.residual)
    if not out.converged:
        raise ConvergenceError(
            f"shell relaxation did not converge: |R| = {stats.residual:.3e} after {max_steps} steps", t=t, dt=dt
        )
    stats.iterations = out.steps
    return state[0], state[1], out.ev.detail.points, stats
