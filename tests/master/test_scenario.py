"""Scenario schema, validation, ``--set`` overrides and vector expansion (master/scenario.py).

Every bad scenario must give exactly one ScenarioError whose problems each name the file and the key; a
valid one resolves to SI values and expanded connections. The FMUs are the IO test units (conftest.py).
"""

import copy
import math
from pathlib import Path

import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rebcosim.master.prepare import expand_variable, prepare
from rebcosim.master.scenario import (
    ScenarioError,
    apply_overrides,
    load_scenario,
    parse_overrides,
    resolve,
    schema_table,
)

ROOT = Path(__file__).resolve().parents[2]


def base_doc(io_fmus) -> dict:
    """A valid two-unit scenario over the IO test units (vector coupling both ways)."""
    return {
        "name": "io",
        "experiment": {"start": 0.0, "stop": 1.0, "step": 0.1},
        "units": {
            "src": {"fmu": str(io_fmus["source"]), "parameters": {"gain": 0.5, "count": 3, "flag": True}},
            "snk": {"fmu": str(io_fmus["sink"]), "parameters": {"k": 2.0}},
        },
        "connections": ["src.theta[*] -> snk.theta[*]", "snk.F[*] -> src.F[*]"],
        "scheme": {"kind": "gauss_seidel", "order": ["src", "snk"]},
    }


def write(tmp_path: Path, doc: dict, name: str = "case.toml") -> Path:
    path = tmp_path / name
    path.write_text(tomli_w.dumps(doc))
    return path


def ready(path, overrides=()):
    """Load and prepare a scenario: validated, its FMUs read, its units instantiated once (master/prepare.py)."""
    return prepare(load_scenario(path, overrides))


def problems_of(tmp_path, doc) -> list[str]:
    path = write(tmp_path, doc)
    with pytest.raises(ScenarioError) as info:
        ready(path)
    for problem in info.value.problems:
        assert problem.startswith(str(path.resolve())) or problem.startswith(str(path)), problem
    return info.value.problems


def test_valid_scenario_resolves_with_vector_connections(tmp_path, io_fmus):
    resolved = ready(write(tmp_path, base_doc(io_fmus)))
    first, second = resolved.connections
    # the IO units declare theta[1..4] and F[1..4] (tests/master/io_units, N = 4)
    assert (first.source_unit, first.target_unit) == ("src", "snk")
    assert first.source_vars == tuple(f"theta[{i}]" for i in range(1, 5))
    assert first.target_vars == first.source_vars
    assert second.source_vars == tuple(f"F[{i}]" for i in range(1, 5))
    # default recording: every output of every type, vectors grouped (theta, F) and scalars alone (energy, steps)
    names = {(r.unit, r.name, r.vector, len(r.vars), r.kind) for r in resolved.recorded}
    assert names == {
        ("src", "theta", True, 4, "Real"),
        ("src", "energy", False, 1, "Real"),
        ("src", "steps", False, 1, "Integer"),
        ("snk", "F", True, 4, "Real"),
        ("snk", "x", True, 4, "Real"),
    }
    assert resolved.parameters["src"] == {"gain": 0.5, "count": 3, "flag": True}


def test_quantities_are_converted_to_si_once(tmp_path, io_fmus):
    doc = base_doc(io_fmus)
    doc["experiment"] = {"start": "0 s", "stop": "2 min", "step": "500 ms"}
    doc["units"]["src"]["parameters"]["offset"] = "45 mm"  # no unit declared by the FMU: SI value passed
    resolved = ready(write(tmp_path, doc))
    exp = resolved.model.experiment
    assert (exp.start, exp.stop, exp.step) == (0.0, 120.0, 0.5)  # 2 min = 120 s, 500 ms = 0.5 s (exact)
    assert math.isclose(resolved.parameters["src"]["offset"], 0.045, rel_tol=1e-15)  # 45 mm = 0.045 m


def test_expand_variable_orders_by_index(io_fmus):
    from fmpy import read_model_description

    md = read_model_description(str(io_fmus["sink"]))
    assert expand_variable(md, "short[*]") == ["short[1]", "short[2]", "short[3]"]
    assert expand_variable(md, "k") == ["k"]
    with pytest.raises(ValueError, match=r"no vector variables nope\[1..N\]"):
        expand_variable(md, "nope[*]")


def _set(doc, dotted, value):
    doc = copy.deepcopy(doc)
    *parents, last = dotted.split("/")
    node = doc
    for part in parents:
        node = node[part] if not part.isdigit() else node[int(part)]
    if value is DELETE:
        del node[last]
    elif last.isdigit():
        node[int(last)] = value
    else:
        node[last] = value
    return doc


DELETE = object()

# (path in the document, new value, text the single problem must contain)
BAD_CASES = [
    ("experiment/stpo", 1.0, "experiment.stpo: unknown key (allowed here: start, stop, step, step_control, max_steps)"),
    ("experiment/stop", DELETE, "experiment.stop: required key is missing"),
    ("experiment/stop", -1.0, "stop = -1.0 must be greater than start = 0.0"),
    ("experiment/step", "10 T", "expected a time [s]"),
    ("experiment/step", "fast", "is not '<number> <unit>'"),
    ("experiment/step", 0.0, "experiment.step = 0.0: input should be greater than 0"),
    ("experiment/stop", math.inf, "experiment.stop: inf is not a finite number of seconds"),
    ("experiment/start", math.nan, "experiment.start: nan is not a finite number of seconds"),
    ("experiment/step", math.inf, "experiment.step: inf is not a finite number of seconds"),
    # 1e10 steps of 0.1 s: beyond the default limit of 10⁸, refused before anything runs
    ("experiment/stop", 1e9, "(stop − start) / step = 1e+10 macro-steps, more than max_steps = 100000000"),
    ("experiment/max_steps", 5, "(stop − start) / step = 10 macro-steps, more than max_steps = 5"),
    ("experiment/max_steps", 10, None),  # exactly the planned 10 steps: accepted
    ("units/src/fmu", "missing.fmu", "units.src.fmu: no FMU file at"),
    ("units/src/build", "peec", "units.src: give exactly one of `fmu"),
    ("units/src/grid", "10x45", "grid and build_options apply only to built units"),
    ("units/src/parameters/nope", 1.0, "units.src.parameters.nope: 'IoVecSource' has no variable 'nope'"),
    ("units/src/parameters/count", 2.5, "units.src.parameters.count = 2.5: 'count' is an FMI Integer"),
    ("units/src/parameters/flag", 1, "units.src.parameters.flag = 1: 'flag' is an FMI Boolean"),
    ("units/src/parameters/label", 3, "units.src.parameters.label = 3: 'label' is an FMI String"),
    ("units/src/parameters/gain", "2 T", None),  # accepted: no unit declared; checked below separately
    ("units/src/parameters/theta[1]", 1.0, "has causality 'output'"),
    ("connections/0", "src.theta[*] -> snk.nope[*]", "unit 'snk' has no vector variables nope[1..N]"),
    ("connections/0", "src.theta[1] -> snk.k", "snk.k has causality 'parameter', expected 'input'"),
    ("connections/0", "src.theta[*] -> snk.short[*]", "4 source variables but 3 targets"),
    ("connections/0", "src.steps -> snk.theta[1]", "type mismatch, src.steps is Integer but snk.theta[1] is Real"),
    ("connections/0", "src.F[1] -> snk.theta[1]", "src.F[1] has causality 'input', expected 'output'"),
    ("connections/0", "src.theta -> snk.theta", "unit 'src' has no variable 'theta'"),
    ("connections/0", "theta -> snk.theta", 'expected "<unit>.<variable> -> <unit>.<variable>"'),
    ("connections/0", "ghost.x -> snk.theta[1]", "no unit 'ghost'"),
    ("connections/0", "snk.F[*] -> src.F[*]", "input src.F[1] is already driven by connections[0]"),
    ("scheme/kind", "newton", "scheme.kind = 'newton': input should be 'jacobi' or 'gauss_seidel'"),
    ("scheme/order", ["src"], "scheme.order = ['src']: must list each unit exactly once"),
    ("scheme", {"kind": "jacobi", "hold": "interpolate"}, "scheme.hold = 'interpolate' with a non-iterative Jacobi"),
    ("scheme/max_iterations", 5, "scheme.max_iterations = 5: must be 1 with iteration = 'none'"),
    ("scheme/bonds", [{"force": "snk.F", "displacement": "src.x"}], "connections / scheme: "),
    ("experiment/step_control", {"H_min": 1.0}, "experiment.step_control: step: need H_min ≤ H ≤ H_max"),
    ("output", {"variables": ["src.nope"]}, "output.variables[0] = 'src.nope': unit 'src' has no variable 'nope'"),
]


@pytest.mark.parametrize("where, value, expected", BAD_CASES, ids=[c[0] + "=" + repr(c[1])[:20] for c in BAD_CASES])
def test_each_bad_scenario_gives_one_clear_problem(tmp_path, io_fmus, where, value, expected):
    doc = _set(base_doc(io_fmus), where, value)
    if expected is None:
        ready(write(tmp_path, doc))  # must be accepted
        return
    problems = problems_of(tmp_path, doc)
    assert len(problems) == 1, problems
    assert expected in problems[0], problems[0]


@pytest.mark.parametrize("name", ["../../x", "/tmp/x", "a\\b", "a\0b", ".", "..", ""])
def test_a_name_that_is_a_path_is_refused(tmp_path, io_fmus, name):
    # the name is the default run folder results/<name>: "../../x" would write, and clear checkpoints/, elsewhere
    doc = base_doc(io_fmus)
    doc["name"] = name
    problems = problems_of(tmp_path, doc)
    assert len(problems) == 1, problems
    assert f"name: {name!r} " in problems[0], problems[0]


def test_a_file_name_that_is_no_folder_name_is_refused(tmp_path, io_fmus):
    doc = base_doc(io_fmus)
    del doc["name"]
    path = write(tmp_path, doc, "..toml")  # its stem is "."
    with pytest.raises(ScenarioError, match=r"name \(from the file name\): '\.' is not a folder name"):
        load_scenario(path)


def test_a_stop_time_beyond_the_float_range_is_refused(tmp_path, io_fmus):
    # TOML's 1e400 reads as inf: a run to it would never end
    path = write(tmp_path, base_doc(io_fmus))
    path.write_text(path.read_text().replace("stop = 1.0", "stop = 1e400"))
    with pytest.raises(ScenarioError, match="experiment.stop: inf is not a finite number of seconds"):
        load_scenario(path)


def test_the_step_limit_is_overridable(tmp_path, io_fmus):
    doc = base_doc(io_fmus)
    doc["experiment"]["stop"] = 1e9  # 10¹⁰ steps
    resolved = load_scenario(write(tmp_path, doc), ["experiment.max_steps=20000000000"])
    assert resolved.model.experiment.max_steps == 2 * 10**10


def test_several_problems_are_collected_into_one_error(tmp_path, io_fmus):
    doc = base_doc(io_fmus)
    doc["connections"] = ["src.theta[*] -> snk.nope[*]", "src.F[1] -> snk.theta[1]"]
    doc["units"]["snk"]["parameters"]["ghost"] = 1.0
    problems = problems_of(tmp_path, doc)
    assert len(problems) == 3, problems
    assert "3 problem(s)" in str(ScenarioError(problems))


# ---------------------------------------------------------------------------------------------- load, then prepare


@pytest.fixture
def nothing_built(monkeypatch):
    """Builders, FMU readers and instantiation that fail the test if loading a scenario calls them."""
    import fmpy

    from rebcosim.master import registry, units

    def forbidden(what):
        def call(*args, **kwargs):
            raise AssertionError(f"load_scenario called {what}")

        return call

    for name, kind in registry.unit_kinds().items():  # the registered builders (entry points)
        monkeypatch.setattr(kind, "build", forbidden(f"the build of {name} units"))
    for module, name in ((registry, "fmu_file"), (fmpy, "read_model_description")):
        monkeypatch.setattr(module, name, forbidden(f"{module.__name__}.{name}"))
    monkeypatch.setattr(units.Unit, "__init__", forbidden("Unit(...)"))
    return monkeypatch


def test_loading_builds_and_loads_nothing(tmp_path, io_fmus, nothing_built):
    doc = base_doc(io_fmus)
    doc["units"]["src"]["fmu"] = "not_built_yet.fmu"  # does not exist (yet)
    doc["units"]["osc"] = {"build": "oscillator.mass", "parameters": {"m": 2.0}}
    doc["units"]["em"] = {"build": "peec", "grid": "2x3"}
    doc["scheme"]["order"] = ["src", "snk", "osc", "em"]
    resolved = load_scenario(write(tmp_path, doc), ["scheme.iteration=tolerance"])
    assert resolved.name == "io" and set(resolved.model.units) == {"src", "snk", "osc", "em"}
    assert resolved.scheme.order == ("src", "snk", "osc", "em") and resolved.scheme.max_iterations == 10
    assert resolved.step.H == 0.1 and resolved.step.H_min == 0.1  # fixed step: H_min defaults to H
    assert resolved.to_toml().count(str((tmp_path / "not_built_yet.fmu").resolve())) == 1  # a run folder's copy


def test_prepare_reports_what_loading_left_to_it(tmp_path, io_fmus, monkeypatch):
    from rebcosim.master import registry

    def failing_build(variant, grid, options, cache_dir):
        raise RuntimeError(f"peec ({grid}): the build failed")

    monkeypatch.setattr(registry.unit_kinds()["peec"], "build", failing_build)
    doc = base_doc(io_fmus)
    doc["units"]["src"]["fmu"] = "not_built_yet.fmu"
    doc["units"]["em"] = {"build": "peec", "grid": "2x3"}
    doc["scheme"]["order"] = ["src", "snk", "em"]
    path = write(tmp_path, doc)
    resolved = load_scenario(path, ["units.snk.parameters.k=x"])  # a String for a Real: only its FMU can tell
    with pytest.raises(ScenarioError) as info:
        prepare(resolved)
    where = str(path.resolve())
    assert info.value.problems == [
        f"{where}: units.src.fmu: no FMU file at {(tmp_path / 'not_built_yet.fmu').resolve()}",
        f"{where}: units.em.build: peec (2x3): the build failed",
        f"{where}: units.snk.parameters.k: 'x' is not '<number> <unit>' (e.g. '45 mm', '1 T/min', '18 deg') "
        "(from --set units.snk.parameters.k=x)",
    ]
    prepared = prepare(ready(write(tmp_path, base_doc(io_fmus), "ok.toml")))
    assert prepare(prepared) is prepared  # prepared once: run_scenario and build_simulation take either


def test_missing_and_broken_files(tmp_path):
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(tmp_path / "absent.toml")
    (tmp_path / "bad.toml").write_text("[experiment\nstop = 1")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(tmp_path / "bad.toml")
    (tmp_path / "fake.fmu").write_text("not a zip")
    doc = {"experiment": {"stop": 1.0, "step": 0.1}, "units": {"a": {"fmu": "fake.fmu"}}}
    problems = problems_of(tmp_path, doc)
    assert len(problems) == 1 and "is not an FMU" in problems[0]


# ---------------------------------------------------------------------------------------------- --set


def test_set_parses_typed_values():
    doc = parse_overrides(
        [
            "experiment.stop=2.5",
            "experiment.step=1e-3",
            "scheme.max_iterations=7",
            "output.log=false",
            'output.variables=["src.theta[*]"]',
            "scheme.kind=gauss_seidel",  # not a TOML value: taken as the bare string
            "experiment.stop=10 min",  # later assignment wins, bare string with a unit
            'units.src.parameters."spring.c"=3',
        ]
    )
    assert doc["experiment"] == {"stop": "10 min", "step": 1e-3}
    assert doc["scheme"] == {"max_iterations": 7, "kind": "gauss_seidel"}
    assert doc["output"] == {"log": False, "variables": ["src.theta[*]"]}
    assert doc["units"]["src"]["parameters"] == {"spring.c": 3}


@pytest.mark.parametrize("text", ["experiment.stop", "=3", "a..b=1", "a b=1"])
def test_set_rejects_malformed_assignments(text):
    with pytest.raises(ScenarioError, match="--set"):
        parse_overrides([text])


def test_set_overrides_and_its_errors_name_the_key(tmp_path, io_fmus):
    path = write(tmp_path, base_doc(io_fmus))
    resolved = ready(path, ["experiment.stop=3", "units.snk.parameters.k=5", "scheme.kind=jacobi"])
    assert resolved.model.experiment.stop == 3.0
    assert resolved.parameters["snk"]["k"] == 5.0
    assert resolved.model.scheme.kind == "jacobi"
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, ["experiment.stop=soon"])
    (problem,) = info.value.problems
    assert "experiment.stop: 'soon' is not '<number> <unit>'" in problem
    assert "expected a time [s]" in problem
    with pytest.raises(ScenarioError, match="scheme.knd: unknown key"):
        load_scenario(path, ["scheme.knd=jacobi"])


def test_apply_overrides_leaves_the_original_alone():
    doc = {"experiment": {"stop": 1.0}}
    out = apply_overrides(doc, ["experiment.stop=2"])
    assert doc == {"experiment": {"stop": 1.0}} and out == {"experiment": {"stop": 2}}


# ---------------------------------------------------------------------------------------------- property-based

_values = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-5, 5),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
    st.lists(st.text(max_size=6), max_size=3),
    st.dictionaries(st.text(max_size=6), st.integers(), max_size=2),
)
_paths = st.sampled_from(
    [
        "experiment/start",
        "experiment/stop",
        "experiment/step",
        "experiment/step_control",
        "experiment/bogus",
        "units",
        "units/src",
        "units/src/fmu",
        "units/src/parameters",
        "units/src/parameters/gain",
        "units/snk/build",
        "connections",
        "connections/0",
        "scheme",
        "scheme/kind",
        "scheme/order",
        "scheme/convergence",
        "scheme/acceleration/relaxation",
        "output/variables",
        "output/every",
        "name",
        "extra",
    ]
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(mutations=st.lists(st.tuples(_paths, _values), min_size=1, max_size=3))
def test_mutated_scenarios_fail_only_with_scenario_error(io_fmus, mutations):
    doc = base_doc(io_fmus)
    for where, value in mutations:
        try:
            doc = _set(doc, where, DELETE if value is None else value)
        except (KeyError, IndexError, TypeError):
            continue  # the path no longer exists in this mutated document
    try:
        prepare(resolve(doc, Path("/tmp/mutated.toml")))
    except ScenarioError as exc:
        assert exc.problems and all(p.startswith("/tmp/mutated.toml: ") for p in exc.problems)


# ---------------------------------------------------------------------------------------------- docs


def test_committed_key_table_matches_the_schema():
    committed = (ROOT / "docs" / "scenarios.md").read_text(encoding="utf-8")
    assert committed == schema_table(), "regenerate: python -m rebcosim.master.scenario --docs > docs/scenarios.md"


def test_shipped_scenarios_are_valid():
    for path in sorted((ROOT / "scenarios").glob("*.toml")):
        load_scenario(path)  # validated without building anything (test_loading_builds_and_loads_nothing)


@pytest.mark.slow
def test_shipped_scenarios_prepare():
    # their FMUs built (or taken from the cache) and instantiated together: every port they name exists
    for path in sorted((ROOT / "scenarios").glob("*.toml")):
        ready(path)


def test_schema_sections_are_the_drivers_configs():
    # the driver's configs declare the defaults (master/config.py); the schema reads them, so they cannot differ.
    # What is left to keep in step is which keys there are: a section holds its config's keys.
    from dataclasses import fields

    from rebcosim.master.config import AccelerationConfig, ConvergenceConfig, SchemeConfig, StepConfig
    from rebcosim.master.scenario import Acceleration, Convergence, Scheme, StepControl

    for schema, config, besides in (
        (Convergence, ConvergenceConfig, set()),
        (Acceleration, AccelerationConfig, set()),
        (StepControl, StepConfig, {"H"}),  # H is experiment.step
        (Scheme, SchemeConfig, set()),
    ):
        keys = {f.name for f in fields(config)} - besides
        assert set(schema.model_fields) == keys, schema.__name__
        defaults = {f.name: f.default for f in fields(config)}
        for name, info in schema.model_fields.items():
            if info.default is not None and info.default_factory is None:  # None: a default the scenario derives
                assert info.default == defaults[name], f"{schema.__name__}.{name}"


def test_output_patterns_select_units_and_vectors(tmp_path, io_fmus):
    doc = base_doc(io_fmus)
    doc["output"] = {"variables": ["src.*", "snk.F[*]", "snk.x[2]"]}
    resolved = ready(write(tmp_path, doc))
    got = {(r.unit, r.name, r.vars) for r in resolved.recorded}
    assert got == {
        ("src", "theta", tuple(f"theta[{i}]" for i in range(1, 5))),
        ("src", "energy", ("energy",)),
        ("src", "steps", ("steps",)),
        ("snk", "F", tuple(f"F[{i}]" for i in range(1, 5))),
        ("snk", "x[2]", ("x[2]",)),
    }


def _with_units(src: Path, dst: Path, units: dict[str, str]) -> Path:
    """A copy of an FMU whose Real variables ``units`` declare an FMI unit (UnitDefinitions added)."""
    import zipfile
    from xml.etree import ElementTree as ET

    with zipfile.ZipFile(src) as z:
        members = {i.filename: z.read(i.filename) for i in z.infolist()}
    root = ET.fromstring(members["modelDescription.xml"])
    definitions = ET.Element("UnitDefinitions")
    for name in sorted(set(units.values())):
        ET.SubElement(definitions, "Unit", {"name": name})
    root.insert(list(root).index(root.find("LogCategories")), definitions)
    for variable in root.find("ModelVariables"):
        if variable.get("name") in units:
            variable.find("Real").set("unit", units[variable.get("name")])
    members["modelDescription.xml"] = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
    with zipfile.ZipFile(dst, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)
    return dst


def test_parameters_are_converted_to_the_unit_the_fmu_declares(tmp_path, io_fmus):
    fmu = _with_units(io_fmus["source"], tmp_path / "units.fmu", {"offset": "mm", "gain": "rad"})
    doc = base_doc(io_fmus)
    doc["units"]["src"] = {"fmu": str(fmu), "parameters": {"offset": "4.5 cm", "gain": "18 deg", "omega": 2.0}}
    params = ready(write(tmp_path, doc)).parameters["src"]
    assert params["offset"] == 45.0  # 4.5 cm in the FMU's declared mm (4.5 · 1e-2 m · 1e3 mm/m, exact here)
    assert math.isclose(params["gain"], math.pi / 10, rel_tol=1e-15)  # 18° = π/10 rad
    assert params["omega"] == 2.0  # a plain number goes to the FMU as written
    doc["units"]["src"]["parameters"] = {"gain": "5 T"}
    (problem,) = problems_of(tmp_path, doc)
    assert "units.src.parameters.gain = '5 T': the FMU declares 'gain' in rad, expected an angle [rad]" in problem


@given(number=st.floats(min_value=-1e6, max_value=1e6, allow_nan=False), unit=st.sampled_from(["mm", "um", "km", "ms"]))
def test_quantity_strings_convert_like_the_definition(number, unit):
    from rebcosim.master.quantities import _DEFINITIONS, to_si

    multiplier, divisor, si_unit = _DEFINITIONS[unit]
    # the text round-trips the number exactly (repr), then one multiply and one divide: correctly rounded each
    assert to_si(f"{number!r} {unit}", si_unit) == number * multiplier / divisor
