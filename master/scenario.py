"""Scenario files: the TOML schema, its validation, ``--set`` overrides and vector-connection expansion.

A scenario is a TOML file with the sections ``experiment``, ``units``, ``connections``, ``scheme`` and
``output`` (every key, its type, default and meaning: docs/scenarios.md, generated from this schema by
:func:`schema_table`). Loading one (:func:`load_scenario`) goes through three stages, and every problem
found on the way is collected into one list and raised once as :class:`ScenarioError`:

1. the TOML text is parsed and ``--set section.key=value`` overrides are merged in (:func:`apply_overrides`);
2. the document is checked against the schema (pydantic models below, unknown keys rejected); quantities
   written with a unit (``"45 mm"``, ``"1 T/min"``, ``"18 deg"``) are converted to SI here, once
   (:mod:`rebcosim.master.quantities`);
3. the units are resolved to FMU files (:mod:`rebcosim.master.registry`) and everything that refers to a
   variable — parameters, connections, recorded outputs — is checked against the FMUs' model descriptions:
   the variable exists, the causality fits (output → input), the types agree. Vector ports are written
   ``theta[*]`` and expand to ``theta[1] … theta[N]`` in index order.

The result, :class:`ResolvedScenario`, carries the validated document (SI numbers), the FMU paths and the
expanded connections in the form the driver takes (:class:`rebcosim.master.cosim.Connection`).

>>> doc = parse_overrides(["experiment.stop=2.5", "scheme.kind=gauss_seidel", 'units.s1.parameters."c.k"=3'])
>>> doc["experiment"], doc["scheme"], doc["units"]["s1"]["parameters"]
({'stop': 2.5}, {'kind': 'gauss_seidel'}, {'c.k': 3})
>>> split_connection("sph.theta[*] -> peec.theta[*]")
(('sph', 'theta[*]'), ('peec', 'theta[*]'))
"""

from __future__ import annotations

import copy
import json
import math
import re
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, field_validator, model_validator

from .quantities import (
    BASE_EXPONENTS,
    UNITS,
    base_exponents,
    describe,
    describe_exponents,
    from_si,
    parse_quantity,
    to_si,
)

try:  # Python ≥ 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

#: The scenario a bare ``rebcosim run`` runs.
SCENARIO_DIR = Path(__file__).resolve().parents[1] / "scenarios"
DEFAULT_SCENARIO = SCENARIO_DIR / "quick.toml"


class ScenarioError(ValueError):
    """A scenario is invalid. ``problems`` lists every problem found, each naming the file, key and expectation."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        head = f"{len(self.problems)} problem(s) in the scenario:" if len(self.problems) > 1 else "invalid scenario:"
        super().__init__(head + "".join(f"\n  - {p}" for p in self.problems))


# ------------------------------------------------------------------------------------------------ schema


def _quantity(si_unit: str):
    """A float field that also accepts ``"<number> <unit>"`` and converts it to ``si_unit`` once, on load."""

    def convert(value):
        if isinstance(value, str):
            return to_si(value, si_unit)
        if isinstance(value, bool):
            raise ValueError(f"expected {describe(si_unit)}, got the boolean {value!r}")
        return value

    return Annotated[float, BeforeValidator(convert), Field(json_schema_extra={"si_unit": si_unit})]


Time = _quantity("s")
ParameterValue = float | int | bool | str
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_CONNECTION = re.compile(r"^\s*([^\s.]+)\.(\S+)\s*->\s*([^\s.]+)\.(\S+)\s*$")
#: the unit kinds this project builds (registry.py) besides the test FMUs ``oscillator.<name>``
BUILT_KINDS = ("peec", "sph")


class Section(BaseModel):
    """A scenario table: unknown keys are errors, values are checked on assignment too."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class StepControl(Section):
    """``[experiment.step_control]``: fixed macro-step, or adaptive by step doubling (Richardson error).

    Keys and defaults are those of :class:`rebcosim.master.config.StepConfig` (a test keeps them equal).
    """

    mode: Literal["fixed", "adaptive"] = Field(
        "fixed", description="`fixed`: H = experiment.step (cut only on failure); `adaptive`: step doubling"
    )
    H_start: Time | None = Field(
        None,
        gt=0,
        description="first macro-step [s]; a fixed step then grows with the time since the start (H_start, "
        "H_start, 2·H_start, 4·H_start, … up to H). Default: H",
    )
    H_min: Time | None = Field(
        None,
        gt=0,
        description="smallest macro-step [s]; below it the run aborts. Default: H (fixed), H·1e-6 (adaptive)",
    )
    H_max: Time | None = Field(None, gt=0, description="largest macro-step [s]. Default: H (fixed), H·1e3 (adaptive)")
    abs_tol: float = Field(1e-6, gt=0, description="absolute tolerance of the step-doubling error (WRMS)")
    rel_tol: float = Field(1e-4, ge=0, description="relative tolerance of the step-doubling error (WRMS)")
    safety: float = Field(0.9, gt=0, le=1, description="safety factor of the step-size update (Hairer–Wanner's 0.9)")
    factor_min: float = Field(0.2, gt=0, lt=1, description="smallest factor H shrinks by after a rejected step")
    factor_max: float = Field(2.0, ge=1, description="largest factor H grows by per accepted step")
    cut_factor: float = Field(0.5, gt=0, lt=1, description="factor H is cut by on fmi2Discard, error or no convergence")
    order: int = Field(0, ge=0, description="order p of the error estimate; 0: from the hold (1 ZOH, 2 otherwise)")


#: default of ``experiment.max_steps``: 10⁸ macro-steps run for days at the master's ~50 µs per step alone
MAX_STEPS = 10**8


class Experiment(Section):
    """``[experiment]``: the time span and the macro-step."""

    start: Time = Field(0.0, description="start time [s]; a finite number")
    stop: Time = Field(description="stop time [s]; a finite number > start")
    step: Time = Field(gt=0, description="macro-step H [s] (the initial H when step_control.mode = adaptive)")
    step_control: StepControl = Field(default_factory=StepControl, description="see [experiment.step_control]")
    max_steps: int = Field(
        MAX_STEPS,
        ge=1,
        description="most accepted macro-steps a run may take: (stop − start)/step beyond it is refused before "
        "the run starts, and a run whose steps are cut or adapted down to it stops there",
    )

    @field_validator("start", "stop", "step")
    @classmethod
    def _finite(cls, value):
        if not math.isfinite(value):  # TOML's inf and nan, and 1e400 (a float too large: inf)
            raise ValueError(f"{value!r} is not a finite number of seconds (a number beyond ±1.8e308 reads as inf)")
        return value

    @model_validator(mode="after")
    def _ordered(self):
        if not self.stop > self.start:
            raise ValueError(f"stop = {self.stop} must be greater than start = {self.start}")
        steps = (self.stop - self.start) / self.step
        if steps > self.max_steps:
            raise ValueError(
                f"(stop − start) / step = {steps:.3g} macro-steps, more than max_steps = {self.max_steps}; "
                "take a larger experiment.step or raise experiment.max_steps"
            )
        return self


class UnitSpec(Section):
    """``[units.<name>]``: one FMU instance, either an FMU file or a unit this project builds."""

    fmu: str | None = Field(
        None,
        description="path of an FMI 2.0 co-simulation FMU (relative to the scenario file); exactly one of fmu / build",
    )
    build: str | None = Field(
        None,
        description="a unit this project builds: `peec`, `sph`, or `oscillator.<name>` "
        "(the test FMUs of master/testing)",
    )
    grid: str | None = Field(
        None,
        description="coupling grid `NWxNL` of a built peec/sph unit (structural: one "
        "FMU per grid); default `10x45` (docs/design.md §3.1)",
    )
    build_options: dict[str, ParameterValue] = Field(
        default_factory=dict,
        description="structural options passed to the builder (baked into the FMU; cached by value)",
    )
    parameters: dict[str, ParameterValue] = Field(
        default_factory=dict,
        description='start values set at instantiation; Real ones may carry a unit (`"45 mm"`). Each is checked '
        "against the variable's declared min/max and, for an Enumeration, its items; a unit against the declared "
        "one, by the FMU's UnitDefinitions (BaseUnit exponents, factor and offset) when it is not one of ours",
    )

    @model_validator(mode="after")
    def _one_source(self):
        if (self.fmu is None) == (self.build is None):
            raise ValueError(
                'give exactly one of `fmu = "path/to/unit.fmu"` or `build = "peec" | "sph" | "oscillator.<name>"`'
            )
        if self.build is not None:
            kind, _, sub = self.build.partition(".")
            if not ((kind in BUILT_KINDS and not sub) or (kind == "oscillator" and _NAME.match(sub))):
                raise ValueError(f"build = {self.build!r}: expected `peec`, `sph` or `oscillator.<name>`")
            if self.grid is not None and kind not in BUILT_KINDS:
                raise ValueError(f"grid = {self.grid!r} applies only to built peec/sph units")
        elif self.grid is not None or self.build_options:
            raise ValueError("grid and build_options apply only to built units (`build = ...`), not to `fmu`")
        if self.grid is not None and not re.match(r"^\d+x\d+$", self.grid):
            raise ValueError(f"grid = {self.grid!r}: expected `NWxNL`, e.g. `10x45`")
        return self


class Convergence(Section):
    """``[scheme.convergence]``: when an iterated macro-step has converged (residual r = G(u) − u)."""

    measure: Literal["wrms", "absolute", "relative"] = Field(
        "wrms",
        description="`wrms`: sqrt(mean((r_i / (abs_tol + rel_tol·|G(u)_i|))²)) ≤ 1 (MasterSim, CVODE); "
        "`absolute`: ‖r‖₂ ≤ abs_tol; `relative`: ‖r‖₂ ≤ rel_tol·‖G(u)‖₂",
    )
    abs_tol: float = Field(1e-10, ge=0, description="absolute tolerance (units of the coupled variables)")
    rel_tol: float = Field(1e-8, ge=0, description="relative tolerance")


class Acceleration(Section):
    """``[scheme.acceleration]``: how an iteration's update is relaxed (preCICE's acceleration options)."""

    kind: Literal["none", "constant", "aitken", "iqn_ils"] = Field(
        "none",
        description="`none`: u ← G(u); `constant`: u ← u + ω·r; `aitken`: dynamic ω (Küttler & Wall 2008); "
        "`iqn_ils`: interface quasi-Newton (Degroote et al. 2009)",
    )
    relaxation: float = Field(1.0, gt=0, le=1, description="ω of `constant`")
    initial_relaxation: float = Field(
        0.1, gt=0, le=1, description="first ω of `aitken` / `iqn_ils` (a robust start, preCICE acceleration docs)"
    )
    reuse: int = Field(0, ge=0, description="IQN-ILS: past macro-steps whose columns are reused")
    filter_tol: float = Field(1e-10, gt=0, description="IQN-ILS: QR2 filter limit (preCICE's default)")
    max_columns: int = Field(100, ge=1, description="IQN-ILS: most columns kept")


class Bond(Section):
    """``[[scheme.bonds]]``: a force/displacement pair whose product is power; its energy residual is logged."""

    force: str = Field(description="`unit.var`: first source variable of the connection carrying the force")
    displacement: str = Field(
        description="`unit.var`: first source variable of the connection carrying the conjugate displacement"
    )


class Scheme(Section):
    """``[scheme]``: the coupling scheme (order, hold, iteration, acceleration)."""

    kind: Literal["jacobi", "gauss_seidel"] = Field(
        "jacobi",
        description="`jacobi`: all units step from t_n values; `gauss_seidel`: in `order`, each with its "
        "predecessors' new values",
    )
    order: list[str] | None = Field(None, description="unit order for Gauss–Seidel; default the order of [units]")
    hold: Literal["zoh", "extrapolate", "interpolate"] = Field(
        "zoh",
        description="inputs over the step: zero-order hold, first-order extrapolation (non-iterative), or a "
        "ramp to the value set (the units' `input_hold`; needs iteration or a Gauss–Seidel successor)",
    )
    iteration: Literal["none", "fixed", "tolerance"] = Field(
        "none",
        description="`none`: one pass; `fixed`: max_iterations passes with rollback; `tolerance`: until "
        "converged, at most max_iterations",
    )
    max_iterations: int | None = Field(
        None, ge=1, description="evaluations per macro-step; default 1 without iteration, 10 with"
    )
    predictor: Literal["constant", "linear"] = Field(
        "constant",
        description="first iterate of an iterated step: `constant` the coupling values at t_n; `linear` extrapolated "
        "from t_(n-1) and t_n to t_(n+1) (fewer evaluations where the coupled state moves smoothly)",
    )
    convergence: Convergence = Field(default_factory=Convergence, description="see [scheme.convergence]")
    acceleration: Acceleration = Field(default_factory=Acceleration, description="see [scheme.acceleration]")
    bonds: list[Bond] = Field(default_factory=list, description="power bonds whose energy residuals are logged")
    read_order: Literal["inputs_first", "outputs_first"] = Field(
        "inputs_first",
        description="when a unit with direct feedthrough is read in a non-iterated pass: `inputs_first` sets the "
        "new inputs, then reads its outputs again (no extra delay); `outputs_first` reads every output right "
        "after the steps, before any input is set (libcosim's and ecos's order; differs only with direct "
        "feedthrough)",
    )


class Output(Section):
    """``[output]``: what is recorded and where."""

    dir: str | None = Field(
        None,
        description="results folder; default `results/<scenario name>` (relative to the "
        "working directory); `--out` overrides it",
    )
    variables: list[str] | None = Field(
        None,
        description="recorded outputs: `unit.var`, `unit.theta[*]` (a vector) "
        "or `unit.*` (all its outputs); default every output of every unit, of every FMI type (Real as float64, "
        "Integer and Enumeration as int32, Boolean as bool, String as UTF-8 text in results.h5)",
    )
    every: int = Field(1, ge=1, description="record every n-th accepted macro-step (the last one always)")
    log: bool = Field(True, description="write the text iteration log iterations.log beside results.h5")
    flush_interval: Time = Field(
        1.0,
        ge=0,
        description="wall time [s] between writes of buffered rows to disk (0: every step); a killed run loses "
        "at most this much computing, and steps slower than it are flushed one by one",
    )
    checkpoint_every: int = Field(
        0, ge=0, description="write a checkpoint every n accepted macro-steps (0: never); the CLI's --checkpoint-every"
    )
    progress: bool = Field(True, description="show a progress bar with ETA (the CLI's --quiet turns it off)")
    snapshots: Time | None = Field(
        None,
        ge=0,
        description="simulated time [s] between field snapshots (0: after every step; default: none). Every unit "
        "with the parameters `snapshot_dir` and `snapshot_interval` writes them to `<run folder>/snapshots/<unit>` "
        "(a `snapshot_dir` set in the unit's parameters wins)",
    )


class ScenarioModel(Section):
    """A whole scenario file."""

    name: str | None = Field(
        None,
        description="scenario name; default the file name without .toml. It names the default run folder "
        "`results/<name>`, so it is one folder name: no `/`, `\\`, NUL, and not `.` or `..`",
    )
    description: str = Field("", description="free text, copied into the results")
    experiment: Experiment = Field(description="see [experiment]")
    units: dict[str, UnitSpec] = Field(description="the FMU instances, by name (see [units.<name>])")
    connections: list[str] = Field(
        default_factory=list,
        description='`"a.x -> b.u"` (output → input); vectors `"a.theta[*] -> b.theta[*]"` in one line. Both '
        "sides are of one FMI type: Real, Integer, Enumeration, Boolean or String (see Variable types above)",
    )
    scheme: Scheme = Field(default_factory=Scheme, description="see [scheme]")
    output: Output = Field(default_factory=Output, description="see [output]")

    @field_validator("name")
    @classmethod
    def _folder_name(cls, name):
        problem = run_name_problem(name) if name is not None else None
        if problem:
            raise ValueError(problem)
        return name


def run_name_problem(name: str) -> str | None:
    """Why a scenario name cannot be the folder ``results/<name>`` of its run (None: it can).

    >>> run_name_problem("quick") is None
    True
    >>> run_name_problem("../../x")[:19]
    "'../../x' holds '/'"
    """
    bad = next((c for c in ("/", "\\", "\0") if c in name), None)
    if bad is not None:
        return (
            f"{name!r} holds {bad!r}: a scenario name is one folder name under results/, not a path "
            "(choose the folder with output.dir or --out)"
        )
    if name in ("", ".", ".."):
        return f"{name!r} is not a folder name: give the scenario a name (it names the folder results/<name>)"
    return None


# ------------------------------------------------------------------------------------------------ overrides


def parse_overrides(assignments: list[str]) -> dict:
    """Turn ``--set`` assignments ``section.key=value`` into a nested dict.

    The key is a TOML dotted key (quote parts that hold dots: ``units.a.parameters."spring.c"``); the value
    is read as a TOML value (``2.5``, ``true``, ``["a.x"]``, ``"text"``) and, when it is not one, as a bare
    string (``jacobi``, ``10 min``). Raises :class:`ScenarioError` naming every malformed assignment.
    """
    merged: dict = {}
    problems = []
    for text in assignments:
        key, sep, value = text.partition("=")
        key = key.strip()
        if not sep or not key:
            problems.append(f"--set {text!r}: expected section.key=value")
            continue
        doc = None
        for literal in (value.strip(), json.dumps(value.strip())):
            try:
                doc = tomllib.loads(f"{key} = {literal}")
                break
            except tomllib.TOMLDecodeError:
                continue
        if doc is None:
            problems.append(f"--set {text!r}: {key!r} is not a dotted key (quote parts holding dots or spaces)")
            continue
        _merge(merged, doc)
    if problems:
        raise ScenarioError(problems)
    return merged


def _merge(base: dict, override: dict) -> dict:
    """Merge ``override`` into ``base`` in place: tables merge, every other value replaces."""
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            _merge(base[key], value)
        else:
            base[key] = copy.deepcopy(value)
    return base


def apply_overrides(doc: dict, assignments: list[str]) -> dict:
    """A copy of the scenario document with ``--set`` assignments merged in."""
    return _merge(copy.deepcopy(doc), parse_overrides(assignments))


# ------------------------------------------------------------------------------------------------ errors


def _model_at(loc: tuple) -> type[BaseModel] | None:
    """The schema model that holds the key at ``loc`` (to list the keys it allows)."""
    model: Any = ScenarioModel
    for part in loc[:-1]:
        if isinstance(model, type) and issubclass(model, BaseModel):
            info = model.model_fields.get(part)
            if info is None:
                return None
            model = info.annotation
        elif typing.get_origin(model) in (dict, list):
            model = typing.get_args(model)[-1]
        else:
            return None
        args = [a for a in typing.get_args(model) if a is not type(None)]
        if typing.get_origin(model) in (typing.Union, getattr(__import__("types"), "UnionType", None)) and args:
            model = args[0]
    return model if isinstance(model, type) and issubclass(model, BaseModel) else None


def _describe_error(error: dict) -> str:
    loc = tuple(error["loc"])
    key = ".".join(str(p) for p in loc) or "(top level)"
    kind = error["type"]
    if kind == "extra_forbidden":
        model = _model_at(loc)
        allowed = ", ".join(model.model_fields) if model else "?"
        return f"{key}: unknown key (allowed here: {allowed})"
    if kind == "missing":
        return f"{key}: required key is missing"
    message = error["msg"].removeprefix("Value error, ")
    shown = error.get("input")
    if kind.startswith(("float", "int", "bool", "string", "literal", "list", "dict", "model", "greater", "less")):
        return f"{key} = {shown!r}: {message[0].lower()}{message[1:]}"
    return f"{key}: {message}"


# ------------------------------------------------------------------------------------------------ resolution


@dataclass(frozen=True)
class Recorded:
    """One recorded dataset: a scalar output (``vars`` of length 1, ``vector`` False) or a vector port."""

    unit: str
    name: str  # dataset name inside the unit's group: "x1" or "theta"
    vars: tuple[str, ...]
    vector: bool
    kind: str = "Real"  # the variables' FMI type: Real, Integer, Enumeration, Boolean or String


@dataclass
class ResolvedScenario:
    """A validated scenario, ready to run: SI values, FMU paths, expanded connections and recorded outputs."""

    path: Path | None
    name: str
    model: ScenarioModel
    fmu_paths: dict[str, Path]
    model_descriptions: dict[str, Any]
    connections: list  # of rebcosim.master.cosim.Connection
    recorded: list[Recorded]
    parameters: dict[str, dict[str, float | int | bool | str]] = field(default_factory=dict)
    scheme: Any = None  # rebcosim.master.config.SchemeConfig
    step: Any = None  # rebcosim.master.config.StepConfig

    def document(self) -> dict:
        """The resolved scenario as a plain dict (SI numbers, defaults filled in), e.g. for the results file."""
        return self.model.model_dump(mode="json")

    def to_toml(self) -> str:
        """The resolved scenario as TOML, with FMU paths made absolute: a run folder can re-run it."""
        import tomli_w

        doc = self.document()
        for name, spec in doc["units"].items():
            if spec.get("fmu"):
                spec["fmu"] = str(self.fmu_paths[name])
        return tomli_w.dumps(_drop_none(doc))


def _drop_none(value):
    if isinstance(value, dict):
        return {k: _drop_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_drop_none(v) for v in value]
    return value


def split_connection(text: str) -> tuple[tuple[str, str], tuple[str, str]]:
    """``"a.x -> b.u"`` → ``(("a", "x"), ("b", "u"))``; ``ValueError`` when malformed."""
    match = _CONNECTION.match(text)
    if match is None:
        raise ValueError(f'{text!r}: expected "<unit>.<variable> -> <unit>.<variable>"')
    a, x, b, u = match.groups()
    return (a, x), (b, u)


_INDEXED = re.compile(r"^(.*)\[(\d+)\]$")


def vector_members(model_description, base: str) -> list[str]:
    """The variables ``base[1] … base[N]`` of a model description, in index order (1-based, FMI structured names).

    Raises ``ValueError`` when none exist or the indices are not 1…N without gaps.
    """
    found = {}
    for variable in model_description.modelVariables:
        match = _INDEXED.match(variable.name)
        if match and match.group(1) == base:
            found[int(match.group(2))] = variable.name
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


def _missing_fmus(doc, base_dir: Path) -> list[str]:
    """FMU files that do not exist, for units whose own entry is valid (reported beside schema problems)."""
    from .registry import RegistryError, fmu_file

    problems = []
    units = doc.get("units") if isinstance(doc, dict) else None
    for name, entry in (units or {}).items() if isinstance(units, dict) else ():
        try:
            spec = UnitSpec.model_validate(entry)
        except ValidationError:
            continue  # its own problems are already listed
        if spec.fmu is not None:
            try:
                fmu_file(spec.fmu, base_dir)
            except RegistryError as exc:
                problems.append(f"units.{name}.fmu: {exc}")
    return problems


def _check_names(model: ScenarioModel) -> list[str]:
    problems = []
    for name in model.units:
        if not _NAME.match(name):
            problems.append(f"units.{name}: a unit name must be an identifier ([A-Za-z_][A-Za-z0-9_]*)")
    if not model.units:
        problems.append("units: at least one unit is required")
    order = model.scheme.order
    if order is not None and sorted(order) != sorted(model.units):
        problems.append(f"scheme.order = {order}: must list each unit exactly once ({', '.join(model.units)})")
    return problems


def _oversized_units(model: ScenarioModel) -> list[str]:
    """Built units whose grid or particle spacing would exceed the memory limit (:func:`.registry.oversized_unit`)."""
    from .registry import oversized_unit

    problems = []
    for name, spec in model.units.items():
        problem = oversized_unit(name, spec)
        if problem and problem not in problems:
            problems.append(problem)
    return problems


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
            md = descriptions[unit]
            try:
                names = expand_variable(md, var)
            except ValueError as exc:
                problems.append(f"{key} = {text!r}: unit {unit!r} has {exc}")
                break
            variables = _variables(md)
            bad = [n for n in names if n not in variables]
            if bad:
                problems.append(f"{key} = {text!r}: unit {unit!r} has no variable {bad[0]!r}")
                break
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


def _driver_configs(model: ScenarioModel, connections: list, problems: list[str]):
    """The driver's SchemeConfig and StepConfig; their own checks become problems naming the scenario key."""
    from .config import AccelerationConfig, ConfigError, ConvergenceConfig, PowerBond, SchemeConfig, StepConfig

    sch = model.scheme
    scheme = step = None
    try:
        max_iterations = sch.max_iterations or (1 if sch.iteration == "none" else 10)
        scheme = SchemeConfig(
            kind=sch.kind,
            order=tuple(sch.order or model.units),
            hold=sch.hold,
            iteration=sch.iteration,
            max_iterations=max_iterations,
            predictor=sch.predictor,
            convergence=ConvergenceConfig(**sch.convergence.model_dump()),
            acceleration=AccelerationConfig(**sch.acceleration.model_dump()),
            bonds=tuple(PowerBond(b.force, b.displacement) for b in sch.bonds),
            read_order=sch.read_order,
        )
    except ConfigError as exc:
        problems.append(str(exc) if str(exc).startswith("scheme") else f"scheme.{exc}")
    exp = model.experiment
    try:
        step = StepConfig(H=exp.step, **exp.step_control.model_dump())
    except ConfigError as exc:
        text = str(exc).replace("step.H ", "experiment.step ").replace("step.", "experiment.step_control.")
        problems.append(text if text.startswith("experiment") else f"experiment.step_control: {text}")
    return scheme, step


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
        match = _INDEXED.match(name)
        if match:
            groups.setdefault(match.group(1), []).append((int(match.group(2)), name))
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
        try:
            names = expand_variable(md, var)
        except ValueError as exc:
            problems.append(f"{key}: unit {unit!r} has {exc}")
            continue
        variables = _variables(md)
        bad = [n for n in names if n not in variables]
        if bad:
            problems.append(f"{key}: unit {unit!r} has no variable {bad[0]!r}")
            continue
        kinds = sorted({variables[n].type for n in names})
        if len(kinds) > 1:
            problems.append(f"{key}: the variables are of several FMI types ({', '.join(kinds)}); name them one by one")
            continue
        vector = var.endswith("[*]")
        recorded.append(Recorded(unit, var[:-3] if vector else var, tuple(names), vector, kinds[0]))
    return recorded


def resolve(doc: dict, path: Path | None = None, cache_dir: Path | None = None) -> ResolvedScenario:
    """Validate a scenario document (already parsed, overrides merged) and resolve it against its FMUs.

    Parameters
    ----------
    doc : dict — the parsed TOML document
    path : Path | None — the file it came from: names it in errors, anchors relative FMU paths
    cache_dir : Path | None — where built units are cached (default: the registry's cache)

    Raises :class:`ScenarioError` listing every problem, each prefixed with the file name.
    """
    where = str(path) if path is not None else "<scenario>"
    try:
        model = ScenarioModel.model_validate(doc)
    except ValidationError as exc:
        problems = [_describe_error(e) for e in exc.errors()]
        problems += _missing_fmus(doc, path.parent if path is not None else Path.cwd())
        raise ScenarioError([f"{where}: {p}" for p in problems]) from None
    problems: list[str] = _check_names(model)
    oversized = _oversized_units(model)
    if oversized:  # refused before any unit is built (building one would take minutes, then run out of memory)
        raise ScenarioError([f"{where}: {p}" for p in problems + oversized])
    base_dir = path.parent if path is not None else Path.cwd()
    fmu_paths, descriptions = _resolve_units(model, base_dir, problems, cache_dir)
    parameters = _resolve_parameters(model, descriptions, problems)
    connections = _resolve_connections(model, descriptions, problems)
    recorded = _resolve_recorded(model, descriptions, problems)
    scheme, step = _driver_configs(model, connections, problems)
    if not problems:
        _check_coupling(fmu_paths, parameters, connections, scheme, problems)
    if problems:
        raise ScenarioError([f"{where}: {p}" for p in problems])
    name = model.name or (path.stem if path is not None else "scenario")
    if model.name is None and run_name_problem(name):  # a file named "..toml"
        raise ScenarioError([f"{where}: name (from the file name): {run_name_problem(name)}"])
    return ResolvedScenario(path, name, model, fmu_paths, descriptions, connections, recorded, parameters, scheme, step)


def read_toml(path: str | Path) -> dict:
    """Parse a scenario file; :class:`ScenarioError` when it is missing or not valid TOML."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError([f"{path}: no such scenario file"]) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError([f"{path}: cannot be read ({exc})"]) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError([f"{path}: not valid TOML ({exc})"]) from None


def load_scenario(path: str | Path | None = None, overrides: list[str] = (), cache_dir: Path | None = None):
    """Read, override, validate and resolve a scenario file (default: :data:`DEFAULT_SCENARIO`).

    Returns a :class:`ResolvedScenario`; raises :class:`ScenarioError` with every problem found.
    """
    path = Path(path) if path is not None else DEFAULT_SCENARIO
    doc = read_toml(path)
    try:
        doc = apply_overrides(doc, list(overrides))
    except ScenarioError as exc:
        raise ScenarioError([f"{path}: {p}" for p in exc.problems]) from None
    try:
        return resolve(doc, path.resolve(), cache_dir=cache_dir)
    except ScenarioError as exc:
        raise ScenarioError([_blame_override(p, overrides) for p in exc.problems]) from None


def _blame_override(problem: str, overrides) -> str:
    """Append ``(from --set key=value)`` to a problem whose key an override set."""
    _, _, rest = problem.partition(": ")
    for text in overrides:
        key = text.partition("=")[0].strip().replace('"', "")
        if rest.startswith(key) and rest[len(key) : len(key) + 1] in (" ", ":", ".", "["):
            return f"{problem} (from --set {text})"
    return problem


# ------------------------------------------------------------------------------------------------ docs


def _type_name(annotation) -> str:
    origin = typing.get_origin(annotation)
    if origin is Annotated:
        base, *extra = typing.get_args(annotation)
        unit = next((e.json_schema_extra["si_unit"] for e in extra if getattr(e, "json_schema_extra", None)), None)
        return f"quantity [{unit}]" if unit else _type_name(base)
    if origin is Literal:
        return " \\| ".join(f"`{a}`" for a in typing.get_args(annotation))
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        return " \\| ".join(_type_name(a) for a in args)
    if origin in (list, dict):
        args = ", ".join(_type_name(a) for a in typing.get_args(annotation))
        return f"{origin.__name__}[{args}]"
    return getattr(annotation, "__name__", str(annotation))


def _rows(model: type[BaseModel], prefix: str):
    nested = []
    for name, info in model.model_fields.items():
        annotation = info.annotation
        inner = [a for a in (typing.get_args(annotation) or (annotation,)) if isinstance(a, type)]
        sub = next((a for a in inner if issubclass(a, BaseModel)), None)
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            nested.append((f"{prefix}{name}", annotation))
            continue
        if typing.get_origin(annotation) is dict and sub is not None:
            nested.append((f"{prefix}{name}.<name>", sub))
            continue
        if typing.get_origin(annotation) is list and sub is not None:
            nested.append((f"[{prefix}{name}]", sub))
            continue
        if info.is_required():
            default = "required"
        elif info.default_factory is not None:
            default = f"`{info.default_factory()!r}`"
        else:
            default = f"`{info.default!r}`"
        extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
        kind = f"quantity [{extra['si_unit']}]" if "si_unit" in extra else _type_name(annotation)
        meaning = (info.description or "").replace("|", "\\|")
        yield f"| `{prefix}{name}` | {kind} | {default} | {meaning} |"
    for section, sub in nested:
        yield None  # section break
        yield f"### [{section}]"
        yield ""
        summary = (sub.__doc__ or "").strip().splitlines()[0].split(": ", 1)[-1]
        yield summary[:1].upper() + summary[1:]
        yield ""
        yield "| key | type | default | meaning |"
        yield "|---|---|---|---|"
        yield from _rows(sub, f"{section}.")


def schema_table() -> str:
    """The Markdown reference of every scenario key (docs/scenarios.md), generated from the schema."""
    lines = [
        "# Scenario keys",
        "",
        "Generated from `master/scenario.py` by `python -m rebcosim.master.scenario --docs > docs/scenarios.md`;",
        "a test checks that this file matches the schema. A *quantity* is a plain number in the SI unit shown, or a",
        'string `"<number> <unit>"` with one of the units ' + ", ".join(f"`{u}`" for u in UNITS) + "; it is",
        "converted to SI once, when the scenario is loaded.",
        "",
        "## Variable types",
        "",
        "Every FMI 2.0 variable type is supported. Parameters of each type are set before initialisation (a",
        "Real may be a quantity; start values are checked against the declared min/max and enumeration items).",
        "Outputs of each type are recorded (`output.variables`). A connection joins variables of one type:",
        "Real → Real, Integer → Integer, Enumeration → Enumeration, Boolean → Boolean, String → String (the",
        "text as the unit gave it); Real ↔ Integer and other mixes are scenario errors. `scheme.hold` applies to",
        "Real connections: a discrete value (Integer, Enumeration, Boolean, String) is held over the step as it",
        "is. An iterated step accelerates and measures the Real values; the discrete ones must come out of an",
        "evaluation as they went in (docs/reliability.md, master/schemes.py).",
        "",
        "## Top level",
        "",
        "| key | type | default | meaning |",
        "|---|---|---|---|",
    ]
    for row in _rows(ScenarioModel, ""):
        if row is None:
            lines.append("")
            continue
        lines.append(row.replace("### [", "## ["))
    return "\n".join(lines).rstrip() + "\n"


if __name__ == "__main__":  # pragma: no cover - `python -m rebcosim.master.scenario --docs`
    import sys

    if sys.argv[1:] == ["--docs"]:
        sys.stdout.write(schema_table())
    else:
        sys.exit("usage: python -m rebcosim.master.scenario --docs")
