"""The continuum's snapshot fields, for :class:`..core.snapshots.SnapshotSeries` (docs/design.md §4)."""

from __future__ import annotations


def solid_point_data(body) -> dict:
    """The standard snapshot fields of a :class:`.tlsph.TLSPHSolid`: displacement [m], von Mises [Pa],
    equivalent plastic strain [-]."""
    return {
        "displacement": body.u,
        "von_mises": body.von_mises(),
        "plastic_strain": body.eps_bar,
    }
