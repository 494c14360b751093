"""What a study runs: its axes, cases and runs, and the :class:`Study` every run receives (rebcosim.master.studies).

>>> parse_vary("scheme.kind=jacobi,gauss_seidel")
Axis(keys=('scheme.kind',), values=(('jacobi',), ('gauss_seidel',)))
>>> parse_vary('scheme.order=["s1","s2"],["s2","s1"]').values
((\'["s1","s2"]\',), (\'["s2","s1"]\',))
>>> parse_vary("scheme.hold&scheme.iteration=zoh&none,interpolate&tolerance").keys
('scheme.hold', 'scheme.iteration')
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass
from pathlib import Path

STEP_KEY = "experiment.step"
CASE_KEY = "case"  # the column naming a run's case (``--cases``)


class StudyError(ValueError):
    """A study is set up wrongly (bad ``--vary``, a reference that fails); the message names the option."""


@dataclass(frozen=True)
class Axis:
    """One sweep axis: scenario keys set together, and their values (one tuple per point, one entry per key)."""

    keys: tuple[str, ...]
    values: tuple[tuple[str, ...], ...]


def _split_top(text: str, sep: str) -> list[str]:
    """Split at ``sep`` outside brackets, braces and quotes (TOML arrays hold commas)."""
    parts, depth, quote, start = [], 0, None, 0
    for i, ch in enumerate(text):
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == sep and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return [p.strip() for p in parts]


def parse_vary(text: str) -> Axis:
    """``key=v1,v2,...`` → :class:`Axis`; linked keys ``k1&k2=a1&a2,b1&b2`` vary together.

    Values are written as for ``--set`` (TOML values or bare strings, ``"1 ms"`` with a unit).
    Raises :class:`StudyError` naming the malformed option.
    """
    key_text, sep, value_text = text.partition("=")
    keys = tuple(k.strip() for k in key_text.split("&"))
    if not sep or not all(keys) or not value_text.strip():
        raise StudyError(f"--vary {text!r}: expected key=v1,v2,... (or k1&k2=a1&a2,b1&b2)")
    values = []
    for point in _split_top(value_text, ","):
        entries = tuple(_split_top(point, "&"))
        if len(entries) != len(keys) or not all(entries):
            raise StudyError(f"--vary {text!r}: value {point!r} must give {len(keys)} value(s) joined by '&'")
        values.append(entries)
    if len(set(values)) != len(values):
        raise StudyError(f"--vary {text!r}: a value is repeated")
    return Axis(keys, tuple(values))


@dataclass(frozen=True)
class RunSpec:
    """One run of a study: its id, the overrides that make it, and the axis values by key (as written)."""

    run: str
    overrides: tuple[str, ...]
    values: tuple[tuple[str, str], ...]

    @property
    def group(self) -> str:
        """The scheme this run belongs to: every axis value except the macro-step."""
        return ", ".join(f"{k}={v}" for k, v in self.values if k != STEP_KEY) or "all"

    @property
    def label(self) -> str:
        return ", ".join(f"{k}={v}" for k, v in self.values)


def expand(axes: list[Axis], prefix: str = "r", cases: tuple[Case, ...] = ()) -> list[RunSpec]:
    """The Cartesian product of the cases (if any) and the axes, in order (the last axis varies fastest)."""
    seen = [k for axis in axes for k in axis.keys]
    duplicated = sorted({k for k in seen if seen.count(k) > 1})
    if duplicated:
        raise StudyError(f"--vary: key(s) {duplicated} appear on more than one axis")
    specs = []
    points = itertools.product(cases or (None,), itertools.product(*(a.values for a in axes)))
    for index, (case, point) in enumerate(points):
        values = tuple(
            (k, v) for axis, vals in zip(axes, point, strict=True) for k, v in zip(axis.keys, vals, strict=True)
        )
        overrides = tuple(f"{k}={v}" for k, v in values)
        if case is not None:
            overrides, values = case.overrides + overrides, ((CASE_KEY, case.name), *values)
        specs.append(RunSpec(f"{prefix}{index:03d}", overrides, values))
    return specs


@dataclass(frozen=True)
class Case:
    """One named case of a study: the overrides that make it, and whether it has a reference run of its own."""

    name: str
    overrides: tuple[str, ...]
    reference: bool = False


def load_cases(path) -> tuple[Case, ...]:
    """The cases of a TOML file, in file order: one table per case,

    .. code-block:: toml

        [cases.angle_30]
        set = { "units.peec.parameters.field_angle" = "30 deg", "units.peec.parameters.field_peak" = "5 T" }
        reference = true        # optional: error against a reference run of this case

    Keys are scenario keys as for ``--set``; values are TOML values (a string with a unit: ``"30 deg"``).
    Raises :class:`StudyError` naming the file and the case.
    """
    import tomli_w

    from ..scenario import tomllib

    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise StudyError(f"--cases {path}: cannot read it: {exc}") from None
    tables = data.get("cases")
    unknown = sorted(set(data) - {"cases"})
    if not isinstance(tables, dict) or not tables or unknown:
        extra = f" (unknown: {unknown})" if unknown else ""
        raise StudyError(f"--cases {path}: expected [cases.<name>] tables only{extra}")
    cases = []
    for name, table in tables.items():
        where = f"--cases {path}: case {name!r}"
        if not isinstance(table, dict) or set(table) - {"set", "reference"}:
            raise StudyError(f"{where}: a case holds 'set' (a table of overrides) and optionally 'reference'")
        overrides = table.get("set", {})
        if not isinstance(overrides, dict):
            raise StudyError(f"{where}: 'set' must be a table of scenario keys and values")
        reference = table.get("reference", False)
        if not isinstance(reference, bool):
            raise StudyError(f"{where}: 'reference' must be true or false, got {reference!r}")
        lines = tuple(f"{key}={tomli_w.dumps({'v': value})[4:].strip()}" for key, value in overrides.items())
        cases.append(Case(str(name), lines, reference))
    return tuple(cases)


@dataclass(frozen=True)
class Study:
    """Everything a study's runs need (picklable; sent to every task).

    - ``scenario``: the TOML file; ``base``: ``--set`` overrides applied to every run and the reference;
    - ``axes``; ``reference``: overrides that make the reference run;
    - ``state``: outputs (``unit.var`` / ``unit.base`` of a vector) whose trajectory identifies M̂; empty:
      the coupling vector of the driver; ``delays``: delay-embedding depth of the fit;
    - ``compare``: outputs compared with the reference (empty: ``state``, or every output if that is empty);
    - ``stability``: ``rho`` (ρ̂ and divergence) or ``bound`` (divergence only: forced, nonlinear runs whose
      response grows for physical reasons); ``rho_tol``: ρ̂ above 1 + rho_tol is unstable;
    - ``error_bound``: a stable run is ``accurate`` when its ``error`` is at most this (default inf: every stable
      run). Bounded is not right: an explicit scheme can stay bounded and be wrong by 200 % (the REBCO map);
    - ``divergence_factor``: a state or the coupling defect beyond this × its scale stops the run;
    - ``window``: samples used by the fit (after the first two steps, which the start-up may perturb);
    - ``refine``: bisection runs per scheme at its stability boundary (only with ``experiment.step`` swept);
    - ``retries``: of a task that raised, on the cluster;
    - ``record_dir``: if set, each run also writes its ``results.h5`` / ``iterations.log`` (the
      :class:`~rebcosim.master.recorder.Recorder` of ``rebcosim run``) to ``record_dir/<run>/``; the folder must
      be reachable from the workers.
    """

    scenario: str
    axes: tuple[Axis, ...]
    reference: tuple[str, ...]
    base: tuple[str, ...] = ()
    state: tuple[str, ...] = ()
    delays: int = 1
    compare: tuple[str, ...] = ()
    stability: str = "rho"
    error_bound: float = math.inf
    rho_tol: float = 1e-9  # above the fit's round-off on exact linear data (|ρ̂ − ρ| ≤ 1e-13 on the oscillator)
    divergence_factor: float = 1e6
    window: int = 100
    refine: int = 0
    retries: int = 2
    record_dir: str = ""
    cases: tuple[Case, ...] = ()

    def __post_init__(self):
        if self.stability not in ("rho", "bound"):
            raise StudyError(f"stability = {self.stability!r}: must be 'rho' or 'bound'")
        if not (self.error_bound > 0):
            raise StudyError(f"error_bound = {self.error_bound!r}: must be > 0 (a relative error; inf: no bound)")
        if not (isinstance(self.delays, int) and self.delays >= 0):
            raise StudyError(f"delays = {self.delays!r}: must be an integer ≥ 0")
        if not (self.divergence_factor > 1):
            raise StudyError(f"divergence_factor = {self.divergence_factor!r}: must be > 1")
        if not (isinstance(self.window, int) and self.window >= 4):
            raise StudyError(f"window = {self.window!r}: must be an integer ≥ 4")
        if not (isinstance(self.refine, int) and self.refine >= 0):
            raise StudyError(f"refine = {self.refine!r}: must be an integer ≥ 0")
        if self.refine and not any(STEP_KEY in axis.keys for axis in self.axes):
            raise StudyError(f"refine = {self.refine}: needs {STEP_KEY} among the --vary axes")
        if not self.reference and (not self.cases or any(c.reference for c in self.cases)):
            raise StudyError("--reference: give at least one KEY=VALUE that makes the reference run")
        names = [c.name for c in self.cases]
        if len(set(names)) != len(names):
            raise StudyError(f"--cases: a case name is repeated in {names}")

    def runs(self) -> list[RunSpec]:
        return expand(list(self.axes), cases=self.cases)

    def reference_runs(self) -> dict[str, RunSpec]:
        """The reference runs by case name ("" without cases): the case's overrides, then ``reference``."""
        given = tuple(_split_assignment(a) for a in self.reference)
        if not self.cases:
            return {"": RunSpec("ref", tuple(self.reference), given)}
        return {
            c.name: RunSpec(f"ref-{c.name}", c.overrides + tuple(self.reference), ((CASE_KEY, c.name), *given))
            for c in self.cases
            if c.reference
        }

    def to_dict(self) -> dict:
        d = asdict(self)
        d["axes"] = [{"keys": list(a.keys), "values": [list(v) for v in a.values]} for a in self.axes]
        d["cases"] = [{"name": c.name, "set": list(c.overrides), "reference": c.reference} for c in self.cases]
        return d


def _split_assignment(text: str) -> tuple[str, str]:
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise StudyError(f"--reference {text!r}: expected KEY=VALUE")
    return key.strip(), value.strip()
