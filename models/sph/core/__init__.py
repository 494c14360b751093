"""What every SPH discretisation uses: kernels, neighbour lists, corrected gradients, J2 plasticity, constraints and
the snapshot writer (docs/theory/sph.md §1)."""
