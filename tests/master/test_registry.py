"""Units → FMU files (master/registry.py): paths, the project's builders, and clear errors when one is missing."""

import math
import sys
import zipfile

import pytest
import tomli_w

from rebcosim.master.prepare import prepare
from rebcosim.master.registry import RegistryError, kind_problem, resolve_unit, unit_kinds
from rebcosim.master.scenario import ScenarioError, UnitSpec, load_scenario


def test_fmu_paths_resolve_against_the_scenario_folder(tmp_path, io_fmus):
    (tmp_path / "sub").mkdir()
    target = tmp_path / "sub" / "unit.fmu"
    target.write_bytes(io_fmus["source"].read_bytes())
    assert resolve_unit(UnitSpec(fmu="sub/unit.fmu"), tmp_path) == target.resolve()
    with pytest.raises(RegistryError, match="no FMU file at"):
        resolve_unit(UnitSpec(fmu="sub/other.fmu"), tmp_path)
    (tmp_path / "plain.fmu").write_text("text")
    with pytest.raises(RegistryError, match="is not an FMU"):
        resolve_unit(UnitSpec(fmu="plain.fmu"), tmp_path)


def test_oscillator_units_are_built_once_and_cached(tmp_path):
    first = resolve_unit(UnitSpec(build="oscillator.mass", build_options={"m": 2.0}), tmp_path, cache_dir=tmp_path)
    again = resolve_unit(UnitSpec(build="oscillator.mass", build_options={"m": 2.0}), tmp_path, cache_dir=tmp_path)
    assert first == again and zipfile.is_zipfile(first) and first.parent == tmp_path
    with pytest.raises(RegistryError, match="oscillator.bogus: test FMU 'bogus': must be one of"):
        resolve_unit(UnitSpec(build="oscillator.bogus"), tmp_path, cache_dir=tmp_path)
    with pytest.raises(RegistryError, match="unknown parameter"):
        resolve_unit(UnitSpec(build="oscillator.mass", build_options={"mass": 1.0}), tmp_path, cache_dir=tmp_path)


def test_a_missing_builder_is_a_clear_problem_of_that_unit(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "rebcosim.fmus.build", None)  # import now raises ImportError
    doc = {"experiment": {"stop": 1.0, "step": 0.1}, "units": {"em": {"build": "peec", "grid": "2x3"}}}
    path = tmp_path / "s.toml"
    path.write_text(tomli_w.dumps(doc))
    with pytest.raises(ScenarioError) as info:
        prepare(load_scenario(path))
    (problem,) = info.value.problems
    assert "units.em.build: the builder of `peec` units is not available" in problem
    assert "rebcosim.fmus.build" in problem  # the module that is missing


def test_the_kinds_come_from_the_entry_points():
    # pyproject.toml registers the tape's kinds (fmus/kinds.py) and the linear units (master/oscillator_units)
    kinds = unit_kinds()
    assert list(kinds) == sorted(kinds) and {"peec", "sph", "oscillator"} <= set(kinds)
    assert kinds["peec"].default_grid == kinds["sph"].default_grid == "10x45"  # docs/design.md §3.1
    assert kind_problem("oscillator.mass", None) is None and kind_problem("peec", "20x90") is None
    assert "expected `NWxNL`" in kind_problem("sph", "20*90")
    assert "applies only to built peec/sph units" in kind_problem("oscillator.mass", "2x3")


def test_a_built_peec_unit_validates_connections_and_converts_units(tmp_path):
    # the PEEC FMU of a 2 × 3 grid (6 cells): theta[1..6] inputs, Fx/Fy/Fz[1..6] outputs (docs/design.md §3.2)
    doc = {
        "experiment": {"stop": "1 s", "step": "100 ms"},
        "units": {
            "em": {
                "build": "peec",
                "grid": "2x3",
                "parameters": {"field_angle": "18 deg", "field_rate": "1 T/min", "length": "45 mm"},
            }
        },
        "output": {"variables": ["em.Fz[*]", "em.torque"]},
    }
    path = tmp_path / "peec.toml"
    path.write_text(tomli_w.dumps(doc))
    resolved = prepare(load_scenario(path))
    params = resolved.parameters["em"]
    assert math.isclose(params["field_angle"], math.radians(18.0), rel_tol=1e-15)  # 18° = π/10 rad
    assert math.isclose(params["field_rate"], 1.0 / 60.0, rel_tol=1e-15)  # 1 T/min = 1/60 T/s
    assert math.isclose(params["length"], 0.045, rel_tol=1e-15)  # 45 mm
    fz = next(r for r in resolved.recorded if r.name == "Fz")
    assert fz.vector and fz.vars == tuple(f"Fz[{k}]" for k in range(1, 7))
