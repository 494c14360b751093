"""Scenario files: the TOML schema, its validation and ``--set`` overrides.

A scenario is a TOML file with the sections ``experiment``, ``units``, ``connections``, ``scheme`` and
``output`` (every key, its type, default and meaning: docs/scenarios.md, generated from this schema by
:func:`schema_table`). Loading one (:func:`load_scenario`) goes through three stages, and every problem
found on the way is collected into one list and raised once as :class:`ScenarioError`:

1. the TOML text is parsed and ``--set section.key=value`` overrides are merged in (:func:`apply_overrides`);
2. the document is checked against the schema (pydantic models below, unknown keys rejected); quantities
   written with a unit (``"45 mm"``, ``"1 T/min"``, ``"18 deg"``) are converted to SI here, once
   (:mod:`rebcosim.master.quantities`);
3. the driver's configs are made (:mod:`rebcosim.master.config`, whose dataclasses declare the defaults the
   schema shows), and a built unit whose model would not fit in memory is refused.

The result, :class:`ResolvedScenario`, carries the validated document (SI numbers) and the driver's configs.
Loading touches no FMU: :func:`rebcosim.master.prepare.prepare` builds or finds the FMU files, checks every
key that names a variable against their model descriptions and instantiates the units once.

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
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, field_validator, model_validator

from .config import (
    ACCELERATIONS,
    CRITERIA,
    HOLDS,
    ITERATIONS,
    MEASURES,
    PREDICTORS,
    READ_ORDERS,
    SCHEMES,
    STEP_ERRORS,
    STEP_MODES,
    AccelerationConfig,
    ConfigError,
    ConvergenceConfig,
    PowerBond,
    SchemeConfig,
    StepConfig,
)
from .quantities import (
    UNITS,
    describe,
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


def _default(config: type, key: str, **constraints):
    """A schema field whose default is the one the driver's config declares (master/config.py, with its reason):
    the scenario and the driver have one set of defaults. ``constraints`` go to pydantic's ``Field``.

    >>> _default(StepConfig, "safety", gt=0).default
    0.9
    """
    (declared,) = [f for f in fields(config) if f.name == key]  # a key the config lacks fails here, on import
    return Field(declared.default, **constraints)


class Section(BaseModel):
    """A scenario table: unknown keys are errors, values are checked on assignment too."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class StepControl(Section):
    """``[experiment.step_control]``: fixed macro-step, or adaptive by step doubling (Richardson error).

    The keys of :class:`rebcosim.master.config.StepConfig` but H (``experiment.step``), with its defaults.
    """

    mode: Literal[STEP_MODES] = _default(
        StepConfig, "mode", description="`fixed`: H = experiment.step (cut only on failure); `adaptive`: step doubling"
    )
    H_start: Time | None = _default(
        StepConfig,
        "H_start",
        gt=0,
        description="first macro-step [s]; a fixed step then grows with the time since the start (H_start, "
        "H_start, 2·H_start, 4·H_start, … up to H). Default: H",
    )
    H_min: Time | None = _default(
        StepConfig,
        "H_min",
        gt=0,
        description="smallest macro-step [s]; below it the run aborts. Default: H (fixed), H·1e-6 (adaptive)",
    )
    H_max: Time | None = _default(
        StepConfig, "H_max", gt=0, description="largest macro-step [s]. Default: H (fixed), H·1e3 (adaptive)"
    )
    abs_tol: float = _default(
        StepConfig, "abs_tol", gt=0, description="absolute tolerance of the step-doubling error (WRMS)"
    )
    rel_tol: float = _default(
        StepConfig, "rel_tol", ge=0, description="relative tolerance of the step-doubling error (WRMS)"
    )
    safety: float = _default(
        StepConfig, "safety", gt=0, le=1, description="safety factor of the step-size update (Hairer–Wanner's 0.9)"
    )
    factor_min: float = _default(
        StepConfig, "factor_min", gt=0, lt=1, description="smallest factor H shrinks by after a rejected step"
    )
    factor_max: float = _default(
        StepConfig, "factor_max", ge=1, description="largest factor H grows by per accepted step"
    )
    cut_factor: float = _default(
        StepConfig, "cut_factor", gt=0, lt=1, description="factor H is cut by on fmi2Discard, error or no convergence"
    )
    order: int = _default(
        StepConfig, "order", ge=0, description="order p of the error estimate; 0: from the hold (1 ZOH, 2 otherwise)"
    )
    error: Literal[STEP_ERRORS] = _default(
        StepConfig,
        "error",
        description="`hold` (fixed steps): a step whose held coupled input deviates from the parabola through the "
        "last three communication points by more than abs_tol/rel_tol (WRMS) is taken again shorter",
    )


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
        description="a unit of a registered kind (entry-point group `rebcosim.unit_kinds`, master/registry.py): "
        "rebcosim registers `peec` and `sph` (the tape's units, fmus/kinds.py) and `oscillator.<name>` (the linear "
        "units of master/oscillator_units)",
    )
    grid: str | None = Field(
        None,
        description="the grid of a built unit whose kind takes one (structural: one FMU per grid); the tape's "
        "units take their coupling grid `NWxNL`, default `10x45` (docs/design.md §3.1)",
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
            from .registry import unit_kinds

            kinds = " | ".join(f'"{kind.spelling.strip("`")}"' for kind in unit_kinds().values()) or '"<kind>"'
            raise ValueError(f'give exactly one of `fmu = "path/to/unit.fmu"` or `build = {kinds}`')
        if self.build is not None:
            from .registry import kind_problem

            problem = kind_problem(self.build, self.grid)
            if problem:
                raise ValueError(problem)
        elif self.grid is not None or self.build_options:
            raise ValueError("grid and build_options apply only to built units (`build = ...`), not to `fmu`")
        return self


class Convergence(Section):
    """``[scheme.convergence]``: when an iterated macro-step has converged (residual r = G(u) − u)."""

    measure: Literal[MEASURES] = _default(
        ConvergenceConfig,
        "measure",
        description="`wrms`: sqrt(mean((r_i / (abs_tol + rel_tol·|G(u)_i|))²)) ≤ 1 (MasterSim, CVODE); "
        "`absolute`: ‖r‖₂ ≤ abs_tol; `relative`: ‖r‖₂ ≤ rel_tol·‖G(u)‖₂",
    )
    abs_tol: float = _default(
        ConvergenceConfig, "abs_tol", ge=0, description="absolute tolerance (units of the coupled variables)"
    )
    rel_tol: float = _default(ConvergenceConfig, "rel_tol", ge=0, description="relative tolerance")
    criterion: Literal[CRITERIA] = _default(
        ConvergenceConfig,
        "criterion",
        description="`residual`: the residual r is within the tolerance; `error`: r and the acceleration's estimate "
        "of the error left in the accepted values (the distance to its next iterate) both are",
    )


class Acceleration(Section):
    """``[scheme.acceleration]``: how an iteration's update is relaxed (preCICE's acceleration options)."""

    kind: Literal[ACCELERATIONS] = _default(
        AccelerationConfig,
        "kind",
        description="`none`: u ← G(u); `constant`: u ← u + ω·r; `aitken`: dynamic ω (Küttler & Wall 2008); "
        "`iqn_ils`: interface quasi-Newton (Degroote et al. 2009)",
    )
    relaxation: float = _default(AccelerationConfig, "relaxation", gt=0, le=1, description="ω of `constant`")
    initial_relaxation: float = _default(
        AccelerationConfig,
        "initial_relaxation",
        gt=0,
        le=1,
        description="first ω of `aitken` / `iqn_ils` (a robust start, preCICE acceleration docs)",
    )
    reuse: int = _default(
        AccelerationConfig, "reuse", ge=0, description="IQN-ILS: past macro-steps whose columns are reused"
    )
    filter_tol: float = _default(
        AccelerationConfig, "filter_tol", gt=0, description="IQN-ILS: QR2 filter limit (preCICE's default)"
    )
    max_columns: int = _default(AccelerationConfig, "max_columns", ge=1, description="IQN-ILS: most columns kept")


class Bond(Section):
    """``[[scheme.bonds]]``: a force/displacement pair whose product is power; its energy residual is logged."""

    force: str = Field(description="`unit.var`: first source variable of the connection carrying the force")
    displacement: str = Field(
        description="`unit.var`: first source variable of the connection carrying the conjugate displacement"
    )


class Scheme(Section):
    """``[scheme]``: the coupling scheme (order, hold, iteration, acceleration)."""

    kind: Literal[SCHEMES] = _default(
        SchemeConfig,
        "kind",
        description="`jacobi`: all units step from t_n values; `gauss_seidel`: in `order`, each with its "
        "predecessors' new values",
    )
    order: list[str] | None = Field(None, description="unit order for Gauss–Seidel; default the order of [units]")
    hold: Literal[HOLDS] = _default(
        SchemeConfig,
        "hold",
        description="inputs over the step: zero-order hold, first-order extrapolation (non-iterative), or a "
        "ramp to the value set (the units' `input_hold`; needs iteration or a Gauss–Seidel successor)",
    )
    iteration: Literal[ITERATIONS] = _default(
        SchemeConfig,
        "iteration",
        description="`none`: one pass; `fixed`: max_iterations passes with rollback; `tolerance`: until "
        "converged, at most max_iterations",
    )
    max_iterations: int | None = Field(
        None, ge=1, description="evaluations per macro-step; default 1 without iteration, 10 with"
    )
    predictor: Literal[PREDICTORS] = _default(
        SchemeConfig,
        "predictor",
        description="first iterate of an iterated step: `constant` the coupling values at t_n; `linear` extrapolated "
        "from t_(n-1) and t_n to t_(n+1) (fewer evaluations where the coupled state moves smoothly)",
    )
    convergence: Convergence = Field(default_factory=Convergence, description="see [scheme.convergence]")
    acceleration: Acceleration = Field(default_factory=Acceleration, description="see [scheme.acceleration]")
    bonds: list[Bond] = Field(default_factory=list, description="power bonds whose energy residuals are logged")
    read_order: Literal[READ_ORDERS] = _default(
        SchemeConfig,
        "read_order",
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


@dataclass
class ResolvedScenario:
    """A validated scenario: SI values, defaults filled in, the driver's configs; nothing built or loaded yet.

    :func:`rebcosim.master.prepare.prepare` turns it into a :class:`~rebcosim.master.prepare.Prepared` scenario
    (the FMU files, their model descriptions, expanded connections, recorded outputs, checked parameters).
    """

    path: Path | None
    name: str
    model: ScenarioModel
    scheme: Any = None  # rebcosim.master.config.SchemeConfig
    step: Any = None  # rebcosim.master.config.StepConfig
    base_dir: Path = field(default_factory=Path.cwd)  # anchor of relative FMU paths: the scenario file's folder
    overrides: tuple[str, ...] = ()  # the --set assignments merged in (named in the problems they cause)

    def document(self) -> dict:
        """The resolved scenario as a plain dict (SI numbers, defaults filled in), e.g. for the results file."""
        return self.model.model_dump(mode="json")

    def to_toml(self, fmu_paths: dict[str, Path] | None = None) -> str:
        """The resolved scenario as TOML, with FMU paths made absolute: a run folder can re-run it.

        ``fmu_paths``: the units' FMU files (:attr:`Prepared.fmu_paths`); default: each ``fmu`` anchored at
        :attr:`base_dir`."""
        import tomli_w

        doc = self.document()
        for name, spec in doc["units"].items():
            if spec.get("fmu"):
                path = fmu_paths[name] if fmu_paths else (self.base_dir / Path(spec["fmu"]).expanduser()).resolve()
                spec["fmu"] = str(path)
        return tomli_w.dumps(_drop_none(doc))

    def blame(self, problems: list[str]) -> ScenarioError:
        """The :class:`ScenarioError` of ``problems`` (keys of this scenario), each prefixed with the file name and
        followed by ``(from --set key=value)`` where an override set the key."""
        where = str(self.path) if self.path is not None else "<scenario>"
        return ScenarioError([_blame_override(f"{where}: {p}", self.overrides) for p in problems])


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


def _missing_fmus(doc, base_dir: Path) -> list[str]:
    """FMU files that do not exist, for units whose own entry is valid: reported beside the schema's problems of a
    scenario that does not validate (a valid one is not held back by them: :func:`~rebcosim.master.prepare.prepare`
    finds its FMU files)."""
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


def _driver_configs(model: ScenarioModel, problems: list[str]):
    """The driver's SchemeConfig and StepConfig; their own checks become problems naming the scenario key."""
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


def resolve(doc: dict, path: Path | None = None, overrides: tuple[str, ...] = ()) -> ResolvedScenario:
    """Validate a scenario document (already parsed, overrides merged) and bind it: SI values, the driver's configs.

    Nothing is built, loaded or instantiated (that is :func:`rebcosim.master.prepare.prepare`): FMU files need not
    exist yet.

    Parameters
    ----------
    doc : dict — the parsed TOML document
    path : Path | None — the file it came from: names it in errors, anchors relative FMU paths
    overrides : tuple[str, ...] — the ``--set`` assignments merged into ``doc`` (for :meth:`~ResolvedScenario.blame`)

    Raises :class:`ScenarioError` listing every problem, each prefixed with the file name.
    """
    where = str(path) if path is not None else "<scenario>"
    base_dir = path.parent if path is not None else Path.cwd()
    try:
        model = ScenarioModel.model_validate(doc)
    except ValidationError as exc:
        problems = [_describe_error(e) for e in exc.errors()]
        problems += _missing_fmus(doc, base_dir)
        raise ScenarioError([f"{where}: {p}" for p in problems]) from None
    problems: list[str] = _check_names(model)
    oversized = _oversized_units(model)
    if oversized:  # refused before any unit is built (building one would take minutes, then run out of memory)
        raise ScenarioError([f"{where}: {p}" for p in problems + oversized])
    scheme, step = _driver_configs(model, problems)
    if problems:
        raise ScenarioError([f"{where}: {p}" for p in problems])
    name = model.name or (path.stem if path is not None else "scenario")
    if model.name is None and run_name_problem(name):  # a file named "..toml"
        raise ScenarioError([f"{where}: name (from the file name): {run_name_problem(name)}"])
    return ResolvedScenario(path, name, model, scheme, step, base_dir, tuple(overrides))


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


def load_scenario(path: str | Path | None = None, overrides: list[str] = ()) -> ResolvedScenario:
    """Read, override, validate and resolve a scenario file (default: :data:`DEFAULT_SCENARIO`).

    Returns a :class:`ResolvedScenario` without building, loading or instantiating any FMU
    (:func:`rebcosim.master.prepare.prepare` does that); raises :class:`ScenarioError` with every problem found.
    """
    path = Path(path) if path is not None else DEFAULT_SCENARIO
    doc = read_toml(path)
    try:
        doc = apply_overrides(doc, list(overrides))
    except ScenarioError as exc:
        raise ScenarioError([f"{path}: {p}" for p in exc.problems]) from None
    try:
        return resolve(doc, path.resolve(), tuple(overrides))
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
