"""The snapshot writer of every SPH model: one VTK XML unstructured grid (.vtu) per snapshot, written with meshio,
and a .pvd collection that lists them with their times, for ParaView (docs/design.md §4).

What a model writes is its own: the continuum's particles as vertex cells with
:func:`..solid.snapshots.solid_point_data`, the shell's extruded tape as hexahedra
(:func:`..shell.snapshots.write_snapshot`).

>>> import tempfile, pathlib, numpy as np
>>> with tempfile.TemporaryDirectory() as d:
...     series = SnapshotSeries(d, "tape")
...     _ = series.write(0.0, np.zeros((2, 3)), {"von_mises": np.array([1.0, 2.0])})
...     sorted(p.name for p in pathlib.Path(d).iterdir())
['tape.pvd', 'tape_00000.vtu']
"""

from __future__ import annotations

import pathlib
from xml.sax.saxutils import quoteattr

import numpy as np

from ...common.errors import ModelInputError


class SnapshotSeries:
    """A .pvd time series of snapshots in ``folder``.

    folder : str or Path — created if missing; name : str — file stem (``name.pvd``, ``name_00000.vtu`` ...);
    entries : list of (t [s], .vtu file name) already in the series, appended to in place (default: a new list), so
        a model can keep its series across calls and in its state
    """

    def __init__(self, folder, name: str = "sph", entries: list | None = None):
        if not name or any(c in name for c in "/\\"):
            raise ModelInputError(f"snapshot name must be a plain file stem, got {name!r}")
        self.folder = pathlib.Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.name = name
        self.entries: list[tuple[float, str]] = [] if entries is None else entries

    @property
    def pvd_path(self) -> pathlib.Path:
        return self.folder / f"{self.name}.pvd"

    def write(self, t: float, points, point_data: dict | None = None, cells=None) -> pathlib.Path:
        """Write one snapshot at time t [s] and return its path.

        points : (N, 2 or 3) [m]; point_data : name → (N,) or (N, k) array; cells : meshio cell blocks, e.g.
        ``[("hexahedron", (m, 8) int)]`` (default: one vertex cell per point). The .pvd file is rewritten after
        every snapshot, so a run that stops early leaves a readable series.
        """
        import meshio

        points = np.asarray(points, dtype=float)
        if points.ndim != 2 or points.shape[1] not in (2, 3):
            raise ModelInputError(f"points must have shape (N, 2) or (N, 3), got {points.shape}")
        if points.shape[1] == 2:
            points = np.column_stack([points, np.zeros(points.shape[0])])
        data = {}
        for key, val in (point_data or {}).items():
            arr = np.asarray(val, dtype=float)
            if arr.shape[0] != points.shape[0]:
                raise ModelInputError(f"point_data[{key!r}] has {arr.shape[0]} rows, expected {points.shape[0]}")
            if arr.ndim == 2 and arr.shape[1] == 2:  # ParaView shows vectors with 3 components
                arr = np.column_stack([arr, np.zeros(arr.shape[0])])
            data[key] = arr
        if cells is None:
            cells = [("vertex", np.arange(points.shape[0], dtype=np.int64)[:, None])]
        fname = f"{self.name}_{len(self.entries):05d}.vtu"
        meshio.write_points_cells(self.folder / fname, points, cells, point_data=data, binary=True)
        self.entries.append((float(t), fname))
        self._write_pvd()
        return self.folder / fname

    def _write_pvd(self):
        lines = ['<?xml version="1.0"?>', '<VTKFile type="Collection" version="0.1">', "  <Collection>"]
        for t, fname in self.entries:
            lines.append(f'    <DataSet timestep="{t!r}" group="" part="0" file={quoteattr(fname)}/>')
        lines += ["  </Collection>", "</VTKFile>", ""]
        self.pvd_path.write_text("\n".join(lines))
