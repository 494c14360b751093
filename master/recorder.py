"""Results written as the run goes: an HDF5 file (SWMR, flushed as it goes) and a preCICE-like iteration log.

:class:`Recorder` is an observer of the driver (:class:`rebcosim.master.cosim.CoSimulation`). ``results.h5``:

``/time``                      (n,)     time of each recorded row [s]; row 0 is the initial state at t0
``/outputs/<unit>/<name>``     (n,) or (n, N)  a scalar output, or a vector port ``name[1..N]`` as a 2-D dataset
                                        (attribute ``variables``: the FMI names of the columns); float64 for
                                        Real outputs, int32 for Integer and Enumeration ones, bool for Boolean,
                                        UTF-8 strings for String (attribute ``fmi_type``: the FMI type)
``/steps/<column>``            (m,)     one row per accepted macro-step: ``t`` (its end), ``H``, ``iterations``,
                                        ``rejected``, ``residual`` (last norm), ``relaxation``, ``energy_residual``,
                                        ``error`` (step doubling), ``wall_master``; ``/steps/wall/<unit>`` wall
                                        time in each unit [s]; ``/steps/energy/<port>`` each power-bond port's
                                        energy residual [J]; ``/steps/extra/<column>`` acceleration columns;
                                        ``/steps/residuals`` (m, max_iterations) residual history (NaN-padded)

The root attributes hold the resolved scenario (``scenario``: JSON, ``scenario_toml``: TOML) and the rebcosim
version; ``ended``, when a unit ended the simulation before the stop time (fmi2Terminated), says which, when, and
where the rows end (written when the run closes the file). The file is opened in HDF5's
single-writer/multiple-reader mode (``libver="latest"``, ``swmr_mode``): HDF5 keeps a SWMR file consistent on disk
at every moment, so a run killed at any point leaves a file that opens and holds every row flushed before the kill.
Rows are buffered in Python lists and written one slab per dataset at each flush: after every step when steps take
longer than ``flush_interval`` (default 1 s of wall time), else once per interval, so a kill loses at most that much
computing (h5py costs ~50-300 µs per dataset write on this machine; per-row writes of ~20 datasets would dominate a
fast loop).

A recorded output that turns NaN/inf stops the run (:class:`NonFiniteOutput`) instead of recording wrong
numbers; the rows before it are kept.

``iterations.log`` has one line per accepted step with the columns of preCICE's iterations/convergence
logs (TimeWindow, Time, H, Iterations, ResNorm, Relaxation, EnergyResidual, Rejected, wall times), flushed
with the HDF5 file. Fields a record does not carry are written as NaN, so the recorder runs with any scheme.
"""

from __future__ import annotations

import contextlib
import ctypes
import datetime as _dt
import json
import math
import os
import re
import time
from pathlib import Path

import h5py
import numpy as np

from .checkpoint import CheckpointError
from .errors import MasterError

RESULTS = "results.h5"
#: HDF5 files whose writes failed, kept open to the end of the process (see :meth:`Recorder._fail`)
_ABANDONED: list = []
LOG = "iterations.log"
STEP_COLUMNS = ("t", "H", "iterations", "rejected", "residual", "relaxation", "energy_residual", "error", "wall_master")
_INT_COLUMNS = ("iterations", "rejected")


#: HDF5 dtype of a recorded output by its FMI type
_DTYPES = {"Real": "f8", "Integer": "i4", "Enumeration": "i4", "Boolean": "?", "String": h5py.string_dtype()}


def _nan_if_none(value) -> float:
    return math.nan if value is None else float(value)


def _energy_value(value) -> float:
    """A record's energy residual: a number, or a list/dict of per-bond values (summed)."""
    if value is None:
        return math.nan
    if isinstance(value, dict):
        value = list(value.values())
    if isinstance(value, (list, tuple, np.ndarray)):
        flat = np.asarray(value, dtype=float).ravel()
        return float(flat.sum()) if flat.size else math.nan
    return float(value)


class Recorder:
    """Writes ``results.h5`` and ``iterations.log`` in ``out_dir`` as the driver runs.

    Parameters
    ----------
    out_dir : Path — the run folder (created)
    resolved : Prepared — what to record (``resolved.recorded``) and the scenario to store (master/prepare.py)
    every : int — record the outputs every n-th accepted step (the last step always)
    log : bool — write ``iterations.log``
    resume : dict | None — a :meth:`mark` from a checkpoint: keep that many rows of an existing run, drop the rest
    flush_interval : float — write buffered rows to disk and flush when this much wall time [s] has passed since
        the last flush (0: after every step). A killed run loses at most that much computed time.
    """

    def __init__(
        self,
        out_dir,
        resolved,
        every: int = 1,
        log: bool = True,
        resume: dict | None = None,
        flush_interval: float = 1.0,
    ):
        self.out_dir = Path(out_dir)
        self.flush_interval = float(flush_interval)
        self._buffers: dict[str, tuple[h5py.Dataset, list]] = {}
        self._last_flush = time.perf_counter()
        self.resolved = resolved
        self.every = int(every)
        self.log_enabled = log
        self.resume = resume
        self.file: h5py.File | None = None
        self.rows = 0  # rows of /time
        self.steps = 0  # rows of /steps
        self._pending = False  # the last accepted step's outputs are not written yet (every > 1)
        self._ports = []
        self._log = None
        self._kept: tuple[int, float | None] = (0, None)  # rows on disk after the last flush, and their last time

    # -- bookkeeping for checkpoints -------------------------------------------------------------------------
    def mark(self) -> dict:
        """How far the results go: ``{"rows": …, "steps": …}`` (stored in a checkpoint to resume from).

        Flushes first, so every row it counts is on disk."""
        self.flush()
        return {"rows": self.rows, "steps": self.steps, "pending": self._pending}

    @property
    def path(self) -> Path:
        return self.out_dir / RESULTS

    # -- observer interface -----------------------------------------------------------------------------------
    def on_start(self, sim) -> None:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        old = None
        if self.resume is not None and self.path.exists():
            old = self.path.with_suffix(".h5.interrupted")
            os.replace(self.path, old)
        self._create(sim)
        self._open_log(resuming=self.resume is not None)
        if old is not None:
            try:
                self._copy_from(old, self.resume)
            except BaseException as exc:  # a damaged old file: put it back as it was, drop the new one
                self.close()
                os.replace(old, self.path)
                if isinstance(exc, (OSError, RuntimeError)):
                    raise CheckpointError(
                        f"{self.path}: cannot be read ({exc}); the rows before the checkpoint cannot be restored"
                    ) from None
                raise
            old.unlink()
        elif self.resume is None:
            self._write_outputs(sim, sim_time(sim))
        self.flush()

    def on_step(self, sim, record) -> None:
        try:
            self._write_step(record)
        except OSError as exc:  # the text log's buffer met a full disk
            self._fail(exc)
        if self.steps % self.every == 0:
            self._write_outputs(sim, float(record.t))
            self._pending = False
        else:
            self._pending, self._pending_t = True, float(record.t)
        if time.perf_counter() - self._last_flush >= self.flush_interval:
            self.flush()

    def on_end(self, sim) -> None:
        if self.file is None:
            return
        # the last accepted step's row when it is not written yet (every > 1), if the units still stand at its time
        # (not after a failed step they could not be set back from, nor after fmi2Fatal: FMI 2.0 §2.1.3)
        if self._pending and getattr(sim, "outputs_current", True):
            self._write_outputs(sim, self._pending_t)
        self._pending = False
        self.close()
        ended = getattr(sim, "ended", None)
        if ended is not None:  # a unit ended the simulation: the file says so, and where its rows end
            with h5py.File(self.path, "a") as f:
                f.attrs["ended"] = str(ended)

    def flush(self) -> None:
        """Write every buffered row (one resize and one slab write per dataset) and flush file and log.

        A write that fails (a full disk, a file-size limit) raises one :class:`ResultsWriteError`, and nothing more
        is written; the rows of earlier flushes stay readable."""
        if self.file is None:
            return
        try:
            for ds, rows in self._buffers.values():
                if rows:
                    n = ds.shape[0]
                    ds.resize(n + len(rows), axis=0)
                    ds[n:] = np.asarray(rows, dtype=ds.dtype).reshape((len(rows),) + ds.shape[1:])
                    rows.clear()
            self.file.flush()
            if self._log is not None:
                self._log.flush()
        except (OSError, RuntimeError) as exc:  # h5py raises RuntimeError for some failed writes
            self._fail(exc)
        self._last_flush = time.perf_counter()
        self._kept = (self.rows, self._time_written())

    def _time_written(self) -> float | None:
        ds = self.file["time"]
        return float(ds[ds.shape[0] - 1]) if ds.shape[0] else None

    def _fail(self, exc: BaseException) -> None:
        """Stop writing, then raise one :class:`ResultsWriteError` for ``exc``.

        The HDF5 file is left open and its objects alive (in :data:`_ABANDONED`): after a failed write, closing it
        or deallocating its datasets makes h5py print a traceback for each object, and can crash the process."""
        _ABANDONED.append((self.file, self._buffers))
        self.file, self._buffers = None, {}
        if self._log is not None:
            try:
                self._log.close()
            except OSError:  # the same full disk: already being reported
                pass
            self._log = None
        raise ResultsWriteError(self.path, exc, *self._kept) from None

    def close(self) -> None:
        if self.file is not None:
            self.flush()
            self.file.close()
            self.file = None
        if self._log is not None:
            self._log.close()
            self._log = None

    # -- the HDF5 file -----------------------------------------------------------------------------------------
    def _column(self, parent, name: str, width: int | None = None, dtype: str = "f8") -> list:
        """Create a growable dataset and return the Python list its rows are buffered in until :meth:`flush`."""
        shape = (0,) if width is None else (0, width)
        chunks = (1024,) if width is None else (max(1, 65536 // (8 * width)), width)
        ds = parent.create_dataset(name, shape=shape, maxshape=(None,) + shape[1:], dtype=dtype, chunks=chunks)
        rows: list = []
        self._buffers[ds.name] = (ds, rows)
        return rows

    def _create(self, sim) -> None:
        resolved = self.resolved
        f = h5py.File(self.path, "w", libver="latest")
        f.attrs["scenario"] = json.dumps(resolved.document())
        f.attrs["scenario_toml"] = resolved.to_toml()
        f.attrs["name"] = resolved.name
        f.attrs["created"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        f.attrs["rebcosim_version"] = _version()
        self._buffers = {}
        self._time = self._column(f, "time")
        outputs = f.create_group("outputs")
        # one port per unit over all its recorded variables: one fmi2GetReal per unit and row
        by_unit: dict[str, list] = {}
        for rec in resolved.recorded:
            by_unit.setdefault(rec.unit, []).append(rec)
        self._ports, self._typed = [], []
        for unit_name, recs in by_unit.items():
            group = outputs.create_group(unit_name)
            names, targets = [], []
            unit = sim.units[unit_name]
            for rec in recs:
                kind = getattr(rec, "kind", "Real")
                rows = self._column(group, rec.name, len(rec.vars) if rec.vector else None, _DTYPES[kind])
                group[rec.name].attrs["variables"] = list(rec.vars)
                group[rec.name].attrs["fmi_type"] = kind
                if kind != "Real":  # read by name with the type's own fmi2Get call, one per dataset and row
                    self._typed.append((unit, kind, list(rec.vars), rows, rec.vector))
                    continue
                start = len(names)
                names.extend(rec.vars)
                targets.append((rows, slice(start, len(names)) if rec.vector else start))
            if names:
                self._ports.append((unit, unit.port(names), targets, unit_name, names))
        steps = f.create_group("steps")
        self._step_rows = {
            column: self._column(steps, column, dtype="i8" if column in _INT_COLUMNS else "f8")
            for column in STEP_COLUMNS
        }
        self._max_iter = resolved.scheme.max_iterations if resolved.scheme is not None else 1
        self._residual_rows = self._column(steps, "residuals", self._max_iter)
        bonds = resolved.scheme.bonds if resolved.scheme is not None else ()
        ports_energy = [f"{b.force}|{side}" for b in bonds for side in "Fx"]
        columns = getattr(getattr(sim, "acceleration", None), "log_columns", dict)()
        extra = sorted(k for k, v in columns.items() if isinstance(v, (int, float, np.number)))
        self._groups = {}
        for group, names in (("wall", list(resolved.model.units)), ("energy", ports_energy), ("extra", extra)):
            sub = steps.create_group(group)
            self._groups[group] = [(name, self._column(sub, name)) for name in names]
        f.swmr_mode = True
        self.file = f
        self.rows = self.steps = 0

    def _write_outputs(self, sim, t: float) -> None:
        values = [unit.get(port).copy() for unit, port, *_ in self._ports]
        for (*_, unit_name, names), row in zip(self._ports, values, strict=True):
            if not np.all(np.isfinite(row)):
                self.flush()  # keep every row up to the last finite one
                raise NonFiniteOutput(unit_name, names[int(np.flatnonzero(~np.isfinite(row))[0])], t)
        typed = [unit.get_values(kind, names) for unit, kind, names, *_ in self._typed]
        self._time.append(t)
        for (_, _, targets, *_), row in zip(self._ports, values, strict=True):
            for rows, where in targets:
                rows.append(row[where] if isinstance(where, slice) else float(row[where]))
        for (*_, rows, vector), row in zip(self._typed, typed, strict=True):
            rows.append(row if vector else row[0])
        self.rows += 1

    def _write_step(self, record) -> None:
        residuals = list(getattr(record, "residuals", None) or [])
        row = {
            "t": record.t,
            "H": record.H,
            "iterations": getattr(record, "iterations", 1),
            "rejected": getattr(record, "rejected", 0) or 0,
            "residual": residuals[-1] if residuals else None,
            "relaxation": getattr(record, "relaxation", None),
            "energy_residual": _energy_value(getattr(record, "energy_residual", None)),
            "error": getattr(record, "error", None),
            "wall_master": getattr(record, "wall_master", None),
        }
        for column, rows in self._step_rows.items():
            value = row[column]
            rows.append(int(value) if column in _INT_COLUMNS else _nan_if_none(value))
        history = np.full(self._max_iter, np.nan)
        history[: min(len(residuals), self._max_iter)] = residuals[: self._max_iter]
        self._residual_rows.append(history)
        wall_units = getattr(record, "wall_units", None) or {}
        sources = {"wall": wall_units, "energy": getattr(record, "energy_ports", None) or {}}
        sources["extra"] = getattr(record, "extra", None) or {}
        for group, columns in self._groups.items():
            for name, rows in columns:
                rows.append(_nan_if_none(sources[group].get(name)))
        self.steps += 1
        self._log_step(row, wall_units)

    def _copy_from(self, old: Path, mark: dict) -> None:
        """Copy the first ``mark["rows"]`` output rows and ``mark["steps"]`` step rows of an earlier run."""
        rows, steps = int(mark["rows"]), int(mark["steps"])
        with open_results(old) as src:
            if src["time"].shape[0] < rows or src["steps/t"].shape[0] < steps:
                raise CheckpointError(f"{old}: holds fewer rows than the checkpoint needs ({rows} rows, {steps} steps)")

            def copy(name, obj):
                if not isinstance(obj, h5py.Dataset):
                    return
                n = rows if name == "time" or name.startswith("outputs/") else steps
                if name not in self.file:
                    raise CheckpointError(
                        f"{old}: has a dataset {name!r} that this scenario does not record; resume with the "
                        "scenario the run was started with (output, units and connections unchanged)"
                    )
                target = self.file[name]
                target.resize(n, axis=0)
                if name == "steps/residuals" and obj.shape[1:] != target.shape[1:]:
                    # scheme.max_iterations changed on resume: the residual history is as wide as it; keep the
                    # columns both have, NaN beyond the old width (NaN is the column's "no such iteration")
                    width = min(obj.shape[1], target.shape[1])
                    block = np.full((n, target.shape[1]), np.nan)
                    block[:, :width] = obj[:n, :width]
                    target[...] = block
                    return
                if obj.shape[1:] != target.shape[1:]:
                    raise CheckpointError(
                        f"{old}: dataset {name!r} has rows of shape {obj.shape[1:]}, this scenario records "
                        f"{target.shape[1:]}; resume with the grids and outputs the run was started with"
                    )
                target[...] = obj[:n]

            src.visititems(copy)
        self.rows, self.steps = rows, steps
        self._pending = bool(mark.get("pending", False))
        if self._pending:
            self._pending_t = float(self.file["steps/t"][steps - 1])

    # -- the text log ------------------------------------------------------------------------------------------
    def _columns(self) -> list[str]:
        units = [f"Wall({name})" for name in self.resolved.model.units]
        return ["TimeWindow", "Time", "H", "Iterations", "ResNorm", "Relaxation", "EnergyResidual", "Rejected",
                "WallMaster"] + units  # fmt: skip

    def _open_log(self, resuming: bool) -> None:
        if not self.log_enabled:
            return
        path = self.out_dir / LOG
        kept: list[str] = []
        if resuming and path.exists():
            lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
            header = [line for line in lines if line.startswith("#") or line.lstrip().startswith("TimeWindow")]
            data = [line for line in lines if line not in header]
            kept = header + data[: int(self.resume["steps"])]
        self._log = path.open("w", encoding="utf-8")
        if kept:
            self._log.writelines(kept)
        else:
            scheme = self.resolved.scheme
            label = f"{scheme.kind}/{scheme.hold}/{scheme.iteration}" if scheme is not None else "?"
            self._log.write(f"# rebcosim iteration log: scenario {self.resolved.name}, scheme {label}\n")
            self._log.write("  ".join(f"{c:>14}" for c in self._columns()) + "\n")
        self._log.flush()

    def _log_step(self, row: dict, wall_units: dict) -> None:
        if self._log is None:
            return
        values = [
            f"{self.steps:>14d}",
            f"{row['t']:>14.6e}",
            f"{row['H']:>14.6e}",
            f"{int(row['iterations']):>14d}",
            f"{_nan_if_none(row['residual']):>14.6e}",
            f"{_nan_if_none(row['relaxation']):>14.6e}",
            f"{row['energy_residual']:>14.6e}",
            f"{int(row['rejected']):>14d}",
            f"{_nan_if_none(row['wall_master']):>14.6e}",
        ] + [f"{_nan_if_none(wall_units.get(name)):>14.6e}" for name in self.resolved.model.units]
        self._log.write("  ".join(values) + "\n")


class ResultsWriteError(MasterError):
    """Writing the results failed (a full disk, a file-size limit); the rows flushed before are kept."""

    def __init__(self, path: Path, cause: BaseException, rows: int, t: float | None):
        text = str(cause)
        found = re.search(r"error message = '([^']*)'", text)  # HDF5's message carries the system's in its text
        reason = found.group(1) if found else (getattr(cause, "strerror", None) or text.splitlines()[0])
        kept = f"at least the {rows} rows up to t = {t!r} s written before are kept" if rows else "no rows were kept"
        super().__init__(f"cannot write {path}: {reason} (a full disk or a file-size limit); {kept}")


class NonFiniteOutput(MasterError):
    """A recorded output became NaN or ±inf: the run stops rather than record wrong numbers."""

    def __init__(self, unit: str, variable: str, t: float):
        self.unit, self.variable, self.t = unit, variable, t
        super().__init__(
            f"output {unit}.{variable} is not finite at t = {t!r} s: the coupling is unstable at this macro-step "
            "or the unit diverged (try a smaller experiment.step, Gauss–Seidel, or iteration); the results up to "
            "the last finite row are kept"
        )


def sim_time(sim) -> float:
    """The driver's current time [s] (``sim.t``)."""
    return float(sim.t)


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("rebcosim")
    except Exception:  # not installed (a source checkout on sys.path)
        return "unknown"


def _complete_rows(lengths: list[int], time: np.ndarray | None = None) -> int:
    """Rows every dataset of a group holds; with ``time``, also cut at the first time that does not increase.

    A run killed inside :meth:`Recorder.flush` can leave the datasets of one row group at different lengths, or a
    row resized but not yet written (its fill value, 0): a recorded time never decreases after row 0, so a 0 there
    marks the unwritten row.
    """
    n = min(lengths) if lengths else 0
    if time is not None and n > 1:
        falls = np.flatnonzero(np.diff(time[:n]) < 0)
        if falls.size:
            n = int(falls[0]) + 1
    return n


class ResultsError(ValueError):
    """A results file cannot be read as one; the message names the file (and the dataset) and what is wrong."""


#: metadata reads HDF5 tries before it gives up on a file opened in SWMR mode. Retrying helps a reader racing a live
#: writer; on a file cut short every read past its end fails its checksum, and HDF5's default (100 tries with a
#: growing wait) then takes minutes per read. A killed or finished run's file is read at once.
SWMR_READ_ATTEMPTS = 4


def _hdf5_library():
    """h5py's own libhdf5 (ctypes), found among the libraries this process mapped; None where that fails."""
    try:
        maps = Path("/proc/self/maps").read_text()
        found = sorted(set(re.findall(r"(/\S*/libhdf5-[^/\s]*\.so[^/\s]*|/\S*/libhdf5\.so[^/\s]*)", maps)))
        return ctypes.CDLL(found[0]) if found else None
    except (OSError, IndexError):
        return None


def open_results(path: str | Path) -> h5py.File:
    """A results file opened for reading in SWMR mode (it may belong to a killed run), with at most
    :data:`SWMR_READ_ATTEMPTS` tries per metadata read where h5py's libhdf5 can be reached."""
    fapl = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
    fapl.set_libver_bounds(h5py.h5f.LIBVER_LATEST, h5py.h5f.LIBVER_LATEST)
    library = _hdf5_library()
    if library is not None:
        library.H5Pset_metadata_read_attempts(ctypes.c_int64(fapl.id), ctypes.c_uint(SWMR_READ_ATTEMPTS))
    flags = h5py.h5f.ACC_RDONLY | h5py.h5f.ACC_SWMR_READ
    return h5py.File(h5py.h5f.open(os.fsencode(Path(path)), flags, fapl=fapl))


@contextlib.contextmanager
def _reading(path):
    """:func:`open_results`, with what HDF5 cannot open or read turned into a :class:`ResultsError` naming the file."""
    try:
        f = open_results(path)
    except (OSError, RuntimeError) as exc:
        raise ResultsError(f"{path}: cannot be opened as HDF5 ({exc})") from None
    try:
        with f:
            yield f
    except (OSError, RuntimeError) as exc:  # a read past the end of a file cut short, a damaged object header
        raise ResultsError(f"{path}: cannot be read ({exc})") from None


def _available_memory() -> int:
    """Memory a new allocation can take now [bytes]: MemAvailable of /proc/meminfo, else the free physical pages."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


def _numeric(ds, path, ndims=(1, 2), strings: bool = False) -> h5py.Dataset:
    """``ds`` when it is a numeric dataset of 1 or 2 dimensions (or, with ``strings``, a String output's);
    :class:`ResultsError` naming it otherwise."""
    name = getattr(ds, "name", "?")
    if not isinstance(ds, h5py.Dataset):
        raise ResultsError(f"{path}: {name} is a group where a dataset belongs")
    if strings and h5py.check_string_dtype(ds.dtype) is not None:
        pass
    elif ds.dtype.kind not in "fiub":
        raise ResultsError(f"{path}: dataset {name} holds {ds.dtype} values, expected numbers")
    if ds.ndim not in ndims:
        expected = " or ".join({1: "(n,)", 2: "(n, N)"}[d] for d in ndims)
        raise ResultsError(f"{path}: dataset {name} has shape {ds.shape}, expected {expected}")
    return ds


def _group(f, name: str, path) -> h5py.Group:
    obj = f.get(name)
    if not isinstance(obj, h5py.Group):
        raise ResultsError(f"{path}: no group /{name} (not a results file of rebcosim run)")
    return obj


def _layout(f, path) -> tuple[h5py.Dataset, dict, dict]:
    """/time, the output datasets by "unit.name" and the step datasets by their path in /steps, each checked."""
    if "time" not in f:
        raise ResultsError(f"{path}: no dataset /time (not a results file of rebcosim run)")
    time_ = _numeric(f["time"], path, ndims=(1,))
    outputs = {}
    for unit, group in _group(f, "outputs", path).items():
        if not isinstance(group, h5py.Group):
            raise ResultsError(f"{path}: /outputs/{unit} is a dataset where a unit's group belongs")
        outputs.update({f"{unit}.{name}": _numeric(ds, path, strings=True) for name, ds in group.items()})
    columns: dict = {}

    def collect(name, obj):  # returns None: a value would stop visititems
        if isinstance(obj, h5py.Dataset):
            columns[name] = _numeric(obj, path)

    _group(f, "steps", path).visititems(collect)
    if "t" in columns and columns["t"].ndim != 1:
        raise ResultsError(f"{path}: dataset /steps/t has shape {columns['t'].shape}, expected (m,)")
    return time_, outputs, columns


def _read(ds, rows: int, path) -> np.ndarray:
    try:
        if h5py.check_string_dtype(ds.dtype) is not None:
            return ds.asstr()[:rows]  # str objects, not bytes
        return ds[:rows]
    except (OSError, ValueError) as exc:  # a damaged chunk, a filter HDF5 cannot apply
        raise ResultsError(f"{path}: dataset {ds.name} cannot be read ({exc})") from None


def _bounds(time_, outputs: dict, columns: dict) -> tuple[int, int]:
    """Rows and steps every dataset declares: what :func:`_extent` reads at most."""
    rows = min([time_.shape[0]] + [ds.shape[0] for ds in outputs.values()])
    return rows, min([ds.shape[0] for ds in columns.values()], default=0)


def _fits(datasets: list, rows: int, steps: int, path, steps_from: int) -> None:
    """Refuse to read ``rows`` rows of ``datasets[:steps_from]`` and ``steps`` rows of the rest when that takes
    more than half the memory available (half: what is read is then worked on)."""
    sizes = {ds.name: (rows if i < steps_from else steps) * ds.dtype.itemsize * int(np.prod(ds.shape[1:]))
             for i, ds in enumerate(datasets)}  # fmt: skip
    available = _available_memory()
    if sum(sizes.values()) > available // 2:
        largest = max(sizes, key=sizes.get)
        ds = next(d for d in datasets if d.name == largest)
        raise ResultsError(
            f"{path}: loading it takes {sum(sizes.values()) / 1e9:.3g} GB, more than half the {available / 1e9:.3g} "
            f"GB of memory available; the largest dataset, {largest}, holds {ds.shape[0]} rows of shape {ds.shape[1:]}"
        )


def _extent(time_, columns: dict, rows: int, steps: int, path) -> tuple[int, int, np.ndarray]:
    """Rows and steps of complete data: cut at the first time that does not increase; and /time read up to them."""
    t = _read(time_, rows, path)
    t_steps = _read(columns["t"], steps, path) if "t" in columns else None
    return _complete_rows([rows], t), _complete_rows([steps], t_steps), t


def results_extent(path: str | Path) -> tuple[int, int]:
    """(output rows, step rows) of a results file that :func:`read_results` would return (a killed run's file too).

    Raises :class:`ResultsError` when HDF5 cannot open or read it or it is not laid out as a results file.
    """
    with _reading(path) as f:
        time_, outputs, columns = _layout(f, path)
        rows, steps = _bounds(time_, outputs, columns)
        _fits([time_] + ([columns["t"]] if "t" in columns else []), rows, steps, path, steps_from=1)
        rows, steps, _ = _extent(time_, columns, rows, steps, path)
    return rows, steps


def _scenario(f, path) -> dict:
    text = f.attrs.get("scenario")
    if isinstance(text, bytes):
        text = text.decode("utf-8", errors="replace")
    if not isinstance(text, str):
        shape = getattr(text, "shape", None)
        found = "missing" if text is None else f"a {type(text).__name__}" + (f" of shape {shape}" if shape else "")
        raise ResultsError(f"{path}: attribute 'scenario' of / is {found}, expected the scenario as JSON text")
    try:
        scenario = json.loads(text)
    except ValueError as exc:
        raise ResultsError(f"{path}: attribute 'scenario' of / is not valid JSON ({exc})") from None
    if not isinstance(scenario, dict) or not isinstance(scenario.get("units", {}), dict):
        raise ResultsError(f"{path}: attribute 'scenario' of / is not a scenario (a JSON object with its units)")
    return scenario


def read_results(path: str | Path) -> dict:
    """Load a results file into plain numpy arrays (works on a file whose run was killed).

    Returns ``{"time": (n,), "outputs": {"unit.name": array}, "steps": {"t": …, "wall.<unit>": …},
    "scenario": dict, "ended": str | None}`` (``ended``: why the run ended before its stop time, see above).
    Raises :class:`ResultsError`, naming the file and the dataset or attribute, when HDF5 cannot read it (a file
    cut short), it is not laid out as a results file, or it would take more than half the memory available to
    load.
    """
    with _reading(path) as f:
        time_, outputs, columns = _layout(f, path)
        scenario = _scenario(f, path)
        rows, steps = _bounds(time_, outputs, columns)
        _fits([time_, *outputs.values(), *columns.values()], rows, steps, path, steps_from=1 + len(outputs))
        rows, steps, t = _extent(time_, columns, rows, steps, path)
        out = {"time": t[:rows]}
        out["outputs"] = {key: _read(ds, rows, path) for key, ds in outputs.items()}
        out["steps"] = {name.replace("/", "."): _read(ds, steps, path) for name, ds in columns.items()}
        out["scenario"] = scenario
        ended = f.attrs.get("ended")
        out["ended"] = ended if isinstance(ended, str) or ended is None else str(ended)
    return out
