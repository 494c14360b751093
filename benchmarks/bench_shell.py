"""Tape shell: cost of a static load step of the seed tape, and `static` against `relax` on the same history.

The load is the seed's pattern (opposite out-of-plane line loads q on the two edges, DESIGN.md §1) ramped in
10 % increments to q_max (60 N/m: the onset of yield at the clips at 250 µm). Figures per resolution:
average wall time per step, linear solves (Newton + chord steps), factorisations, chord steps and the time
split. The 250 µm history runs with 1 and 2 numba threads (the kernels are colour-parallel and give
bit-identical results with any thread count); a baseline in the same run repeats 3 increments with a sparse
LU (SuperLU) in place of the banded Cholesky. Then `relax` (kinetic damping) against `static` on the same
history on a short tape (9 mm, 500 µm): speed ratio and the differences in θ and von Mises.
Run: ``python benchmarks/run.py shell`` (``--quick``: 250 µm, 3 increments).
"""

from __future__ import annotations

import time

import numpy as np

from rebcosim.models.common import CouplingGrid, TapeGeometry
from rebcosim.models.sph import ShellConfig, ShellModel

Q_MAX = 60.0  # N/m per edge


def _load(grid, q):
    i, _ = grid.cell_ij(np.arange(grid.n_cells))
    f = np.zeros((grid.n_cells, 3))
    f[i == 0, 2] = -q * grid.hx
    f[i == grid.nw - 1, 2] = q * grid.hx
    return f


def _history(grid, dx, n_steps, **cfg):
    model = ShellModel(grid, config=ShellConfig(dx=dx, **cfg))
    rows = []
    for s in range(1, n_steps + 1):
        t0 = time.perf_counter()
        rep = model.step(float(s - 1), 1.0, _load(grid, Q_MAX * s / 10))
        rep["wall"] = time.perf_counter() - t0
        rows.append(rep)
    return model, rows


def _summary(rows):
    keys = ("iterations", "factorisations", "chord_iterations", "increments")
    out = {f"{k}_per_step": float(np.mean([r[k] for r in rows])) for k in keys}
    out["time_per_step_s"] = float(np.mean([r["wall"] for r in rows]))
    for k in ("time_assemble", "time_factorise", "time_solve", "time_residual"):
        out[f"{k}_per_step_s"] = float(np.mean([r[k] for r in rows]))
    return out


def run(quick: bool) -> dict:
    import numba

    from rebcosim.models.sph import shell_solvers

    grid_ci = CouplingGrid(nw=10, nl=45, length=45e-3, width=4e-3)
    result = {"q_max_N_per_m": Q_MAX, "numba_threads_available": numba.config.NUMBA_NUM_THREADS}
    # warm the numba cache so compilation is not timed
    warm = CouplingGrid(nw=2, nl=9, length=45e-3, width=4e-3)
    ShellModel(warm, config=ShellConfig(dx=1e-3)).step(0.0, 1.0, _load(warm, 1.0))
    n_steps = 3 if quick else 10
    threads_before = numba.get_num_threads()
    cases = [("250um", 250e-6, grid_ci, n_steps, (1, 2), (False, True))]
    if not quick:
        cases.append(("100um", 100e-6, CouplingGrid(nw=20, nl=90, length=45e-3, width=4e-3), 3, (2,), (False,)))
    try:
        for name, dx, grid, steps, thread_counts, reuses in cases:
            for threads in thread_counts:
                numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
                for reuse in reuses:
                    model, rows = _history(grid, dx, steps, reuse_factorisation=reuse)
                    entry = _summary(rows)
                    entry["n_particles"] = int(model.disc.n)
                    entry["n_dof"] = int(6 * model.disc.free_ids.size)
                    entry["numba_threads"] = numba.get_num_threads()
                    entry["theta_mid_rad"] = float(model.theta().max())
                    entry["max_von_mises_MPa"] = model.outputs()["max_von_mises"] / 1e6
                    label = f"static_{name}_{'reuse' if reuse else 'fresh'}_{threads}thr"
                    result[label] = entry
        # baseline in the same run: the same Newton iterations on a sparse LU (SuperLU, fill-reducing order)
        # instead of the banded Cholesky, 250 µm, 3 increments, 2 threads
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        band = shell_solvers._factorise
        shell_solvers._factorise = shell_solvers._SparseLU
        try:
            model, rows = _history(grid_ci, 250e-6, 3)
        finally:
            shell_solvers._factorise = band
        result["baseline_sparse_lu_250um_3steps_2thr"] = _summary(rows)
        model, rows = _history(grid_ci, 250e-6, 3)
        result["band_cholesky_250um_3steps_2thr"] = _summary(rows)
    finally:
        numba.set_num_threads(threads_before)
    # relax against static on the same history, on a short tape (kinetic damping needs ~1e5 pseudo-steps per
    # increment even there: the shell's membrane/bending stiffness ratio sets its condition number)
    small = CouplingGrid(nw=4, nl=9, length=9e-3, width=2e-3)
    geometry = TapeGeometry(length=9e-3, width=2e-3, thickness=50e-6, clip_length=2e-3)
    n_cmp = 1 if quick else 2
    runs = {}
    for solver in ("static", "relax"):
        model = ShellModel(small, geometry=geometry, config=ShellConfig(dx=0.5e-3, solver=solver, relax_rtol=1e-6))
        t0 = time.perf_counter()
        rows = [model.step(float(s), 1.0, _load(small, Q_MAX * (s + 1) / 10)) for s in range(n_cmp)]
        runs[solver] = (model, time.perf_counter() - t0, rows)
    (m_s, t_s, _), (m_r, t_r, rows_r) = runs["static"], runs["relax"]
    vm_s, vm_r = m_s.von_mises(), m_r.von_mises()
    result["relax_vs_static_9mm_500um"] = {
        "increments": n_cmp,
        "n_particles": int(m_s.disc.n),
        "static_s": t_s,
        "relax_s": t_r,
        "speed_ratio_relax_over_static": t_r / t_s,
        "relax_pseudo_steps_per_increment": float(np.mean([r["iterations"] for r in rows_r])),
        "max_theta_rad": float(np.abs(m_s.theta()).max()),
        "max_abs_dtheta_rad": float(np.abs(m_s.theta() - m_r.theta()).max()),
        "max_rel_dvon_mises": float(np.abs(vm_s - vm_r).max() / vm_s.max()),
    }
    return result
