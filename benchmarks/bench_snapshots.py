"""Shell snapshots (``output.snapshots``): the cost of writing one VTK snapshot and of reading it back for the
report, against the baseline of one static load step of the same shell (what a macro-step costs the unit).

The tape is the seed's (45 × 4 mm, clips 10 mm) at 250 µm (CI) and, without ``--quick``, 100 µm (production),
loaded by opposite out-of-plane edge line loads of 30 N/m (elastic, the K × B∥ pattern of docs/design.md §1).
Figures per resolution: wall time of one load step, of :meth:`ShellModel.write_snapshot` (one .vtu + the .pvd rewritten,
median of 5) and of :func:`rebcosim.fmus.tape_report.read_surface_map` (median of 5), the .vtu size, and the
write time as a fraction of the step.
Run: ``python benchmarks/run.py snapshots`` (``--quick``: 250 µm only).
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from rebcosim.fmus import tape_report
from rebcosim.models.common import CouplingGrid
from rebcosim.models.sph import ShellConfig, ShellModel

Q = 30.0  # N/m per edge: elastic at both resolutions


def _load(grid, q):
    i, _ = grid.cell_ij(np.arange(grid.n_cells))
    f = np.zeros((grid.n_cells, 3))
    f[i == 0, 2] = -q * grid.hx
    f[i == grid.nw - 1, 2] = q * grid.hx
    return f


def _median_time(fn, repeats: int = 5) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _case(grid, dx) -> dict:
    model = ShellModel(grid, config=ShellConfig(dx=dx))
    t0 = time.perf_counter()
    model.step(0.0, 1.0, _load(grid, Q))
    step = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        written = []
        write = _median_time(lambda: written.append(model.write_snapshot(folder, float(len(written)))))
        read = _median_time(lambda: tape_report.read_surface_map(written[-1], 0.0))
        size = written[-1].stat().st_size
    nx, ny = model.shape
    return {
        "particles": nx * ny,
        "step_s": step,
        "write_snapshot_s": write,
        "read_surface_map_s": read,
        "vtu_bytes": size,
        "write_over_step": write / step,
    }


def run(quick: bool) -> dict:
    result = {"edge_load_N_per_m": Q}
    warm = CouplingGrid(nw=10, nl=45, length=45e-3, width=4e-3)
    _case(warm, 250e-6)  # numba compilation and first imports are not timed
    result["250um_10x45"] = _case(warm, 250e-6)
    if not quick:
        result["100um_20x90"] = _case(CouplingGrid(nw=20, nl=90, length=45e-3, width=4e-3), 100e-6)
    return result
