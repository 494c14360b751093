"""SPH mechanics of the tape (docs/design.md §4, docs/theory/sph.md).

- ``core/``: what every discretisation uses: ``kernels``, ``neighbours``, ``gradients`` (kernel gradients and the
  Bonet–Lok correction), ``plasticity`` (J2 return mapping), ``boundary`` (constraints and loads of the continuum),
  ``parallel`` (the parallel and serial driver of one kernel body) and ``snapshots`` (the VTK / .pvd writer);
- ``shell/``: the tape's production model: ``model`` (:class:`ShellModel`, :class:`ShellConfig`),
  ``discretisation`` (its equations), ``band`` (the band Cholesky of its tangent), ``transfer`` (cells ↔ particles,
  θ per cell), ``snapshots`` and ``plot``;
- ``solid/``: the continuum: ``tlsph`` (the total-Lagrangian solid) with its ``tangent`` and ``hourglass`` control,
  ``gray`` (the seed's updated-Lagrangian scheme), ``schemes`` and ``snapshots``;
- ``solvers/``: ``problem`` (what the explicit solvers see of either discretisation); one loop per method, each with
  the strategies that differ between the continuum and the shell: ``newton`` with ``newton_strategies`` (line
  searches, chord policies, predictors), ``relax`` (the kinetic-damping loop, its masses, peak rule and criterion)
  and ``dynamic`` (the velocity-Verlet loop); the adapters ``static`` (continuum) and ``shell_newton``,
  ``shell_relax``, ``shell_dynamic`` (shell);
- ``analytic``: the closed-form references the tests compare with.
"""

from .shell.model import ShellConfig, ShellModel

__all__ = ["ShellConfig", "ShellModel"]
