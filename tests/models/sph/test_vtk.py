"""VTK snapshots: what is written reads back (meshio) and the .pvd lists every snapshot with its time."""

import xml.etree.ElementTree as ET

import meshio
import numpy as np
import pytest

from rebcosim.models.common import ModelInputError
from rebcosim.models.sph.vtk import SnapshotSeries


def test_series_roundtrip(tmp_path):
    rng = np.random.default_rng(0)
    series = SnapshotSeries(tmp_path / "out", "plate")
    pts = rng.normal(size=(20, 2))
    vm = rng.uniform(size=20)
    disp = rng.normal(size=(20, 2))
    for k, t in enumerate((0.0, 0.5, 1.25)):
        series.write(t, pts + k, {"von_mises": vm * k, "displacement": disp})
    back = meshio.read(tmp_path / "out" / "plate_00002.vtu")
    assert np.array_equal(back.points[:, :2], pts + 2) and np.all(back.points[:, 2] == 0)
    assert np.array_equal(back.point_data["von_mises"], vm * 2)  # binary float64: bit-exact
    assert np.array_equal(back.point_data["displacement"][:, :2], disp)
    root = ET.parse(series.pvd_path).getroot()
    sets = root.find("Collection").findall("DataSet")
    assert [float(s.get("timestep")) for s in sets] == [0.0, 0.5, 1.25]
    assert [s.get("file") for s in sets] == [f"plate_{k:05d}.vtu" for k in range(3)]


def test_bad_snapshot_input(tmp_path):
    series = SnapshotSeries(tmp_path, "s")
    with pytest.raises(ModelInputError, match="point_data"):
        series.write(0.0, np.zeros((3, 3)), {"a": np.zeros(4)})
    with pytest.raises(ModelInputError, match="file stem"):
        SnapshotSeries(tmp_path, "a/b")
