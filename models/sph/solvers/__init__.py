"""Solvers of the SPH equilibrium and motion (docs/theory/sph.md §5), one loop per method for both discretisations
(their common view, :mod:`.problem`): Newton (:mod:`.newton`; adapters :mod:`.static`, :mod:`.shell_newton`),
kinetic damping (:mod:`.relax`; the shell's adapter :mod:`.shell_relax`) and velocity Verlet (:mod:`.dynamic`; the
shell's steps :mod:`.shell_dynamic`)."""
