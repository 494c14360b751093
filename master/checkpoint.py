"""Checkpoints of a run (serialised FMU states + the driver's loop state) and resuming from them.

A :class:`Checkpointer` observer writes ``checkpoints/step_<n>.ckpt`` in the run folder every n accepted
macro-steps: the driver's :meth:`~rebcosim.master.cosim.CoSimulation.checkpoint` (every unit's
``fmi2SerializeFMUstate`` bytes, the coupling vectors, the acceleration memory, t and H) plus the
recorder's :meth:`~rebcosim.master.recorder.Recorder.mark` (how many result rows belong to that state).
Each file is written to a temporary name and renamed (atomic on POSIX), so a run killed while writing leaves
the previous checkpoint intact; the newest ``keep`` files are kept.

A checkpoint holds data only, so reading one cannot run code (a run folder may come from someone else):

- the first line, ``rebcosim-checkpoint 2 sha256=<64 hex digits>``, carries the SHA-256 of the rest;
- the rest is a numpy ``.npz`` archive, read with ``allow_pickle=False``: its member ``state`` is the loop
  state as UTF-8 JSON text (numbers, strings, lists, objects), where ``{"$array": "a3"}`` stands for the array member
  ``a3.npy``, ``{"$bytes": "a4"}`` for the raw bytes stored as the ``uint8`` array ``a4.npy`` (an FMU's
  serialised state, handed to ``fmi2DeSerializeFMUstate`` as it is) and ``{"$tuple": [...]}`` for a tuple.
  JSON writes a float as the shortest text that reads back to the same double, so the numbers are exact.

:func:`latest_checkpoint` returns the newest checkpoint whose checksum holds, warning
(:class:`CheckpointWarning`) when it had to pass over damaged newer ones; :func:`rebcosim.master.runner.resume_run`
uses it. Checkpoints of the former pickle format (``step_<n>.pkl``) are never loaded.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
import warnings
import zipfile
from pathlib import Path

import numpy as np

CHECKPOINT_DIR = "checkpoints"
SUFFIX = ".ckpt"
FORMAT = 2  # format 1: the pickled step_<n>.pkl, which resume refuses
_NAME = re.compile(r"^step_(\d+)\.ckpt$")
_OLD_NAME = re.compile(r"^step_(\d+)\.pkl$")
_HEADER = re.compile(rb"^rebcosim-checkpoint (\d+) sha256=([0-9a-f]{64})\n")
_STATE = "state"  # the npz member holding the JSON text
#: what :meth:`~rebcosim.master.cosim.CoSimulation.checkpoint` and :meth:`~rebcosim.master.recorder.Recorder.mark`
#: store, checked before any of it is used: key → the types its value may have
_DRIVER_KEYS = {"version": (int,), "t": (float, int), "t_stop": (float, int), "H": (float, int), "step_index": (int,),
                "grid": (tuple, list), "units": (dict,), "coupling": (dict,), "acceleration": (dict,)}  # fmt: skip
_COUPLING_KEYS = ("current", "previous", "H_prev", "applied")
_MARK_KEYS = ("rows", "steps")


class CheckpointError(Exception):
    """No usable checkpoint in a run folder; the message says where it looked."""


class CheckpointWarning(UserWarning):
    """A damaged checkpoint was passed over for an older one; the message names both."""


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
        path = self.dir / f"step_{sim.step_index:09d}{SUFFIX}"
        tmp = path.with_suffix(".tmp")
        with tmp.open("wb") as fh:
            fh.write(to_bytes(data))
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        self.count += 1
        for old in checkpoints(self.dir.parent)[: -self.keep]:
            old.unlink(missing_ok=True)
        return path


# ------------------------------------------------------------------------------------------------ the format


def _encode(value, arrays: dict):
    """A JSON-ready copy of a state tree; arrays and bytes go to ``arrays`` under the names it refers to."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, np.integer)) and not isinstance(value, np.bool_):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, (bytes, bytearray, memoryview)):
        name = f"a{len(arrays)}"
        arrays[name] = np.frombuffer(bytes(value), dtype=np.uint8)
        return {"$bytes": name}
    if isinstance(value, np.ndarray):
        if value.dtype.hasobject:
            raise TypeError("a checkpoint holds numeric arrays only, not object arrays")
        name = f"a{len(arrays)}"
        arrays[name] = value
        return {"$array": name}
    if isinstance(value, tuple):
        return {"$tuple": [_encode(v, arrays) for v in value]}
    if isinstance(value, list):
        return [_encode(v, arrays) for v in value]
    if isinstance(value, dict):
        if not all(isinstance(k, str) and not k.startswith("$") for k in value):
            raise TypeError(f"checkpoint keys must be strings not starting with '$': {sorted(map(str, value))}")
        return {k: _encode(v, arrays) for k, v in value.items()}
    raise TypeError(f"a checkpoint cannot hold a {type(value).__name__}")


def _decode(value, archive):
    if isinstance(value, list):
        return [_decode(v, archive) for v in value]
    if not isinstance(value, dict):
        return value
    if len(value) == 1:
        ((key, inner),) = value.items()
        if key == "$array":
            return archive[inner]
        if key == "$bytes":
            return archive[inner].tobytes()
        if key == "$tuple":
            return tuple(_decode(v, archive) for v in inner)
    return {k: _decode(v, archive) for k, v in value.items()}


def to_bytes(data: dict) -> bytes:
    """A checkpoint as bytes: the checksum line, then the npz archive of the JSON state and its arrays.

    >>> state = {"t": 0.1, "grid": (0.0, 3), "units": {"a": b"\\x00\\x01"}, "x": np.arange(3.0)}
    >>> back = from_bytes(to_bytes(state))
    >>> back["t"], back["grid"], back["units"], back["x"].tolist()
    (0.1, (0.0, 3), {'a': b'\\x00\\x01'}, [0.0, 1.0, 2.0])
    """
    arrays: dict[str, np.ndarray] = {}
    text = json.dumps(_encode(data, arrays), allow_nan=True, separators=(",", ":"))
    buffer = io.BytesIO()
    np.savez(buffer, **{_STATE: np.frombuffer(text.encode("utf-8"), np.uint8)}, **arrays)
    payload = buffer.getvalue()
    return f"rebcosim-checkpoint {FORMAT} sha256={hashlib.sha256(payload).hexdigest()}\n".encode() + payload


def from_bytes(blob: bytes, where: str = "checkpoint") -> dict:
    """Read :func:`to_bytes` back; :class:`CheckpointError` naming ``where`` and what is wrong with it."""
    match = _HEADER.match(blob)
    if match is None:
        raise CheckpointError(f"{where}: not a rebcosim checkpoint (no 'rebcosim-checkpoint' line at its start)")
    if int(match.group(1)) != FORMAT:
        raise CheckpointError(f"{where}: checkpoint format {int(match.group(1))}, this rebcosim reads {FORMAT}")
    payload = blob[match.end() :]
    if hashlib.sha256(payload).hexdigest() != match.group(2).decode():
        raise CheckpointError(f"{where}: damaged (its SHA-256 does not match the one it carries)")
    try:
        with np.load(io.BytesIO(payload), allow_pickle=False) as archive:
            members = {name: archive[name] for name in archive.files}
        tree = json.loads(members.pop(_STATE).tobytes().decode("utf-8"))
        return _decode(tree, members)
    except (ValueError, KeyError, OSError, zipfile.BadZipFile, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{where}: unreadable ({type(exc).__name__}: {exc})") from None


def read_checkpoint(path) -> dict:
    """One checkpoint file's data; :class:`CheckpointError` when it is damaged or not a checkpoint."""
    path = Path(path)
    try:
        blob = path.read_bytes()
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    data = from_bytes(blob, str(path))
    problem = _structure_problem(data)
    if problem:
        raise CheckpointError(f"{path}: not a complete checkpoint ({problem})")
    return data


def _structure_problem(data) -> str | None:
    """What a decoded checkpoint lacks of what resuming reads (None: nothing)."""
    driver = data.get("driver") if isinstance(data, dict) else None
    if not isinstance(driver, dict):
        return "no driver state"
    for key, types in _DRIVER_KEYS.items():
        if not isinstance(driver.get(key), types) or isinstance(driver.get(key), bool):
            return f"driver.{key} is missing or of the wrong type"
    if not all(isinstance(v, bytes) for v in driver["units"].values()):
        return "driver.units holds something other than serialised FMU states"
    coupling = driver["coupling"]
    if any(k not in coupling for k in _COUPLING_KEYS) or not isinstance(coupling["current"], np.ndarray):
        return "driver.coupling is incomplete"
    mark = data.get("recorder")
    if mark is not None and not (isinstance(mark, dict) and all(isinstance(mark.get(k), int) for k in _MARK_KEYS)):
        return "recorder mark is incomplete"
    return None


# ------------------------------------------------------------------------------------------------ finding one


def checkpoints(run_dir) -> list[Path]:
    """The checkpoint files of a run folder, oldest first."""
    return _numbered(run_dir, _NAME)


def _numbered(run_dir, pattern) -> list[Path]:
    folder = Path(run_dir) / CHECKPOINT_DIR
    if not folder.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := pattern.match(p.name))]
    return [p for _, p in sorted(found)]


def latest_checkpoint(run_dir) -> tuple[Path, dict]:
    """The newest checkpoint of a run folder whose checksum holds: (path, data). Raises :class:`CheckpointError`.

    Damaged newer checkpoints are passed over with a :class:`CheckpointWarning` that names them and the one used.
    """
    files = checkpoints(run_dir)
    if not files:
        old = _numbered(run_dir, _OLD_NAME)
        if old:
            raise CheckpointError(
                f"{old[-1]}: a checkpoint of the former pickle format, which resume does not load (reading a "
                "pickle can run any code); start the run again to write checkpoints of the current format"
            )
        raise CheckpointError(f"{Path(run_dir)}: no checkpoints (run with --checkpoint-every N to write them)")
    damaged = []
    for path in reversed(files):
        try:
            data = read_checkpoint(path)
        except CheckpointError as exc:
            damaged.append(exc)
            continue
        if damaged:
            warnings.warn(
                CheckpointWarning(
                    "; ".join(str(e) for e in damaged) + f"; resuming from the older checkpoint {path.name} instead"
                ),
                stacklevel=2,
            )
        return path, data
    raise CheckpointError(
        f"{Path(run_dir)}: none of the {len(files)} checkpoint files can be used:\n  "
        + "\n  ".join(str(e) for e in damaged)
    )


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
