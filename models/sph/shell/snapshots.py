"""Snapshots of the tape shell for ParaView: ``shell_NNNNN.vtu`` and the series ``shell.pvd``, written by
:class:`..core.snapshots.SnapshotSeries` (docs/design.md §4).

The deformed mid-surface is extruded to the thickness along the directors (bottom x − t/2 d, top x + t/2 d), one
hexahedron per lattice quad; point data: displacement [m], von Mises [Pa] and equivalent plastic strain [-] of the
surface point (ξ = ∓1) on that side. ``fmus/tape_report.py`` reads them back onto the lattice.
"""

from __future__ import annotations

import pathlib

import numpy as np

from ..core.snapshots import SnapshotSeries


def hexahedra(nx: int, ny: int) -> np.ndarray:
    """(nquads, 8) VTK hexahedron connectivity over a bottom and a top copy of an nx × ny lattice (p = i·ny + j)."""
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), indexing="ij")
    p00 = (i * ny + j).ravel()
    quad = np.column_stack([p00, p00 + ny, p00 + ny + 1, p00 + 1])
    return np.hstack([quad, quad + nx * ny])


def write_snapshot(model, directory, t: float, entries: list) -> pathlib.Path:
    """Write ``shell_NNNNN.vtu`` for ``model`` (a :class:`.model.ShellModel`) at time t [s] into ``directory`` and
    rewrite ``shell.pvd``; ``entries`` is the model's list of (t, file name), appended to. Returns the .vtu path."""
    nx, ny = model.shape
    x, d = model.positions, model.directors
    half = 0.5 * model.geometry.thickness
    points = np.vstack([x - half * d, x + half * d])
    x_ref = np.column_stack([model.X, np.zeros(len(model.X))])
    disp = np.vstack([x - x_ref, x - x_ref])
    vm = model.von_mises()
    ep = model.plastic_strain()
    point_data = {
        "displacement": disp,
        "von_mises": np.concatenate([vm[:, 0], vm[:, -1]]),
        "plastic_strain": np.concatenate([ep[:, 0], ep[:, -1]]),
    }
    series = SnapshotSeries(directory, "shell", entries=entries)
    return series.write(t, points, point_data, cells=[("hexahedron", hexahedra(nx, ny))])
