"""Coupling-scheme studies: sweeps of a scenario over any of its keys, run as tasks on dask.distributed.

``rebcosim study SCENARIO --vary key=v1,v2,... [--vary ...] --reference KEY=VALUE... --out DIR`` runs the
scenario once per point of the Cartesian product of the ``--vary`` axes (each point is a list of ``--set``
overrides, :func:`rebcosim.master.scenario.apply_overrides`), plus one *reference* run (the scenario with the
``--reference`` overrides, e.g. a fine macro-step), and writes one table with a row per run
(docs/theory/coupling.md §3):

- ``error``: max over the run's communication points and the compared outputs of |y − y_ref| / max|y_ref|
  (per output; the reference is interpolated linearly in time — choose its step to divide every step swept);
- ``max_residual``: max over the steps of the coupling defect ‖y(tₙ₊₁) − u‖∞, u the input values the units
  stepped with (the held old value without iteration, the last iterate with it);
- ``error_abs``: the same maximum of |y − y_ref| without the scaling, in the outputs' own units;
- ``iterations_mean`` / ``iterations_max``: unit evaluations per macro-step; ``rejected``: attempts of a step
  that failed and were tried again (with the acceleration's history dropped, or a cut step), summed over the run;
- ``rho`` / ``det``: spectral radius and determinant of the identified one-step map zₙ₊₁ ≈ M̂ zₙ (exact DMD on a
  delay embedding, :func:`identify_amplification`); ``contraction``: median ratio of successive iteration
  residuals (ρ of the fixed-point iteration, docs/theory/coupling.md §2.5);
- ``verdict``: ``stable``; ``unstable`` (ρ̂ > 1 + ``rho_tol``, a NaN, a state or the coupling defect beyond
  ``divergence_factor`` × its scale, or the step cut below H_min — fmi2Discard or no convergence — with
  ``fail_step`` / ``fail_time`` where it happened); ``invalid`` (the scenario point does not validate);
  ``failed`` (any other error, after ``retries`` attempts on the cluster);
- ``rho_analytic`` and the analytic boundary, where the scenario is one of the master's test problems
  (:func:`analytic_model`: two-mass oscillator and 1-DOF algebraic force, docs/theory/coupling.md §1–2);
- ``energy_residual``: Σ of the per-port energy residuals over the run [J] (with power bonds); ``wall`` [s].

``--cases FILE`` adds a list of named cases (a TOML file, :func:`load_cases`): each is a set of overrides that
makes one physical case, and every case is run at every point of the ``--vary`` axes. A case that asks for it
gets a reference of its own (its overrides, then the ``--reference`` ones); the others have no error column.

When ``experiment.step`` is one of the axes the other axes' values name a *scheme* (``group``), and the
study also writes the stability boundary per scheme (``boundaries.csv``: the last stable and first unstable
H, refined by ``refine`` bisection runs, and H* where ρ̂(H) − 1 changes sign, interpolated linearly), the
observed convergence order per scheme (``orders.csv``: slope of log error vs log H over the stable runs) and
the plots of :mod:`rebcosim.master.study_plots`.

Runs are tasks on a :class:`distributed.LocalCluster` (``workers`` processes with one thread each: two
pythonfmu units never run concurrently in one process) or on the cluster at ``scheduler``; ``workers = 0``
runs them serially in this process. The table is rewritten as runs finish, so a study that is stopped
keeps what it has.

References: [Tu2014] Tu, Rowley, Luchtenburg, Brunton & Kutz, "On dynamic mode decomposition", J. Comput.
Dyn. 1 (2014) 391 (exact DMD); [Kubler2000] Kübler & Schiehlen, Math. Comput. Model. Dyn. Syst. 6 (2000) 93
(the two-mass oscillator); [Arnold2013] Arnold, Clauß & Schierz, Arch. Mech. Eng. 60 (2013) 75 (orders).

>>> parse_vary("scheme.kind=jacobi,gauss_seidel")
Axis(keys=('scheme.kind',), values=(('jacobi',), ('gauss_seidel',)))
>>> parse_vary('scheme.order=["s1","s2"],["s2","s1"]').values
((\'["s1","s2"]\',), (\'["s2","s1"]\',))
>>> parse_vary("scheme.hold&scheme.iteration=zoh&none,interpolate&tolerance").keys
('scheme.hold', 'scheme.iteration')
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .errors import DivergenceError, MasterError, StepTooSmall, UnitError

STEP_KEY = "experiment.step"
CASE_KEY = "case"  # the column naming a run's case (``--cases``)
VERDICTS = ("stable", "unstable", "invalid", "failed")
COLUMNS = (
    "run",
    "group",
    "label",
    "H",
    "verdict",
    "reason",
    "fail_step",
    "fail_time",
    "steps",
    "t_end",
    "error",
    "error_abs",
    "accurate",
    "max_residual",
    "iterations_mean",
    "iterations_max",
    "rejected",
    "rho",
    "det",
    "contraction",
    "rho_analytic",
    "H_star_analytic",
    "energy_residual",
    "wall",
)


class StudyError(ValueError):
    """A study is set up wrongly (bad ``--vary``, a reference that fails); the message names the option."""


# ------------------------------------------------------------------------------------------------ axes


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

    from .scenario import tomllib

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


# ------------------------------------------------------------------------------------------------ study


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


# ------------------------------------------------------------------------------------------------ monitor


class Diverged(MasterError):
    """Raised by :class:`DivergenceMonitor` from inside the time loop: the run is unstable at ``step``."""

    def __init__(self, step: int, t: float, reason: str):
        self.step, self.t, self.reason = step, t, reason
        super().__init__(f"diverged at step {step} (t = {t:.6g} s): {reason}")


class DivergenceMonitor:
    """Observer that samples the run and stops it (raising :class:`Diverged`) when it diverges.

    Samples after every accepted step: ``times`` [s], ``state`` rows (``state`` outputs, or the coupling
    vector), ``compare`` rows, the coupling defect ‖y − u‖∞ and the step records. Stops on a non-finite
    value, on ‖z‖∞ > factor·scale_z or on a defect > factor·scale_y, the scales being the larger of the
    initial values and ``scales`` (e.g. the reference's maxima).
    """

    def __init__(self, state: tuple[str, ...], compare: tuple[str, ...], factor: float, scales=(0.0, 0.0)):
        self.state_names, self.compare_names, self.factor = state, compare, factor
        self.scales = scales
        self.times: list[float] = []
        self.states: list[np.ndarray] = []
        self.compared: list[np.ndarray] = []
        self.defects: list[float] = []
        self.records: list = []
        self.max_z = self.max_y = 0.0  # largest ‖z‖∞ and ‖y‖∞ seen (the scales a reference hands on)

    def _sample(self, sim) -> tuple[np.ndarray, np.ndarray]:
        outputs = sim.outputs() if (self.state_names or self.compare_names) else {}
        z = _stack(outputs, self.state_names) if self.state_names else sim.state.current.copy()
        c = _stack(outputs, self.compare_names) if self.compare_names else z
        return z, c

    def on_start(self, sim) -> None:
        z, c = self._sample(sim)
        self.times.append(float(sim.t))
        self.states.append(z)
        self.compared.append(c)
        self._z_scale = max(_inf_norm(z), self.scales[0])
        self._y_scale = max(_inf_norm(sim.state.current), self.scales[1])
        self.max_z, self.max_y = _inf_norm(z), _inf_norm(sim.state.current)

    def on_step(self, sim, record) -> None:
        z, c = self._sample(sim)
        defect = _inf_norm(sim.state.current - sim.state.applied)
        self.times.append(float(sim.t))
        self.states.append(z)
        self.compared.append(c)
        self.defects.append(defect)
        self.records.append(record)
        step = sim.step_index
        self.max_z = max(self.max_z, _inf_norm(z))
        self.max_y = max(self.max_y, _inf_norm(sim.state.current))
        if not (np.all(np.isfinite(z)) and np.all(np.isfinite(sim.state.current))):
            raise Diverged(step, sim.t, "a state or coupling value is not finite")
        if self._z_scale > 0 and _inf_norm(z) > self.factor * self._z_scale:
            raise Diverged(step, sim.t, f"‖state‖∞ = {_inf_norm(z):.3g} > {self.factor:g} × {self._z_scale:.3g}")
        if self._y_scale > 0 and defect > self.factor * self._y_scale:
            raise Diverged(step, sim.t, f"coupling defect {defect:.3g} > {self.factor:g} × {self._y_scale:.3g}")

    def on_end(self, sim) -> None:
        pass


def _stack(outputs: dict, names: tuple[str, ...]) -> np.ndarray:
    missing = [n for n in names if n not in outputs]
    if missing:
        raise StudyError(f"output(s) {missing} do not exist; the units have {sorted(outputs)}")
    return np.concatenate([np.atleast_1d(outputs[n]).astype(float) for n in names])


def _inf_norm(a) -> float:
    a = np.asarray(a, dtype=float)
    return float(np.max(np.abs(a))) if a.size else 0.0


# ------------------------------------------------------------------------------------------------ analysis


def identify_amplification(Z: np.ndarray, delays: int = 1, rank_tol: float = 1e-9) -> np.ndarray:
    """One-step map identified from samples ``Z`` (n × p, one row per step): exact DMD (Tu et al. 2014).

    The rows are delay-embedded, Yₙ = (zₙ, zₙ₋₁, …, zₙ₋delays), each component scaled by its max |·| (a
    diagonal similarity: eigenvalues unchanged), and Y₊ ≈ A Y fitted on the leading singular subspace of Y
    (singular values above ``rank_tol`` × the largest). For zₙ₊₁ = M zₙ observed through any full-rank view
    the eigenvalues of the returned r × r matrix are those of M (docs/theory/coupling.md §3, item 1).

    >>> M = np.array([[0.9, 0.2], [-0.1, 0.95]])
    >>> Z = np.array([np.linalg.matrix_power(M, n) @ [1.0, 0.5] for n in range(12)])
    >>> bool(np.allclose(np.sort(np.linalg.eigvals(identify_amplification(Z))), np.sort(np.linalg.eigvals(M))))
    True
    """
    Z = np.asarray(Z, dtype=float)
    if Z.ndim != 2:
        raise ValueError(f"identify_amplification: Z must be 2-D (steps × components), got shape {Z.shape}")
    Y = np.hstack([Z[delays - j : Z.shape[0] - j] for j in range(delays + 1)]) if delays else Z
    scale = np.max(np.abs(Y), axis=0)
    Y = Y[:, scale > 0] / scale[scale > 0]
    X0, X1 = Y[:-1].T, Y[1:].T
    if X0.shape[1] < 2 or X0.shape[0] == 0:
        raise ValueError(f"identify_amplification: too few samples ({Z.shape[0]}) for {delays} delay(s)")
    U, s, Vt = np.linalg.svd(X0, full_matrices=False)
    r = int(np.sum(s > rank_tol * s[0])) if s[0] > 0 else 0
    if r == 0:
        raise ValueError("identify_amplification: the samples are all zero")
    return U[:, :r].T @ X1 @ Vt[:r].T / s[:r]


def spectral_estimates(Z: np.ndarray, delays: int, window: int) -> tuple[float, float]:
    """(ρ̂, det M̂) from the samples after the first two steps (the start-up may not follow the map)."""
    Zw = np.asarray(Z)[2 : 2 + window + delays + 1]
    q = Zw.shape[1] * (delays + 1) if Zw.ndim == 2 else 0
    if Zw.ndim != 2 or Zw.shape[0] - delays < min(2 * q, window) + 1:
        return math.nan, math.nan
    try:
        A = identify_amplification(Zw, delays)
    except ValueError:
        return math.nan, math.nan
    if not np.all(np.isfinite(A)):
        return math.nan, math.nan
    return float(np.max(np.abs(np.linalg.eigvals(A)))), float(np.linalg.det(A))


def contraction_rate(records) -> float:
    """Median over steps of (r_last / r_first)^(1/(k−1)) of the iteration residuals (k ≥ 3 evaluations)."""
    rates = []
    for rec in records:
        r = [x for x in rec.residuals if x > 0]
        if len(r) >= 3:
            rates.append((r[-1] / r[0]) ** (1.0 / (len(r) - 1)))
    return float(np.median(rates)) if rates else math.nan


def trajectory_error(times, values, ref_times, ref_values, relative: bool = True) -> float:
    """max over t ≤ the reference's end and components of |y − y_ref(t)| / max_t |y_ref| (components whose
    reference is identically zero are skipped); y_ref interpolated linearly in t. ``relative=False``: the largest
    |y − y_ref(t)| itself, in the outputs' units."""
    times, values = np.asarray(times), np.asarray(values)
    ref_times, ref_values = np.asarray(ref_times), np.asarray(ref_values)
    if values.ndim != 2 or values.shape[1] != ref_values.shape[1]:
        return math.nan
    keep = times <= ref_times[-1] * (1 + 1e-12)
    worst = 0.0
    for j in range(ref_values.shape[1]):
        scale = np.max(np.abs(ref_values[:, j])) if relative else 1.0
        if scale == 0:
            continue
        ref = np.interp(times[keep], ref_times, ref_values[:, j])
        worst = max(worst, float(np.max(np.abs(values[keep, j] - ref)) / scale))
    return worst


# ------------------------------------------------------------------------------------------------ analytic


def _unit_parameters(resolved, unit: str) -> dict[str, float]:
    md = resolved.model_descriptions[unit]
    params = {v.name: float(v.start) for v in md.modelVariables if v.causality == "parameter" and v.type == "Real"}
    params.update({k: float(v) for k, v in resolved.parameters.get(unit, {}).items() if not isinstance(v, str)})
    return params


def analytic_model(resolved):
    """(ρ(H) function, hashable key of the model and its parameters, 1/ω of its fastest mode [s]) when the
    scenario is a master test problem with a known amplification matrix (:mod:`~rebcosim.master.testing.analytic`),
    else None.

    - units ``oscillator.mass`` + ``oscillator.coupled`` (d_k = 0): Jacobi-ZOH, GS-ZOH (mass first),
      GS with the coupled unit interpolating, and converged iteration with ZOH or interpolation;
    - units ``oscillator.mass`` + ``oscillator.algebraic``: the 1-DOF algebraic force without iteration
      (docs/theory/coupling.md §2.4).
    """
    from .testing import analytic

    builds = {name: spec.build for name, spec in resolved.model.units.items()}
    by_kind = {b: n for n, b in builds.items() if b}
    s, step = resolved.scheme, resolved.step
    if s is None or step is None or step.mode != "fixed" or set(builds.values()) - set(by_kind):
        return None
    if s.read_order != "inputs_first":  # the analytic maps read feedthrough outputs after the new inputs
        return None
    if set(by_kind) == {"oscillator.mass", "oscillator.coupled"}:
        p1 = _unit_parameters(resolved, by_kind["oscillator.mass"])
        p2 = _unit_parameters(resolved, by_kind["oscillator.coupled"])
        if p2.get("dk", 0.0) != 0.0:
            return None
        mass_first = tuple(s.order) and s.order[0] == by_kind["oscillator.mass"]
        name = None
        if s.iteration == "none":
            if s.kind == "jacobi" and s.hold == "zoh":
                name = "jacobi_zoh"
            elif s.kind == "gauss_seidel" and mass_first and s.hold in ("zoh", "interpolate"):
                name = "gs_zoh" if s.hold == "zoh" else "gs_interp"
        elif s.iteration == "tolerance" and s.hold in ("zoh", "interpolate"):
            name = "iter_zoh" if s.hold == "zoh" else "iter_foh"
        if name is None:
            return None
        params = dict(m1=p1["m"], c1=p1["c"], d1=p1["d"], m2=p2["m"], c2=p2["c"], d2=p2["d"], ck=p2["ck"])
        K = np.array([[params["c1"] + params["ck"], -params["ck"]], [-params["ck"], params["c2"] + params["ck"]]])
        omega = math.sqrt(max(np.linalg.eigvals(K / np.array([[params["m1"]], [params["m2"]]])).real))
        return (lambda H: analytic.rho(H, name, **params)), (name, tuple(sorted(params.items()))), 1 / omega
    if set(by_kind) == {"oscillator.mass", "oscillator.algebraic"} and s.iteration == "none" and s.hold == "zoh":
        p1 = _unit_parameters(resolved, by_kind["oscillator.mass"])
        k = _unit_parameters(resolved, by_kind["oscillator.algebraic"])["k"]

        def rho(H):
            return analytic.spectral_radius(analytic.algebraic_amplification(H, p1["m"], p1["c"], p1["d"], k))

        return rho, ("algebraic", p1["m"], p1["c"], p1["d"], k), math.sqrt(p1["m"] / (p1["c"] + k))
    return None


_BOUNDARIES: dict = {}
_SCAN_PER_DECADE = 48  # geometric scan of ρ(H): ratio 10^(1/48) ≈ 1.049 between points


def _cached_boundary(analytic) -> float:
    """:func:`analytic_boundary` once per analytic model and parameter set in this process."""
    rho, key, timescale = analytic
    if key not in _BOUNDARIES:
        _BOUNDARIES[key] = analytic_boundary(rho, timescale)
    return _BOUNDARIES[key]


def analytic_boundary(rho, timescale: float, rtol: float = 1e-9) -> float:
    """Smallest H [s] with ρ(H) = 1: a geometric scan of H from 1e-4 to 1e2 × ``timescale`` (1/ω of the
    fastest mode), ratio 10^(1/48), then bisection between the last stable and the first unstable point.

    ρ(H) need not be monotone (iterated FOH on the oscillator has an unstable window 0.73–0.94 s and a stable
    one above it), so the scan, not a doubling, finds the first crossing; windows narrower than the scan ratio
    may be missed. NaN when ρ ≥ 1 at the start (undamped, docs/theory/coupling.md §2.2) or no instability shows in the
    range.

    >>> round(analytic_boundary(lambda H: 0.5 + H, 1.0), 6)  # ρ = 1 at H = 0.5
    0.5
    """
    grid = timescale * 10.0 ** (np.arange(-4 * _SCAN_PER_DECADE, 2 * _SCAN_PER_DECADE + 1) / _SCAN_PER_DECADE)
    if not rho(grid[0]) < 1:
        return math.nan
    low = grid[0]
    for high in grid[1:]:
        if rho(high) >= 1:
            break
        low = high
    else:
        return math.nan
    while high - low > rtol * high:
        mid = 0.5 * (low + high)
        low, high = (mid, high) if rho(mid) < 1 else (low, mid)
    return float(0.5 * (low + high))


# ------------------------------------------------------------------------------------------------ one run


def _row(spec: RunSpec, **values) -> dict:
    row = dict.fromkeys(COLUMNS, math.nan)
    row.update(run=spec.run, group=spec.group, label=spec.label, reason="", fail_step=-1, steps=0, accurate=False)
    row.update({k: v for k, v in spec.values})
    row.update(values)
    return row


def execute_run(study: Study, spec: RunSpec, reference: dict | None = None) -> dict:
    """Run one point of the study and return its table row (plain Python values).

    With ``reference`` None this is the reference run: the row carries its trajectory under ``"_trajectory"``
    (times, compared values, scales); an empty ``reference`` ({}) is a run without one (no error). Scenario errors
    give verdict ``invalid``; divergence and step failures give ``unstable``; any other exception propagates (the
    cluster retries the task).

    BLAS runs single-threaded inside (threadpoolctl): the units' small dense algebra is 10–16× slower with
    threads contending for a shared machine's cores (scipy expm of a 6 × 6: 16 ms vs 1 ms measured), and a
    study gets its parallelism from its workers.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _execute_run(study, spec, reference)


def _execute_run(study: Study, spec: RunSpec, reference: dict | None) -> dict:
    from .prepare import prepare
    from .runner import build_simulation
    from .scenario import ScenarioError, load_scenario

    start = time.perf_counter()
    overrides = [*study.base, *spec.overrides, "output.progress=false"]
    try:  # validated first, with nothing built: then its FMUs built or found and checked together
        resolved = prepare(load_scenario(study.scenario, overrides))
    except ScenarioError as exc:
        return _row(spec, verdict="invalid", reason=" / ".join(exc.problems), wall=time.perf_counter() - start)
    H = resolved.step.H
    analytic = analytic_model(resolved)
    rho_analytic = analytic[0](H) if analytic else math.nan
    H_star_analytic = _cached_boundary(analytic) if analytic else math.nan
    state = tuple(study.state)
    compare = tuple(study.compare) or state or (tuple(reference["names"]) if reference else ())
    scales = reference["_scales"] if reference else (0.0, 0.0)
    monitor = DivergenceMonitor(state, compare, study.divergence_factor, scales)
    recorder = None
    if study.record_dir:  # before the monitor: the step that diverges is recorded too
        from .recorder import Recorder

        output = resolved.model.output
        recorder = Recorder(
            Path(study.record_dir) / spec.run, resolved, output.every, output.log, None, output.flush_interval
        )
    sim = build_simulation(resolved, observers=[o for o in (recorder, monitor) if o is not None])
    exp = resolved.model.experiment
    verdict, reason, fail_step, fail_time = "stable", "", -1, math.nan
    try:
        sim.initialize(exp.start, exp.stop)
        if not compare:  # every output, in a fixed order
            monitor.compare_names = compare = tuple(sorted(sim.outputs()))
            monitor.compared = [_stack(sim.outputs(), compare)]
        sim.run(exp.stop)
    except Diverged as exc:
        verdict, reason, fail_step, fail_time = "unstable", exc.reason, exc.step, exc.t
    except StepTooSmall as exc:
        cause = exc.cause
        what = "coupling iteration did not converge" if isinstance(cause, DivergenceError) else str(cause)
        verdict, reason, fail_step, fail_time = "unstable", f"step cut below H_min: {what}", sim.step_index + 1, exc.t
    except UnitError as exc:  # fmi2Discard / fmi2Error in doStep with no step cut allowed (H_min = H)
        if not exc.retryable:
            raise
        verdict, reason, fail_step, fail_time = "unstable", f"at H_min: {exc}", sim.step_index + 1, sim.t
    finally:
        if recorder is not None:
            recorder.close()
        try:
            sim.terminate()
        except MasterError:
            pass
    full = 0  # leading steps of the nominal size: a shortened last step does not follow the one-step map
    while full < len(monitor.records) and abs(monitor.records[full].H - H) <= 1e-9 * H:
        full += 1
    Z = np.array(monitor.states[: full + 1])
    rho, det = spectral_estimates(Z, study.delays, study.window)
    if verdict == "stable" and study.stability == "rho":
        if rho > 1 + study.rho_tol:
            verdict, reason = "unstable", f"estimated spectral radius {rho:.9g} > 1"
        elif not math.isfinite(rho):  # too few full steps (short run, adaptive steps): the bounds decide
            reason = f"spectral radius not identified from {full} full steps; verdict from the divergence checks"
    records = monitor.records
    iterations = [r.iterations for r in records]
    energy = [r.energy_residual for r in records if r.energy_residual is not None]
    row = _row(
        spec,
        H=H,
        verdict=verdict,
        reason=reason,
        fail_step=int(fail_step),
        fail_time=fail_time,
        steps=len(records),
        t_end=monitor.times[-1] if monitor.times else math.nan,
        max_residual=max(monitor.defects) if monitor.defects else math.nan,
        iterations_mean=float(np.mean(iterations)) if iterations else math.nan,
        iterations_max=int(max(iterations)) if iterations else -1,
        rejected=int(sum(r.rejected for r in records)),
        rho=rho,
        det=det,
        contraction=contraction_rate(records),
        rho_analytic=rho_analytic,
        H_star_analytic=H_star_analytic,
        energy_residual=float(np.sum(energy)) if energy else math.nan,
    )
    values = np.array(monitor.compared)
    if reference is None:
        row["error"] = row["error_abs"] = 0.0
        row["_trajectory"] = {
            "times": np.array(monitor.times),
            "values": values,
            "names": list(compare),
            "_scales": (monitor.max_z, monitor.max_y),
        }
    elif reference:
        row["error"] = trajectory_error(monitor.times, values, reference["times"], reference["values"])
        row["error_abs"] = trajectory_error(
            monitor.times, values, reference["times"], reference["values"], relative=False
        )
    row["accurate"] = bool(row["verdict"] == "stable" and row["error"] <= study.error_bound)  # False for NaN
    row["wall"] = time.perf_counter() - start
    return row


# ------------------------------------------------------------------------------------------------ the sweep


@dataclass
class StudyResult:
    """What a study left: its folder, the rows by run id, and the per-scheme summaries."""

    out_dir: Path
    rows: list[dict]
    boundaries: list[dict] = field(default_factory=list)
    orders: list[dict] = field(default_factory=list)
    plots: list[Path] = field(default_factory=list)


class _Executor:
    """Runs tasks serially in this process (workers = 0) or on dask.distributed."""

    def __init__(self, scheduler: str | None, workers: int, retries: int):
        self.client = self.cluster = None
        self.retries = retries
        if scheduler or workers > 0:
            from distributed import Client, LocalCluster

            if scheduler:
                self.client = Client(scheduler)
            else:  # processes with one thread each: two pythonfmu units never share a process concurrently
                self.cluster = LocalCluster(
                    n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
                )
                self.client = Client(self.cluster)

    def map(self, fn, args_list, on_done):
        """Call ``fn(*args)`` for each args; ``on_done(index, row_or_exception)`` as each finishes."""
        if self.client is None:
            for i, args in enumerate(args_list):
                try:
                    on_done(i, fn(*args))
                except Exception as exc:  # kept as a failed row; the study goes on
                    on_done(i, exc)
            return
        from distributed import as_completed

        futures = {}
        for i, args in enumerate(args_list):
            futures[self.client.submit(fn, *args, retries=self.retries, pure=False)] = i
        for future in as_completed(list(futures)):
            i = futures[future]
            try:
                on_done(i, future.result())
            except Exception as exc:  # the task failed after its retries (or its worker died)
                on_done(i, exc)

    def share(self, value):
        """Send ``value`` to every worker once (a future the tasks receive resolved); as is when serial."""
        if self.client is None:
            return value
        return self.client.scatter([value], broadcast=True)[0]  # a list: a dict would be scattered per key

    def close(self):
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def run_study(
    study: Study,
    out_dir,
    scheduler: str | None = None,
    workers: int = 2,
    progress: bool = True,
    plots: bool = True,
) -> StudyResult:
    """Run a study: the reference, every point of the sweep, the boundary refinement; write table and plots.

    Parameters
    ----------
    study : Study
    out_dir : path — the study folder (``study.json``, ``results.csv`` [+ ``.parquet``], ``boundaries.csv``,
        ``orders.csv``, ``plots/*.png``)
    scheduler : str | None — address of an existing dask scheduler (``tcp://host:8786``)
    workers : int — LocalCluster worker processes when no scheduler is given; 0: serial, in this process
    progress : bool — a progress bar over the runs (stderr)
    plots : bool — write the plots (with ``experiment.step`` among the axes)
    """
    from tqdm import tqdm

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "study.json").write_text(json.dumps(study.to_dict(), indent=2), encoding="utf-8")
    specs = study.runs()
    rows: dict[str, dict] = {}
    executor = _Executor(scheduler, workers, study.retries)
    bar = tqdm(total=len(specs) + 1, desc="study", unit="run", disable=not progress, file=sys.stderr)
    try:
        ref_specs = study.reference_runs()
        bar.total = len(specs) + len(ref_specs)
        trajectories = {}
        for case, reference in _references(executor, study, ref_specs).items():
            ref_row = {k: v for k, v in reference.items() if k != "_trajectory"}
            ref_row["group"] = "reference"
            rows[ref_specs[case].run] = ref_row
            if "_trajectory" in reference:
                trajectories[case] = executor.share(reference["_trajectory"])  # sent once, not with every task
            bar.update(1)

        def trajectory_of(spec):
            case = dict(spec.values).get(CASE_KEY, "") if study.cases else ""
            return trajectories.get(case, {})

        def done(spec_list):
            def on_done(i, result):
                spec = spec_list[i]
                rows[spec.run] = result if isinstance(result, dict) else _failed(spec, result)
                _write_table(out_dir, rows)
                bar.update(1)

            return on_done

        executor.map(execute_run, [(study, s, trajectory_of(s)) for s in specs], done(specs))
        for round_ in range(study.refine):
            new = _refinement_specs(study, rows, round_)
            if not new:
                break
            bar.total += len(new)
            executor.map(execute_run, [(study, s, trajectory_of(s)) for s in new], done(new))
    finally:
        bar.close()
        executor.close()
    ordered = _sorted_rows(rows)
    _write_table(out_dir, rows, final=True)
    result = StudyResult(out_dir, ordered)
    if any(STEP_KEY in axis.keys for axis in study.axes):
        result.boundaries = boundaries(ordered)
        result.orders = convergence_orders(ordered)
        _write_csv(out_dir / "boundaries.csv", result.boundaries)
        _write_csv(out_dir / "orders.csv", result.orders)
        if plots:
            from .study_plots import write_plots

            result.plots = write_plots(result, out_dir / "plots")
    return result


def _split_assignment(text: str) -> tuple[str, str]:
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise StudyError(f"--reference {text!r}: expected KEY=VALUE")
    return key.strip(), value.strip()


def _references(executor: _Executor, study: Study, specs: dict[str, RunSpec]) -> dict[str, dict]:
    """Run the reference runs (at once, on the executor); by case name. A failed reference stops the study."""
    names = list(specs)
    box: dict[str, dict] = {}
    executor.map(execute_run, [(study, specs[n], None) for n in names], lambda i, r: box.setdefault(names[i], r))
    for name in names:
        spec, result = specs[name], box[name]
        problem = None
        if isinstance(result, Exception):
            problem = f"the reference run ({spec.label}) failed: {type(result).__name__}: {result}"
            box[name] = result = _failed(spec, result)
        elif result["verdict"] not in ("stable", "unstable") or result["fail_step"] >= 0 or "_trajectory" not in result:
            problem = f"the reference run ({spec.label}) is {result['verdict']}: {result['reason']}"
        if problem and not study.cases:
            raise StudyError(problem)
        if problem:  # one case's reference: its runs have no error column, the other cases go on
            print(f"rebcosim study: warning: {problem}; case {name!r} has no error column", file=sys.stderr)
            result.pop("_trajectory", None)
    # an unconditionally unstable problem (undamped, docs/theory/coupling.md §2.2) has no stable reference: one that ran
    # to its stop time still measures accuracy
    return {name: box[name] for name in names}


def _failed(spec: RunSpec, exc: BaseException) -> dict:
    return _row(spec, verdict="failed", reason=f"{type(exc).__name__}: {exc}")


def _sorted_rows(rows: dict) -> list[dict]:
    return [rows[k] for k in sorted(rows, key=lambda k: (k != "ref", k))]


def _cell(value) -> str:
    if isinstance(value, (float, np.floating)):
        return repr(float(value))  # round-trips exactly
    if isinstance(value, np.integer):
        return str(int(value))
    return str(value)


def _write_csv(path: Path, rows: list[dict]) -> None:
    if not rows:
        path.write_text("", encoding="utf-8")
        return
    columns = list(rows[0])
    for row in rows[1:]:
        columns += [k for k in row if k not in columns]
    tmp = path.with_suffix(path.suffix + ".part")
    with tmp.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(columns)
        for row in rows:
            writer.writerow([_cell(row.get(c, "")) for c in columns])
    tmp.replace(path)


def _write_table(out_dir: Path, rows: dict, final: bool = False) -> None:
    ordered = _sorted_rows(rows)
    _write_csv(out_dir / "results.csv", ordered)
    if final:
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            return
        columns = list(ordered[0])
        pq.write_table(pa.table({c: [r.get(c) for r in ordered] for c in columns}), out_dir / "results.parquet")


def read_table(path) -> list[dict]:
    """Rows of a ``results.csv`` with numbers parsed back (floats exactly: they are written with repr)."""
    rows = []
    with Path(path).open(newline="", encoding="utf-8") as f:
        for row in csv.DictReader(f):
            rows.append({k: _parse_cell(v) for k, v in row.items()})
    return rows


def load_result(out_dir) -> StudyResult:
    """A finished study read back from its folder (tables only), e.g. to redraw its plots::

    from rebcosim.master.study_plots import write_plots
    write_plots(load_result("results/osc-study"), "results/osc-study/plots")
    """
    out_dir = Path(out_dir)
    result = StudyResult(out_dir, read_table(out_dir / "results.csv"))
    for name in ("boundaries", "orders"):
        path = out_dir / f"{name}.csv"
        if path.is_file() and path.stat().st_size:
            setattr(result, name, read_table(path))
    return result


def _parse_cell(text: str):
    if text in ("True", "False"):
        return text == "True"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            continue
    return text


# ------------------------------------------------------------------------------------------------ summaries


def _by_group(rows: list[dict]) -> dict[str, list[dict]]:
    groups: dict[str, list[dict]] = {}
    for row in rows:
        if row["group"] != "reference" and row["verdict"] in ("stable", "unstable") and math.isfinite(row["H"]):
            groups.setdefault(row["group"], []).append(row)
    for members in groups.values():
        members.sort(key=lambda r: r["H"])
    return groups


def _bracket(members: list[dict]) -> tuple[dict, dict] | None:
    """(largest stable run below the smallest unstable one, that unstable run), or None."""
    unstable = [r for r in members if r["verdict"] == "unstable"]
    if not unstable:
        return None
    first = unstable[0]
    stable = [r for r in members if r["verdict"] == "stable" and r["H"] < first["H"]]
    return (stable[-1], first) if stable else None


def _refinement_specs(study: Study, rows: dict, round_: int) -> list[RunSpec]:
    """One bisection run per scheme whose boundary is bracketed: H at the geometric mean of the bracket."""
    specs = []
    for group, members in _by_group(_sorted_rows(rows)).items():
        bracket = _bracket(members)
        if bracket is None:
            continue
        lo, hi = bracket
        H = math.sqrt(lo["H"] * hi["H"])
        template = next(s for s in study.runs() if s.group == group)
        values = tuple((k, repr(H) if k == STEP_KEY else v) for k, v in template.values)
        run = f"b{round_}{len(specs):02d}"
        specs.append(RunSpec(run, tuple(f"{k}={v}" for k, v in values), values))
    return specs


def boundaries(rows: list[dict]) -> list[dict]:
    """Per scheme: the bracketing H values, H* where ρ̂ − 1 changes sign (interpolated linearly in H between
    the bracket when both ρ̂ are finite, else the geometric mean) and the analytic H* where known."""
    result = []
    for group, members in _by_group(rows).items():
        bracket = _bracket(members)
        entry = {"group": group, "H_stable": math.nan, "H_unstable": math.nan, "H_star": math.nan}
        if bracket is not None:
            lo, hi = bracket
            entry.update(H_stable=lo["H"], H_unstable=hi["H"])
            g0, g1 = lo["rho"] - 1, hi["rho"] - 1
            if math.isfinite(g0) and math.isfinite(g1) and g1 > max(g0, 0):
                entry["H_star"] = lo["H"] + (hi["H"] - lo["H"]) * (-g0) / (g1 - g0)
            else:
                entry["H_star"] = math.sqrt(lo["H"] * hi["H"])
        known = [r["H_star_analytic"] for r in members if math.isfinite(r.get("H_star_analytic", math.nan))]
        entry["H_star_analytic"] = known[0] if known else math.nan
        entry["runs"] = len(members)
        result.append(entry)
    return result


def convergence_orders(rows: list[dict]) -> list[dict]:
    """Per scheme: slope of log(error) vs log(H) over its stable runs with error > 0 (≥ 3 runs), the
    observed order of accuracy (docs/theory/coupling.md §3, item 3)."""
    result = []
    for group, members in _by_group(rows).items():
        ok = [r for r in members if r["verdict"] == "stable" and math.isfinite(r["error"]) and r["error"] > 0]
        if len(ok) < 2:
            continue
        H = np.array([r["H"] for r in ok])
        e = np.array([r["error"] for r in ok])
        order = float(np.polyfit(np.log(H), np.log(e), 1)[0])
        result.append(
            {"group": group, "order": order, "runs": len(ok), "H_min": float(H.min()), "H_max": float(H.max())}
        )
    return result


# ------------------------------------------------------------------------------------------------ CLI


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The options of ``rebcosim study``."""
    parser.add_argument("scenario", help="scenario TOML file")
    parser.add_argument("--vary", action="append", default=[], metavar="KEY=V1,V2,...", help="a sweep axis")
    parser.add_argument(
        "--cases", metavar="FILE", help="a TOML file of named cases, each run at every point of the axes"
    )
    parser.add_argument(
        "--reference", nargs="+", action="extend", default=[], metavar="KEY=VALUE", help="makes the reference run"
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="study folder")
    parser.add_argument("--set", dest="base", action="append", default=[], metavar="KEY=VALUE", help="for every run")
    parser.add_argument("--scheduler", metavar="ADDRESS", help="existing dask scheduler (default: a LocalCluster)")
    parser.add_argument("--workers", type=int, default=2, help="LocalCluster worker processes; 0: serial")
    parser.add_argument("--retries", type=int, default=2, help="retries of a failed task")
    parser.add_argument("--refine", type=int, default=0, help="bisection runs per scheme at its stability boundary")
    parser.add_argument("--state", default="", metavar="VARS", help="outputs identifying M̂ (default: coupling vector)")
    parser.add_argument("--delays", type=int, default=1, help="delay-embedding depth of the M̂ fit")
    parser.add_argument("--compare", default="", metavar="VARS", help="outputs compared with the reference")
    parser.add_argument("--stability", choices=("rho", "bound"), default="rho", help="verdict from ρ̂ or bounds only")
    parser.add_argument(
        "--error-bound",
        type=float,
        default=math.inf,
        metavar="REL",
        help="a stable run is 'accurate' when its error against the reference is at most REL (default: no bound)",
    )
    parser.add_argument("--divergence-factor", type=float, default=1e6, help="growth that counts as divergence")
    parser.add_argument("--no-plots", action="store_true", help="write the tables only")
    parser.add_argument("--keep-runs", action="store_true", help="each run's results.h5 in DIR/runs/<run>/")
    parser.add_argument("--quiet", action="store_true", help="no progress bar, no summary")
    return parser


def _names(text: str) -> tuple[str, ...]:
    return tuple(n.strip() for n in text.split(",") if n.strip())


def study_from_args(args: argparse.Namespace) -> Study:
    cases = load_cases(args.cases) if args.cases else ()
    if not args.vary and not cases:
        raise StudyError("give at least one --vary axis or a --cases file")
    return Study(
        cases=cases,
        scenario=str(Path(args.scenario).resolve()),
        axes=tuple(parse_vary(v) for v in args.vary),
        reference=tuple(args.reference),
        base=tuple(args.base),
        state=_names(args.state),
        delays=args.delays,
        compare=_names(args.compare),
        stability=args.stability,
        error_bound=args.error_bound,
        divergence_factor=args.divergence_factor,
        refine=args.refine,
        retries=args.retries,
        record_dir=str(Path(args.out).resolve() / "runs") if args.keep_runs else "",
    )


def main(argv: list[str] | None = None) -> int:
    """``rebcosim study ...``; returns the exit status (2: usage/scenario error, 1: the study failed)."""
    from .scenario import ScenarioError

    parser = add_arguments(argparse.ArgumentParser(prog="rebcosim study", description=__doc__.split("\n\n")[0]))
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    try:
        study = study_from_args(args)
        result = run_study(
            study,
            args.out,
            scheduler=args.scheduler,
            workers=args.workers,
            progress=not args.quiet,
            plots=not args.no_plots,
        )
    except (StudyError, ScenarioError) as exc:
        print(f"rebcosim study: error: {exc}", file=sys.stderr)
        return 2
    if not args.quiet:
        counts = {v: sum(r["verdict"] == v for r in result.rows) for v in VERDICTS}
        print(f"{len(result.rows)} runs: " + ", ".join(f"{n} {v}" for v, n in counts.items() if n))
        if math.isfinite(study.error_bound):
            accurate = sum(bool(r.get("accurate")) for r in result.rows)
            print(f"  {accurate} of {counts['stable']} stable runs within the error bound {study.error_bound:g}")
        for b in result.boundaries:
            print(f"  {b['group']}: H* ≈ {b['H_star']:.6g} s (analytic {b['H_star_analytic']:.6g} s)")
        for o in result.orders:
            print(f"  {o['group']}: order {o['order']:.3f} over {o['runs']} runs")
        print(f"results in {result.out_dir / 'results.csv'}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
