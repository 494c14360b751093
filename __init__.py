"""rebcosim: coupled PEEC (electromagnetic) and SPH (mechanical) co-simulation of a REBCO tape.

Sub-packages:

- :mod:`rebcosim.models` — pure physics, importable without FMI (``models.peec``, ``models.sph``,
  ``models.common``).
- :mod:`rebcosim.fmus` — the two pythonfmu co-simulation slaves and their build.
- :mod:`rebcosim.master` — the generic fmpy-based co-simulation master, scenarios and CLI.
"""

__version__ = "0.1.0"
