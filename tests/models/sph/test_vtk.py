"""VTK snapshots: what is written reads back (meshio) and the .pvd lists every snapshot with its time."""

import xml.etree.ElementTree as ET

import meshio
import numpy as np
import pytest

from rebcosim.models.common import ModelInputError
from rebcosim.models.sph.core.snapshots import SnapshotSeries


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


def test_solid_snapshot_fields(tmp_path, lattice):
    from rebcosim.models.common import TapeMaterial
    from rebcosim.models.sph.solid.snapshots import solid_point_data
    from rebcosim.models.sph.solid.tlsph import TLSPHSolid

    x = lattice([5, 4], 1e-4)
    body = TLSPHSolid(x, 1e-4, TapeMaterial(), plane="stress")
    body.u[:, 0] = 1e-3 * x[:, 0]  # uniaxial strain 1e-3 in plane stress: σ_xx = E ε, von Mises = |σ_xx|
    body.evaluate(body.u)
    path = SnapshotSeries(tmp_path, "solid").write(0.0, body.positions(), solid_point_data(body))
    back = meshio.read(path)
    young = TapeMaterial().youngs_modulus
    # with σ_yy free the uniaxial *strain* gives σ_xx = E/(1−ν²) ε; von Mises of that plane-stress state
    nu = TapeMaterial().poisson_ratio
    sxx, syy = young / (1 - nu**2) * 1e-3, nu * young / (1 - nu**2) * 1e-3
    expected = np.sqrt(sxx**2 + syy**2 - sxx * syy)
    assert np.allclose(back.point_data["von_mises"], expected, rtol=1e-12)
    assert np.array_equal(back.point_data["plastic_strain"], np.zeros(body.n))
