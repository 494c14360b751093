"""Cost of recording one macro-step (master/recorder.py) against per-row HDF5 writes, in the same process.

System: two synthetic units whose outputs are a 1000-vector and 5 scalars each (the size of the tape's
coupling at 20 × 50 cells), plus the per-step table. Figures, in µs per accepted macro-step:

- ``recorder_us``: :class:`Recorder` with its default flush interval (1 s of wall time);
- ``recorder_flush_every_step_us``: the same with ``flush_interval = 0`` (every step on disk at once);
- ``per_row_h5py_us`` (baseline): the straightforward recorder — resize and write every dataset and flush the
  file after every step (SWMR);
- ``copy_only_us`` (floor): copying the output buffers into Python lists, nothing written.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import h5py
import numpy as np

from rebcosim.master.prepare import Recorded
from rebcosim.master.recorder import Recorder

N_VECTOR, N_SCALARS = 1000, 5


class _Unit:
    def __init__(self, n):
        self.values = np.linspace(0.0, 1.0, n)

    def port(self, names):
        return list(names)

    def get(self, port):
        self.values += 1e-3
        return self.values


def _record(t: float) -> SimpleNamespace:
    """A StepRecord-shaped record (the runner loads this file outside sys.modules: no dataclasses here)."""
    return SimpleNamespace(
        t=t,
        H=1e-3,
        iterations=3,
        residuals=[1e-3, 1e-6, 1e-9],
        relaxation=0.5,
        energy_residual=1e-9,
        wall_units={"a": 1e-4, "b": 1e-4},
        wall_master=1e-5,
        rejected=0,
    )


def _resolved():
    recorded = []
    for unit, base in (("a", "theta"), ("b", "F")):
        recorded.append(Recorded(unit, base, tuple(f"{base}[{i}]" for i in range(1, N_VECTOR + 1)), True))
        recorded += [Recorded(unit, f"s{k}", (f"s{k}",), False) for k in range(N_SCALARS)]
    model = SimpleNamespace(units={"a": None, "b": None})
    return SimpleNamespace(
        recorded=recorded,
        model=model,
        scheme=SimpleNamespace(max_iterations=10, bonds=(), kind="gauss_seidel", hold="zoh", iteration="tolerance"),
        name="bench",
        document=lambda: {"name": "bench"},
        to_toml=lambda: 'name = "bench"\n',
    )


def _sim():
    n = N_VECTOR + N_SCALARS
    return SimpleNamespace(t=0.0, units={"a": _Unit(n), "b": _Unit(n)})


def _time_recorder(folder: Path, steps: int, flush_interval: float) -> float:
    sim = _sim()
    recorder = Recorder(folder, _resolved(), log=True, flush_interval=flush_interval)
    recorder.on_start(sim)
    start = time.perf_counter()
    for k in range(steps):
        recorder.on_step(sim, _record((k + 1) * 1e-3))
    recorder.on_end(sim)
    return (time.perf_counter() - start) / steps


def _time_per_row(folder: Path, steps: int) -> float:
    sim = _sim()
    f = h5py.File(folder / "naive.h5", "w", libver="latest")
    datasets = []
    for unit in ("a", "b"):
        datasets.append((unit, None, f.create_dataset(f"{unit}/v", (0, N_VECTOR), maxshape=(None, N_VECTOR))))
        for k in range(N_SCALARS):
            datasets.append((unit, N_VECTOR + k, f.create_dataset(f"{unit}/s{k}", (0,), maxshape=(None,))))
    columns = [f.create_dataset(f"steps/c{k}", (0,), maxshape=(None,)) for k in range(11)]
    f.swmr_mode = True
    start = time.perf_counter()
    for step in range(steps):
        values = {unit: sim.units[unit].get(None) for unit in ("a", "b")}
        for unit, index, ds in datasets:
            ds.resize(step + 1, axis=0)
            ds[step] = values[unit][:N_VECTOR] if index is None else values[unit][index]
        for ds in columns:
            ds.resize(step + 1, axis=0)
            ds[step] = 1.0
        f.flush()
    elapsed = (time.perf_counter() - start) / steps
    f.close()
    return elapsed


def _time_copy(steps: int) -> float:
    sim = _sim()
    rows = []
    start = time.perf_counter()
    for _ in range(steps):
        for unit in ("a", "b"):
            rows.append(sim.units[unit].get(None).copy())
    return (time.perf_counter() - start) / steps


def run(quick: bool) -> dict:
    steps = 200 if quick else 3000
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        buffered = _time_recorder(tmp / "r1", steps, flush_interval=1.0)
        every = _time_recorder(tmp / "r2", steps, flush_interval=0.0)
        naive = _time_per_row(tmp, steps)
    copy = _time_copy(steps)
    return {
        "steps": steps,
        "scalars_per_step": 2 * (N_VECTOR + N_SCALARS),
        "recorder_us": round(buffered * 1e6, 1),
        "recorder_flush_every_step_us": round(every * 1e6, 1),
        "per_row_h5py_us": round(naive * 1e6, 1),
        "copy_only_us": round(copy * 1e6, 1),
        "speedup_vs_per_row": round(naive / buffered, 1),
    }
