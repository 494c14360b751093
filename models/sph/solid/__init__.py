"""The SPH continuum: the total-Lagrangian solid (TLSPH) with its tangent and hourglass control, the seed's
updated-Lagrangian Gray–Monaghan scheme, and the schemes that put them together (docs/theory/sph.md §2–3)."""
