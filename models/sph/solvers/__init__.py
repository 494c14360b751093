"""Solvers for the SPH residual: static (Newton), relax (kinetic damping), dynamic (explicit)."""
