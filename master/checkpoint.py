"""Checkpoints of a run (serialised FMU states + the driver's loop state) and resuming from them.

A :class:`Checkpointer` observer writes ``checkpoints/step_<n>.pkl`` in the run folder every n accepted
macro-steps: the driver's :meth:`~rebcosim.master.cosim.CoSimulation.checkpoint` (every unit's
``fmi2SerializeFMUstate`` bytes, the coupling vectors, the acceleration memory, t and H) plus the
recorder's :meth:`~rebcosim.master.recorder.Recorder.mark` (how many result rows belong to that state).
Each file is written to a temporary name and renamed (atomic on POSIX), so a run killed while writing leaves
the previous checkpoint intact; the newest ``keep`` files are kept.

:func:`latest_checkpoint` finds the newest readable one; :func:`rebcosim.master.runner.resume_run` uses it.
Checkpoints are pickles: load only those your own runs wrote.
"""

from __future__ import annotations

import os
import pickle
import re
from pathlib import Path

CHECKPOINT_DIR = "checkpoints"
_NAME = re.compile(r"^step_(\d+)\.pkl$")


class CheckpointError(Exception):
    """No usable checkpoint in a run folder; the message says where it looked."""


class Checkpointer:
    """Observer writing a checkpoint every ``every`` accepted steps.

    Parameters
    ----------
    run_dir : Path — the run folder; checkpoints go to ``run_dir/checkpoints``
    every : int — accepted macro-steps between checkpoints (≥ 1)
    recorder : Recorder | None — its :meth:`mark` is stored with each checkpoint
    keep : int — how many of the newest checkpoints to keep
    """

    def __init__(self, run_dir, every: int, recorder=None, keep: int = 2, parameters: dict | None = None):
        if int(every) < 1:
            raise ValueError(f"checkpoint every = {every!r}: must be an integer ≥ 1")
        self.dir = Path(run_dir) / CHECKPOINT_DIR
        self.every, self.recorder, self.keep = int(every), recorder, int(keep)
        self.parameters = {unit: dict(values) for unit, values in (parameters or {}).items()}
        self.count = 0

    def on_start(self, sim) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)

    def on_step(self, sim, record) -> None:
        if sim.step_index % self.every == 0:
            self.write(sim)

    def on_end(self, sim) -> None:
        pass

    def write(self, sim) -> Path:
        """Write a checkpoint of the current state now; returns its path."""
        data = {
            "driver": sim.checkpoint(),
            "recorder": self.recorder.mark() if self.recorder else None,
            "parameters": self.parameters,  # the units' parameters: an FMU state carries them (see changed_parameters)
        }
        path = self.dir / f"step_{sim.step_index:09d}.pkl"
        tmp = path.with_suffix(".tmp")
        with tmp.open("wb") as fh:
            pickle.dump(data, fh, protocol=pickle.HIGHEST_PROTOCOL)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        self.count += 1
        for old in checkpoints(self.dir.parent)[: -self.keep]:
            old.unlink(missing_ok=True)
        return path


def checkpoints(run_dir) -> list[Path]:
    """The checkpoint files of a run folder, oldest first."""
    folder = Path(run_dir) / CHECKPOINT_DIR
    if not folder.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := _NAME.match(p.name))]
    return [p for _, p in sorted(found)]


def latest_checkpoint(run_dir) -> tuple[Path, dict]:
    """The newest readable checkpoint of a run folder: (path, data). Raises :class:`CheckpointError`."""
    files = checkpoints(run_dir)
    if not files:
        raise CheckpointError(f"{Path(run_dir)}: no checkpoints (run with --checkpoint-every N to write them)")
    for path in reversed(files):
        try:
            with path.open("rb") as fh:
                return path, pickle.load(fh)
        except (OSError, EOFError, pickle.UnpicklingError):
            continue  # a damaged file: fall back to the one before
    raise CheckpointError(f"{Path(run_dir)}: none of the {len(files)} checkpoint files can be read")


def changed_parameters(checkpoint: dict, parameters: dict) -> list[str]:
    """The unit parameters that differ between a checkpoint and a scenario about to resume from it.

    A restored FMU state carries the parameters it was instantiated with, so a parameter edited in the run's
    scenario.toml would silently keep its old value after the resume. Returns one line per difference (empty: none,
    or a checkpoint written before parameters were stored).

    >>> changed_parameters({"parameters": {"peec": {"kmag_mode": "section"}}}, {"peec": {"kmag_mode": "dominant"}})
    ["units.peec.parameters.kmag_mode: 'section' at the checkpoint, 'dominant' in the scenario"]
    """
    saved = checkpoint.get("parameters")
    if saved is None:
        return []
    lines = []
    missing = object()
    for unit in sorted(set(saved) | set(parameters)):
        old, new = saved.get(unit, {}), parameters.get(unit, {})
        for name in sorted(set(old) | set(new)):
            a, b = old.get(name, missing), new.get(name, missing)
            if a != b:
                shown = ["(default)" if v is missing else repr(v) for v in (a, b)]
                where = f"units.{unit}.parameters.{name}"
                lines.append(f"{where}: {shown[0]} at the checkpoint, {shown[1]} in the scenario")
    return lines
