"""Running a study (rebcosim.master.studies): each run with a divergence monitor, its row of measures; the
reference runs, the sweep and the bisection at each scheme's stability boundary, on an :class:`Executor`.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from ..errors import DivergenceError, MasterError, StepTooSmall, UnitError
from .executor import Executor
from .identification import analytic_model, cached_boundary, contraction_rate, spectral_estimates, trajectory_error
from .spec import CASE_KEY, STEP_KEY, RunSpec, Study, StudyError
from .tables import (
    COLUMNS,
    StudyResult,
    _bracket,
    _by_group,
    _sorted_rows,
    _write_csv,
    _write_table,
    boundaries,
    convergence_orders,
)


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
    from ..prepare import prepare
    from ..runner import build_simulation
    from ..scenario import ScenarioError, load_scenario

    start = time.perf_counter()
    overrides = [*study.base, *spec.overrides, "output.progress=false"]
    try:  # validated first, with nothing built: then its FMUs built or found and checked together
        resolved = prepare(load_scenario(study.scenario, overrides))
    except ScenarioError as exc:
        return _row(spec, verdict="invalid", reason=" / ".join(exc.problems), wall=time.perf_counter() - start)
    H = resolved.step.H
    analytic = analytic_model(resolved)
    rho_analytic = analytic[0](H) if analytic else math.nan
    H_star_analytic = cached_boundary(analytic) if analytic else math.nan
    state = tuple(study.state)
    compare = tuple(study.compare) or state or (tuple(reference["names"]) if reference else ())
    scales = reference["_scales"] if reference else (0.0, 0.0)
    monitor = DivergenceMonitor(state, compare, study.divergence_factor, scales)
    recorder = None
    if study.record_dir:  # before the monitor: the step that diverges is recorded too
        from ..recorder import Recorder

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
    executor = Executor(scheduler, workers, study.retries)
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
            from ..study_plots import write_plots

            result.plots = write_plots(result, out_dir / "plots")
    return result


def _references(executor: Executor, study: Study, specs: dict[str, RunSpec]) -> dict[str, dict]:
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
