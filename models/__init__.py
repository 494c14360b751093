"""Pure physics of the REBCO tape, importable without FMI.

- :mod:`.common`: the coupling grid and the material constants shared by both sides.
- :mod:`.peec`: the screening-current (PEEC, loop-current) model.
- :mod:`.sph`: the SPH mechanics (3-D continuum and reduced-dimension shell).

Modules inside ``models`` import each other relatively, so the package can be bundled into an
FMU's resources under another name.
"""
