"""Run a resolved scenario through the driver, with results, progress and checkpoints; resume a run.

This is what ``rebcosim run`` and ``rebcosim resume`` do, as functions scripts and studies can call::

    from rebcosim.master.scenario import load_scenario
    result = run_scenario(load_scenario("scenarios/oscillator.toml", ["experiment.stop=2"]), out_dir="out/osc")
    # run_scenario prepares the scenario (master/prepare.py: builds or finds the FMUs) unless given a Prepared one
    result.results          # Path("out/osc/results.h5")
    resume_run("out/osc")   # after a kill: continue from the newest checkpoint

A run folder holds ``scenario.toml`` (the resolved scenario: SI values, defaults filled in, FMU paths made
absolute), ``results.h5``, ``iterations.log``, ``units/<unit>.log`` (every message each unit logged), with
checkpoints ``checkpoints/step_<n>.ckpt`` and with ``output.snapshots`` set ``snapshots/<unit>/``
(:func:`snapshot_parameters`: each unit that has the parameters ``snapshot_dir`` and ``snapshot_interval``
writes its field snapshots there, e.g. the shell's ParaView series).
:func:`resume_run` reads that folder back, restores the newest checkpoint and continues; for deterministic
units the finished results equal those of an uninterrupted run bit for bit.
"""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from .checkpoint import CHECKPOINT_DIR, Checkpointer, CheckpointError, changed_parameters, latest_checkpoint
from .cosim import CoSimulation
from .errors import TooManySteps
from .prepare import Prepared, prepare
from .progress import ProgressBar
from .quantities import UNITS, from_si
from .recorder import RESULTS, Recorder, ResultsError, results_extent
from .scenario import ResolvedScenario, load_scenario
from .signals import StopOnSignal
from .units import Unit

SCENARIO_COPY = "scenario.toml"
#: folder of a run folder holding each unit's whole log, ``units/<unit>.log`` (:meth:`Unit.keep_log`)
UNIT_LOG_DIR = "units"
#: folder of a run folder where the units' field snapshots go (one sub-folder per unit)
SNAPSHOT_DIR = "snapshots"


@dataclass
class RunResult:
    """What a finished run left: its folder and results file, the accepted steps and the final time [s]."""

    out_dir: Path
    results: Path
    steps: int
    t: float
    wall: float  # wall time of the run [s]
    checkpoints: int
    ended: str | None = None  # why the run ended before its stop time: the unit and the time (fmi2Terminated)


def default_out_dir(resolved: ResolvedScenario) -> Path:
    """``output.dir`` of the scenario, else ``results/<scenario name>`` in the working directory."""
    return Path(resolved.model.output.dir) if resolved.model.output.dir else Path("results") / resolved.name


def _snapshot_ports(model_description) -> tuple | None:
    """The (snapshot_dir, snapshot_interval) variables of a unit when it has both as settable parameters."""
    variables = {v.name: v for v in model_description.modelVariables}
    folder, interval = variables.get("snapshot_dir"), variables.get("snapshot_interval")
    if folder is None or interval is None or folder.type != "String" or interval.type != "Real":
        return None
    if any(v.causality != "parameter" or v.variability == "constant" for v in (folder, interval)):
        return None
    return folder, interval


def snapshot_parameters(resolved: Prepared, out_dir) -> dict[str, dict]:
    """The snapshot parameters ``output.snapshots`` gives each unit, by unit name ({} when it is not set).

    A unit that has the String parameter ``snapshot_dir`` and the Real parameter ``snapshot_interval`` gets
    ``snapshot_dir = <out_dir>/snapshots/<unit>`` (absolute) and ``snapshot_interval = output.snapshots`` (in the
    unit the FMU declares); a unit without them gets nothing, and a unit whose scenario sets ``snapshot_dir``
    itself keeps its own settings.
    """
    interval = resolved.model.output.snapshots
    if interval is None:
        return {}
    wired = {}
    for name in resolved.model.units:
        ports = _snapshot_ports(resolved.model_descriptions[name])
        if ports is None or "snapshot_dir" in resolved.parameters.get(name, {}):
            continue
        declared = getattr(ports[1], "unit", None) or (ports[1].declaredType.unit if ports[1].declaredType else None)
        value = from_si(interval, declared) if declared in UNITS and UNITS[declared][1] == "s" else float(interval)
        folder = (Path(out_dir) / SNAPSHOT_DIR / name).resolve()
        wired[name] = {"snapshot_dir": str(folder), "snapshot_interval": value}
    return wired


def build_simulation(
    resolved: ResolvedScenario | Prepared, observers=(), out_dir=None, resuming: bool = False
) -> CoSimulation:
    """The driver for a scenario: one :class:`Unit` per ``[units.<name>]``, its connections and configs.

    resolved : ResolvedScenario | Prepared — a resolved scenario is prepared first (:func:`~.prepare.prepare`)

    out_dir : path | None — the run folder: each unit's log goes to ``units/<unit>.log`` there (appended to when
        ``resuming``), and with ``output.snapshots`` set, the units that can write snapshots write them under it
        (:func:`snapshot_parameters`); None: no logs are kept and no snapshots wired
    """
    resolved = prepare(resolved)
    wired = snapshot_parameters(resolved, out_dir) if out_dir is not None else {}
    units = {
        name: Unit(name, resolved.fmu_paths[name], {**resolved.parameters.get(name, {}), **wired.get(name, {})})
        for name in resolved.model.units
    }
    if out_dir is not None:
        for name, unit in units.items():
            unit.keep_log(Path(out_dir) / UNIT_LOG_DIR / f"{name}.log", append=resuming)
    return CoSimulation(units, resolved.connections, resolved.scheme, resolved.step, observers)


class StepBudget:
    """Observer stopping a run at ``max_steps`` accepted macro-steps before its stop time (:class:`TooManySteps`).

    The scenario refuses a planned count (stop − start)/step beyond ``experiment.max_steps`` before the run starts;
    this catches the runs whose steps are cut or adapted far below the planned size as they go.
    """

    def __init__(self, max_steps: int):
        self.max_steps = int(max_steps)

    def on_start(self, sim) -> None:
        pass

    def on_step(self, sim, record) -> None:
        if sim.step_index >= self.max_steps and sim.t < sim.t_stop:
            raise TooManySteps(float(sim.t), sim.step_index, float(sim.t_stop))

    def on_end(self, sim) -> None:
        pass


def _execute(resolved: Prepared, out_dir: Path, quiet: bool, checkpoint_every: int, resume: tuple | None) -> RunResult:
    output = resolved.model.output
    recorder = Recorder(
        out_dir,
        resolved,
        every=output.every,
        log=output.log,
        resume=resume[1] if resume else None,
        flush_interval=output.flush_interval,
    )
    exp = resolved.model.experiment
    progress = ProgressBar(exp.start, exp.stop, enabled=output.progress and not quiet, label=resolved.name)
    observers = [recorder, progress]
    checkpointer = None
    if checkpoint_every:
        checkpointer = Checkpointer(out_dir, checkpoint_every, recorder, parameters=resolved.parameters)
        observers.append(checkpointer)
    observers.append(StepBudget(exp.max_steps))  # last: the step it stops at is recorded and checkpointed
    observers.append(StopOnSignal())  # after SIGINT / SIGTERM (noted by deferred_signals): stop after this step
    sim = build_simulation(resolved, observers, out_dir, resuming=resume is not None)
    start = time.perf_counter()
    failed = True
    try:
        sim.initialize(exp.start, exp.stop)
        if resume is not None:
            sim.restore(resume[0])
        sim.run(exp.stop)
        failed = False
    finally:
        recorder.close()
        progress.close()
        sim.terminate(report=not failed)  # after a failure, that failure is the one the user sees
    return RunResult(
        out_dir=out_dir,
        results=recorder.path,
        steps=sim.step_index,
        t=float(sim.t),
        wall=time.perf_counter() - start,
        checkpoints=checkpointer.count if checkpointer else 0,
        ended=str(sim.ended) if sim.ended is not None else None,
    )


def run_scenario(
    resolved: ResolvedScenario | Prepared, out_dir=None, quiet: bool = False, checkpoint_every: int | None = None
) -> RunResult:
    """Run a scenario to its stop time, writing its run folder.

    Parameters
    ----------
    resolved : ResolvedScenario | Prepared — from :func:`~rebcosim.master.scenario.load_scenario`, prepared here
        (:func:`~rebcosim.master.prepare.prepare`: FMUs built or found, the units instantiated once) before anything
        is written, or already prepared
    out_dir : path | None — the run folder (default :func:`default_out_dir`); old results (and, with
        ``output.snapshots``, old snapshots) there are replaced
    quiet : bool — no progress bar
    checkpoint_every : int | None — checkpoint every n accepted steps (default ``output.checkpoint_every``; 0: off)
    """
    resolved = prepare(resolved)
    out_dir = Path(out_dir) if out_dir is not None else default_out_dir(resolved)
    out_dir.mkdir(parents=True, exist_ok=True)
    shutil.rmtree(out_dir / CHECKPOINT_DIR, ignore_errors=True)
    shutil.rmtree(out_dir / UNIT_LOG_DIR, ignore_errors=True)  # an earlier run's units may not be this run's
    if resolved.model.output.snapshots is not None:  # a new run's series must not mix with an old run's files
        shutil.rmtree(out_dir / SNAPSHOT_DIR, ignore_errors=True)
    (out_dir / SCENARIO_COPY).write_text(resolved.to_toml(), encoding="utf-8")
    every = resolved.model.output.checkpoint_every if checkpoint_every is None else int(checkpoint_every)
    return _execute(resolved, out_dir, quiet, every, resume=None)


def resume_run(run_dir, quiet: bool = False) -> RunResult:
    """Continue a run from the newest checkpoint in its folder (same scenario, same FMUs) to its stop time.

    Raises :class:`~rebcosim.master.checkpoint.CheckpointError` when the folder holds no usable checkpoint or when
    a unit parameter in its scenario copy differs from the checkpoint's (the restored FMU state would keep the old
    value), :class:`~rebcosim.master.scenario.ScenarioError` when its scenario copy no longer resolves.
    """
    run_dir = Path(run_dir)
    resolved = prepare(load_scenario(run_dir / SCENARIO_COPY))
    path, data = latest_checkpoint(run_dir)
    changed = changed_parameters(data, resolved.parameters)
    if changed:
        raise CheckpointError(
            f"{path}: the scenario's unit parameters changed since this checkpoint, and the FMU states it restores "
            "keep the old values; start a new run for the new ones:\n  " + "\n  ".join(changed)
        )
    if not (run_dir / RESULTS).is_file():
        raise CheckpointError(f"{run_dir}: {RESULTS} is missing; the rows before the checkpoint cannot be restored")
    _check_results_reach(run_dir / RESULTS, path, data["recorder"])
    every = resolved.model.output.checkpoint_every
    every = every or _interval_from_files(run_dir)
    return _execute(resolved, run_dir, quiet, every, resume=(data["driver"], data["recorder"]))


def _check_results_reach(results: Path, checkpoint: Path, mark: dict | None) -> None:
    """Refuse to resume when the results file holds fewer rows than the checkpoint continues after (a file cut
    short or damaged): the resumed rows would sit behind a gap that :func:`read_results` does not read past."""
    if mark is None:
        return
    try:
        rows, steps = results_extent(results)
    except ResultsError as exc:
        raise CheckpointError(f"{exc}; the rows before the checkpoint cannot be restored") from None
    except (OSError, KeyError) as exc:
        raise CheckpointError(
            f"{results}: cannot be read ({exc}); the rows before the checkpoint cannot be restored"
        ) from None
    if rows < mark["rows"] or steps < mark["steps"]:
        raise CheckpointError(
            f"{results}: holds {rows} complete rows and {steps} steps, but the checkpoint {checkpoint.name} continues "
            f"after {mark['rows']} rows and {mark['steps']} steps: the file was cut short or damaged; start the run "
            "again (or resume from a copy of the complete file)"
        )


def _interval_from_files(run_dir: Path) -> int:
    """The checkpoint interval of a run started with ``--checkpoint-every`` (from the step numbers on disk)."""
    from .checkpoint import checkpoints

    steps = [int(p.stem.split("_")[1]) for p in checkpoints(run_dir)]
    if len(steps) >= 2:
        return steps[-1] - steps[-2]
    return steps[0] if steps else 0
