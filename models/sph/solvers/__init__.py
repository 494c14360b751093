"""Solvers of the SPH equilibrium and motion (docs/theory/sph.md §5): for the continuum ``static`` (Newton), ``relax``
(kinetic damping) and ``dynamic`` (explicit); for the shell ``shell_newton``, ``shell_relax`` and ``shell_dynamic``."""
