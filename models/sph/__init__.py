"""SPH mechanics of the tape (docs/design.md §4, docs/theory/sph.md).

- ``core/``: what every discretisation uses: ``kernels``, ``neighbours``, ``gradients`` (kernel gradients and the
  Bonet–Lok correction), ``plasticity`` (J2 return mapping), ``boundary`` (constraints and loads of the continuum),
  ``parallel`` (the parallel and serial driver of one kernel body) and ``snapshots`` (the VTK / .pvd writer);
- ``shell/``: the tape's production model: ``model`` (:class:`ShellModel`, :class:`ShellConfig`),
  ``discretisation`` (its equations), ``band`` (the band Cholesky of its tangent), ``transfer`` (cells ↔ particles,
  θ per cell), ``snapshots`` and ``plot``;
- ``solid/``: the continuum: ``tlsph`` (the total-Lagrangian solid) with its ``tangent`` and ``hourglass`` control,
  ``gray`` (the seed's updated-Lagrangian scheme), ``schemes`` and ``snapshots``;
- ``solvers/``: ``static``, ``relax`` and ``dynamic`` for the continuum, ``shell_newton``, ``shell_relax`` and
  ``shell_dynamic`` for the shell; ``newton`` (the Newton iteration both static solvers run) and
  ``newton_strategies`` (its line searches, chord policies, predictors);
- ``analytic``: the closed-form references the tests compare with.
"""

from .shell.model import ShellConfig, ShellModel

__all__ = ["ShellConfig", "ShellModel"]
