"""The tape as a reduced-dimension SPH shell: :class:`.model.ShellModel`, its discretisation, the band Cholesky of its
tangent and the cell ↔ particle transfer (docs/theory/sph.md §4)."""
