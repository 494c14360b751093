"""Preparing a resolved scenario: its FMUs built or found, their model descriptions read, everything that names a
variable checked against them, and the units instantiated once together.

:func:`rebcosim.master.scenario.load_scenario` validates and binds a scenario without touching an FMU;
:func:`prepare` is the step that does, and what it finds is a :class:`Prepared` scenario, the form the runner,
the recorder, the SSP export and the studies take:

1. each ``[units.<name>]`` is turned into an FMU file (:mod:`rebcosim.master.registry`: a path on disk, or a unit
   this project builds, cached by its build inputs) and its model description is read and checked (FMI 2.0
   co-simulation, a binary for this platform);
2. parameters, connections and recorded outputs are checked against the model descriptions: the variable
   exists, the causality fits (output → input), the types agree, a start value lies in the declared range.
   Vector ports are written ``theta[*]`` and expand to ``theta[1] … theta[N]`` in index order;
3. the units are instantiated once together, so that the driver checks what needs them all (algebraic loops,
   power bonds, the ports' types).

Every problem is collected into one list and raised once as :class:`~rebcosim.master.scenario.ScenarioError`,
with the wording :func:`~rebcosim.master.scenario.load_scenario` uses (file, key, expectation).

>>> from rebcosim.master.scenario import SCENARIO_DIR, load_scenario
>>> resolved = load_scenario(SCENARIO_DIR / "oscillator.toml")  # validated; nothing built yet
>>> prepared = prepare(resolved)  # doctest: +SKIP
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .quantities import BASE_EXPONENTS, UNITS, base_exponents, describe, describe_exponents, from_si, parse_quantity
from .scenario import ResolvedScenario, ScenarioModel, split_connection
from .units import split_structured


@dataclass
class Prepared:
    """A scenario ready to run: the :class:`ResolvedScenario`, its FMU files and model descriptions, the checked
    parameters (in the units the FMUs declare), the expanded connections and the recorded outputs.

    The resolved scenario's ``path``, ``name``, ``model``, ``scheme`` and ``step`` read through.
    """

    scenario: ResolvedScenario
    fmu_paths: dict[str, Path]
    model_descriptions: dict[str, Any]
    connections: list  # of rebcosim.master.config.Connection
    recorded: list[Recorded]
    parameters: dict[str, dict[str, float | int | bool | str]] = field(default_factory=dict)

    @property
    def path(self) -> Path | None:
        return self.scenario.path

    @property
    def name(self) -> str:
        return self.scenario.name

    @property
    def model(self) -> ScenarioModel:
        return self.scenario.model

    @property
    def scheme(self):
        return self.scenario.scheme

    @property
    def step(self):
        return self.scenario.step

    def document(self) -> dict:
        """The resolved scenario as a plain dict (SI numbers, defaults filled in), e.g. for the results file."""
        return self.scenario.document()

    def to_toml(self) -> str:
        """The resolved scenario as TOML, with the FMU paths found: a run folder can re-run it."""
        return self.scenario.to_toml(self.fmu_paths)


def prepare(scenario: ResolvedScenario | Prepared, cache_dir: Path | None = None) -> Prepared:
    """Build or find a resolved scenario's FMUs, check it against their model descriptions and instantiate the
    units once together; a :class:`Prepared` scenario is returned as it is.

    Parameters
    ----------
    scenario : ResolvedScenario | Prepared — from :func:`~rebcosim.master.scenario.load_scenario`
    cache_dir : Path | None — where built units are cached (default: the registry's cache)

    Raises :class:`~rebcosim.master.scenario.ScenarioError` listing every problem, each prefixed with the file name
    (and naming the ``--set`` override that set its key).
    """
    if isinstance(scenario, Prepared):
        return scenario
    model, problems = scenario.model, []
    fmu_paths, descriptions = _resolve_units(model, scenario.base_dir, problems, cache_dir)
    parameters = _resolve_parameters(model, descriptions, problems)
    connections = _resolve_connections(model, descriptions, problems)
    recorded = _resolve_recorded(model, descriptions, problems)
    if not problems:
        _check_coupling(fmu_paths, parameters, connections, scenario.scheme, problems)
    if problems:
        raise scenario.blame(problems) from None
    return Prepared(scenario, fmu_paths, descriptions, connections, recorded, parameters)


@dataclass(frozen=True)
class Recorded:
    """One recorded dataset: a scalar output (``vars`` of length 1, ``vector`` False) or a vector port."""

    unit: str
    name: str  # dataset name inside the unit's group: "x1" or "theta"
    vars: tuple[str, ...]
    vector: bool
    kind: str = "Real"  # the variables' FMI type: Real, Integer, Enumeration, Boolean or String


def vector_members(model_description, base: str) -> list[str]:
    """The variables ``base[1] … base[N]`` of a model description, in index order (1-based, FMI structured names).

    Raises ``ValueError`` when none exist or the indices are not 1…N without gaps.
    """
    found = {}
    for variable in model_description.modelVariables:
        parts = split_structured(variable.name)
        if parts and parts[0] == base:
            found[parts[1]] = variable.name
    if not found:
        raise ValueError(f"no vector variables {base}[1..N]")
    indices = sorted(found)
    if indices != list(range(1, len(indices) + 1)):
        raise ValueError(f"{base}[…] indices are not 1..{len(indices)} without gaps")
    return [found[i] for i in indices]


def expand_variable(model_description, name: str) -> list[str]:
    """``theta[*]`` → ``["theta[1]", …]``; a plain name → ``[name]`` (existence is checked by the caller)."""
    if name.endswith("[*]"):
        return vector_members(model_description, name[:-3])
    return [name]


_FMI_TYPES = {"Real": (float, int), "Integer": (int,), "Enumeration": (int,), "Boolean": (bool,), "String": (str,)}


def _check_parameter(variable, value, key: str, unit_definitions=()) -> tuple[Any, str | None]:
    """Convert a parameter value to what the variable takes and check it against the variable's declared range
    (min/max, an enumeration's items); return (value, problem or None).

    A Real value with a unit is checked against the declared unit: by our own table (:data:`UNITS`), else by the
    BaseUnit exponents of the FMU's UnitDefinitions (FMI 2.0 §2.2.2), and converted to the declared unit."""
    value, problem = _convert_parameter(variable, value, key, unit_definitions)
    return value, problem or _range_problem(variable, value, key)


def _declared(variable, attribute: str):
    """An attribute of a variable, else of its declared type (fmpy leaves unset ones None)."""
    found = getattr(variable, attribute, None)
    if found is None and variable.declaredType is not None:
        found = getattr(variable.declaredType, attribute, None)
    return found


def _range_problem(variable, value, key: str) -> str | None:
    if variable.type == "Enumeration" and variable.declaredType is not None and isinstance(value, int):
        items = {int(item.value): item.name for item in variable.declaredType.items}
        if items and value not in items:
            listed = ", ".join(f"{v} ({n})" for v, n in sorted(items.items()))
            return f"{key} = {value!r}: not a value of the enumeration {variable.declaredType.name} ({listed})"
    if variable.type not in ("Real", "Integer", "Enumeration") or isinstance(value, (bool, str)):
        return None
    low, high = _declared(variable, "min"), _declared(variable, "max")
    low, high = (None if low is None else float(low)), (None if high is None else float(high))
    if (low is not None and value < low) or (high is not None and value > high):
        unit = _declared(variable, "unit")
        bounds = f"[{'-inf' if low is None else f'{low:g}'}, {'inf' if high is None else f'{high:g}'}]"
        return f"{key} = {value!r}: outside the range {bounds}{f' {unit}' if unit else ''} the FMU declares for it"
    return None


def _convert_parameter(variable, value, key: str, unit_definitions) -> tuple[Any, str | None]:
    if variable.causality not in ("parameter", "input") or variable.variability == "constant":
        return (
            value,
            f"{key}: {variable.name!r} has causality {variable.causality!r} and variability "
            f"{variable.variability!r}; only parameters and inputs can be given a start value",
        )
    if variable.type == "Real" and isinstance(value, str):
        try:
            si_value, si_unit = parse_quantity(value)
        except ValueError as exc:
            return value, f"{key}: {exc}"
        declared = getattr(variable, "unit", None) or (variable.declaredType.unit if variable.declaredType else None)
        if declared in UNITS:
            declared_si = UNITS[declared][1]
            if declared_si != si_unit:
                return (
                    value,
                    f"{key} = {value!r}: the FMU declares {variable.name!r} in {declared}, "
                    f"expected {describe(declared_si)}",
                )
            return from_si(si_value, declared), None
        definition = next((u for u in unit_definitions if u.name == declared), None)
        if definition is not None and definition.baseUnit is not None:
            base = definition.baseUnit
            exponents = base_exponents(base)
            if exponents != BASE_EXPONENTS.get(si_unit):
                return (
                    value,
                    f"{key} = {value!r}: the FMU declares {variable.name!r} in {declared} "
                    f"({describe_exponents(exponents)} by its UnitDefinitions), but {value!r} is "
                    f"{describe(si_unit)} ({describe_exponents(BASE_EXPONENTS[si_unit])})",
                )
            return (si_value - float(base.offset or 0.0)) / float(base.factor or 1.0), None
        return si_value, None
    expected = _FMI_TYPES.get(variable.type, ())
    ok = isinstance(value, expected) and not (isinstance(value, bool) and bool not in expected)
    if not ok:
        return (
            value,
            f"{key} = {value!r}: {variable.name!r} is an FMI {variable.type}, expected "
            f"{' or '.join(t.__name__ for t in expected)}",
        )
    return (float(value) if variable.type == "Real" else value), None


def _resolve_units(model: ScenarioModel, base_dir: Path, problems: list[str], cache_dir: Path | None):
    from fmpy import read_model_description

    from .archive import binary_problems
    from .registry import RegistryError, resolve_unit

    paths, descriptions = {}, {}
    for name, spec in model.units.items():
        try:
            paths[name] = resolve_unit(spec, base_dir, cache_dir=cache_dir)
        except RegistryError as exc:
            problems.append(f"units.{name}.{'fmu' if spec.fmu else 'build'}: {exc}")
            continue
        try:
            md = read_model_description(str(paths[name]))
        except Exception as exc:  # fmpy raises bare Exception / lxml / zipfile errors for a broken FMU
            problems.append(f"units.{name}.fmu: {paths[name]} is not a readable FMU ({exc})")
            continue
        if md.fmiVersion != "2.0" or md.coSimulation is None:
            problems.append(
                f"units.{name}: {paths[name].name} is FMI {md.fmiVersion} "
                f"{'without' if md.coSimulation is None else 'with'} co-simulation; expected an "
                "FMI 2.0 co-simulation FMU"
            )
            continue
        bad = binary_problems(paths[name], md.coSimulation.modelIdentifier)
        problems += [f"units.{name}.{'fmu' if spec.fmu else 'build'}: {paths[name].name}: {p}" for p in bad]
        if bad:
            continue
        descriptions[name] = md
    return paths, descriptions


def _named_variables(md, unit: str, var: str, where: str, problems: list[str]):
    """The names ``var`` stands for in ``unit``'s model description (a name, or ``F[*]`` for the vector) and the
    description's variables by name; None, with the problem appended under ``where``, when ``var`` names no
    variable there or one the description lacks."""
    try:
        names = expand_variable(md, var)
    except ValueError as exc:
        problems.append(f"{where}: unit {unit!r} has {exc}")
        return None
    variables = _variables(md)
    bad = [n for n in names if n not in variables]
    if bad:
        problems.append(f"{where}: unit {unit!r} has no variable {bad[0]!r}")
        return None
    return names, variables


def _variables(md) -> dict[str, Any]:
    return {v.name: v for v in md.modelVariables}


def _resolve_parameters(model, descriptions, problems):
    resolved = {}
    for name, spec in model.units.items():
        if name not in descriptions:
            continue
        variables = _variables(descriptions[name])
        resolved[name] = {}
        for pname, value in spec.parameters.items():
            key = f"units.{name}.parameters.{pname}"
            if pname not in variables:
                problems.append(f"{key}: {descriptions[name].modelName!r} has no variable {pname!r}")
                continue
            value, problem = _check_parameter(variables[pname], value, key, descriptions[name].unitDefinitions)
            if problem:
                problems.append(problem)
            else:
                resolved[name][pname] = value
    return resolved


def _resolve_connections(model, descriptions, problems):
    from .config import Connection

    connections, driven = [], {}
    for index, text in enumerate(model.connections):
        key = f"connections[{index}]"
        try:
            (su, sv), (tu, tv) = split_connection(text)
        except ValueError as exc:
            problems.append(f"{key}: {exc}")
            continue
        sides = []
        for unit, var, causality in ((su, sv, "output"), (tu, tv, "input")):
            if unit not in model.units:
                problems.append(f"{key} = {text!r}: no unit {unit!r} (units: {', '.join(model.units)})")
                break
            if unit not in descriptions:
                break  # its FMU could not be resolved: already reported
            found = _named_variables(descriptions[unit], unit, var, f"{key} = {text!r}", problems)
            if found is None:
                break
            names, variables = found
            wrong = [variables[n] for n in names if variables[n].causality != causality]
            if wrong:
                problems.append(
                    f"{key} = {text!r}: {unit}.{wrong[0].name} has causality {wrong[0].causality!r}, "
                    f"expected {causality!r} (connections go output -> input)"
                )
                break
            sides.append((unit, names, [variables[n].type for n in names]))
        if len(sides) != 2:
            continue
        (su, snames, stypes), (tu, tnames, ttypes) = sides
        if len(snames) != len(tnames):
            problems.append(f"{key} = {text!r}: {len(snames)} source variables but {len(tnames)} targets")
            continue
        mismatch = [(s, t, a, b) for s, t, a, b in zip(snames, tnames, stypes, ttypes, strict=True) if a != b]
        if mismatch:
            s, t, a, b = mismatch[0]
            problems.append(f"{key} = {text!r}: type mismatch, {su}.{s} is {a} but {tu}.{t} is {b}")
            continue
        if su == tu:
            problems.append(f"{key} = {text!r}: a unit cannot feed itself")
            continue
        for t in tnames:
            if (tu, t) in driven:
                problems.append(f"{key} = {text!r}: input {tu}.{t} is already driven by connections[{driven[tu, t]}]")
                break
            driven[tu, t] = index
        else:
            connections.append(Connection(su, tuple(snames), tu, tuple(tnames)))
    return connections


def _check_coupling(fmu_paths, parameters, connections, scheme, problems) -> None:
    """Let the driver check what needs the units together: algebraic loops, power bonds, Real-only ports."""
    from .errors import ConfigError
    from .schemes import CouplingGraph, make_scheme
    from .units import Unit

    try:
        units = {name: Unit(name, path, parameters.get(name, {})) for name, path in fmu_paths.items()}
        make_scheme(CouplingGraph(units, connections), scheme)
    except ConfigError as exc:
        problems.append(f"connections / scheme: {exc}")


def _group_outputs(unit: str, kinds: dict[str, str]) -> list[Recorded]:
    """Group ``x[1] … x[N]`` of one FMI type into one vector dataset; every other output is a scalar dataset.

    ``kinds``: the outputs' FMI types by name."""
    groups: dict[str, list[tuple[int, str]]] = {}
    recorded = []
    for name, kind in kinds.items():
        parts = split_structured(name)
        if parts:
            groups.setdefault(parts[0], []).append((parts[1], name))
        else:
            recorded.append(Recorded(unit, name, (name,), False, kind))
    for base, members in groups.items():
        members.sort()
        if len({kinds[n] for _, n in members}) == 1:
            recorded.append(Recorded(unit, base, tuple(n for _, n in members), True, kinds[members[0][1]]))
        else:  # a vector of mixed types: each element on its own
            recorded += [Recorded(unit, n, (n,), False, kinds[n]) for _, n in members]
    return recorded


def _resolve_recorded(model, descriptions, problems):
    def outputs(md):
        return {v.name: v.type for v in md.modelVariables if v.causality == "output"}

    if model.output.variables is None:
        return [r for name, md in descriptions.items() for r in _group_outputs(name, outputs(md))]
    recorded = []
    for index, text in enumerate(model.output.variables):
        key = f"output.variables[{index}] = {text!r}"
        unit, dot, var = text.partition(".")
        if not dot or unit not in model.units:
            problems.append(f"{key}: expected `unit.variable` with a unit of [units] ({', '.join(model.units)})")
            continue
        if unit not in descriptions:
            continue
        md = descriptions[unit]
        if var == "*":
            recorded += _group_outputs(unit, outputs(md))
            continue
        found = _named_variables(md, unit, var, key, problems)
        if found is None:
            continue
        names, variables = found
        kinds = sorted({variables[n].type for n in names})
        if len(kinds) > 1:
            problems.append(f"{key}: the variables are of several FMI types ({', '.join(kinds)}); name them one by one")
            continue
        vector = var.endswith("[*]")
        recorded.append(Recorded(unit, var[:-3] if vector else var, tuple(names), vector, kinds[0]))
    return recorded
