"""Tape shell: cost of a static load step of the seed tape, and `static` against `relax` on the same history.

The load is the seed's pattern (opposite out-of-plane line loads q on the two edges, docs/design.md §1) ramped in
10 % increments to q_max (60 N/m: the onset of yield at the clips at 250 µm). Figures per resolution:
average wall time per step, linear solves (Newton + chord steps), factorisations, tangent and residual
evaluations, chord steps and the time split. Because the machine is shared, each case also gets a *modelled*
time: its operation counts times the median cost of each operation (tangent, residual, band Cholesky,
triangular solves) measured in the same run, and the cases run interleaved in rounds (5 at 250 µm, 3 at 100 µm),
each reporting its fastest round, all rounds' walls and the CPU time the hypervisor stole from the machine during
each round (`steal`, /proc/stat: the share of the noise that is not this process's own). Baselines in the same run, on
the same histories: the band factorised whole by LAPACK dpbtrf (one core) in place of the two-way dissection of
models/sph/shell/band.py (two halves on two threads); the same code on one numba thread (serial kernels and halves:
bit-identical results); at 250 µm the solver without the corotated chord steps (``corotate=False, chord_policy="rate",
line_search="residual"``); the solver without its searched predictor (``PLAIN_PREDICTOR``, ``predictor="plain",
relax_membrane=False``: the full continuation of the last increment, no search along it, no membrane relaxation of it or
of the Newton steps); the step without its one-thread BLAS limit (``blas_threads=None``: OpenBLAS's own threads, whose
spinning workers compete with numba's); 3 increments with a sparse LU (SuperLU) in place of the banded Cholesky.
Then `relax` (kinetic damping) against `static` on the same history on a short tape (9 mm, 500 µm): speed ratio
and the differences in θ and von Mises.
Run: ``python benchmarks/run.py shell`` (``--quick``: 250 µm, 3 increments).
"""

from __future__ import annotations

import time

import numpy as np

from rebcosim.models.common import CouplingGrid, TapeGeometry
from rebcosim.models.sph import ShellConfig, ShellModel

Q_MAX = 60.0  # N/m per edge
# the baseline solver: no corotated chords, no searched predictor, no membrane relaxation
BASELINE = {
    "corotate": False,
    "chord_policy": "rate",
    "line_search": "residual",
    "predictor": "plain",
    "relax_membrane": False,
}
# the solver without its searched predictor: the full continuation of the last increment, no search along it, no
# membrane relaxation of it or of the Newton steps
PLAIN_PREDICTOR = {"predictor": "plain", "relax_membrane": False}


def _load(grid, q):
    i, _ = grid.cell_ij(np.arange(grid.n_cells))
    f = np.zeros((grid.n_cells, 3))
    f[i == 0, 2] = -q * grid.hx
    f[i == grid.nw - 1, 2] = q * grid.hx
    return f


def _steal():
    """CPU time the hypervisor has taken from this virtual machine so far [s] (Linux /proc/stat; None elsewhere)."""
    import os

    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def _history(grid, dx, n_steps, **cfg):
    model = ShellModel(grid, config=ShellConfig(dx=dx, **cfg))
    rows = []
    for s in range(1, n_steps + 1):
        t0, s0 = time.perf_counter(), _steal()
        rep = model.step(float(s - 1), 1.0, _load(grid, Q_MAX * s / 10))
        rep["wall"] = time.perf_counter() - t0
        s1 = _steal()
        rep["steal"] = s1 - s0 if s0 is not None and s1 is not None else float("nan")
        rows.append(rep)
    return model, rows


def _summary(rows, costs=None):
    keys = ("iterations", "factorisations", "tangents", "residuals", "chord_iterations", "increments")
    out = {f"{k}_per_step": float(np.mean([r[k] for r in rows])) for k in keys}
    out["time_per_step_s"] = float(np.mean([r["wall"] for r in rows]))
    # CPU time stolen by the hypervisor during the steps (both cores), per step: the machine's share of the noise
    out["steal_per_step_s"] = float(np.mean([r.get("steal", float("nan")) for r in rows]))
    for k in ("time_assemble", "time_factorise", "time_solve", "time_residual"):
        out[f"{k}_per_step_s"] = float(np.mean([r[k] for r in rows]))
    if costs is not None:
        out["modelled_s_per_step"] = (
            out["tangents_per_step"] * costs["tangent_s"]
            + out["factorisations_per_step"] * costs["factorise_s"]
            + out["residuals_per_step"] * costs["residual_s"]
            + out["iterations_per_step"] * costs["solve_s"]
        )
    return out


def _operation_costs(grid, dx, repeats=5):
    """Median cost [s] of one tangent, residual, band Cholesky and solve pair at a mildly deformed state, under
    the one-thread BLAS limit of a step (ShellConfig.blas_threads)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _timed_operations(grid, dx, repeats)


def _timed_operations(grid, dx, repeats):
    from threadpoolctl import threadpool_limits

    from rebcosim.models.sph.shell.band import SplitBandCholesky
    from rebcosim.models.sph.solvers import shell_newton

    model = ShellModel(grid, config=ShellConfig(dx=dx))
    disc = model.disc
    rng = np.random.default_rng(0)
    u = 1e-10 * rng.standard_normal((disc.n, 3))
    w = 1e-7 * rng.standard_normal((disc.n, 3))
    u[disc.fixed] = 0.0
    w[disc.fixed] = 0.0
    k = disc.tangent(u, w, model._ep)[4]
    workspace, workspace_whole = {}, {}
    factor = shell_newton._factorise(k)
    rhs = np.ones(k.shape[0])

    def whole_band():
        with threadpool_limits(limits=1, user_api="blas"):
            return SplitBandCholesky(k, workspace_whole, dissect=False)

    whole = whole_band()

    def median(fn, n=repeats):
        times = []
        for _ in range(n):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        return float(np.median(times))

    return {
        "tangent_s": median(lambda: disc.tangent(u, w, model._ep)),
        "residual_s": median(lambda: disc.forces(u, w, model._ep)),
        "factorise_s": median(lambda: shell_newton._factorise(k, workspace), 3),
        "factorise_whole_band_s": median(lambda: whole_band(), 3),
        "solve_s": median(lambda: factor.solve(rhs)),
        "solve_whole_band_s": median(lambda: whole.solve(rhs)),
        "half_band": int(getattr(factor, "kd", -1)),
    }


def run(quick: bool) -> dict:
    import numba
    from threadpoolctl import threadpool_limits

    from rebcosim.models.sph.shell import band
    from rebcosim.models.sph.solvers import shell_newton

    grid_ci = CouplingGrid(nw=10, nl=45, length=45e-3, width=4e-3)
    result = {"q_max_N_per_m": Q_MAX, "numba_threads_available": numba.config.NUMBA_NUM_THREADS}
    n_steps = 3 if quick else 10
    threads_before = numba.get_num_threads()
    grid_prod = CouplingGrid(nw=20, nl=90, length=45e-3, width=4e-3)
    # (label, dx, grid, increments, numba threads, config overrides, factorisation); "whole band": LAPACK
    # dpbtrf of the whole band (no two-way dissection, models/sph/shell/band.py)
    cases = [
        ("250um_2thr", 250e-6, grid_ci, n_steps, 2, {}, "dissection"),
        ("250um_1thr", 250e-6, grid_ci, n_steps, 1, {}, "dissection"),
        ("250um_whole-band_2thr", 250e-6, grid_ci, n_steps, 2, {}, "whole band"),
        ("250um_baseline_2thr", 250e-6, grid_ci, n_steps, 2, BASELINE, "dissection"),
        ("250um_reuse_2thr", 250e-6, grid_ci, n_steps, 2, {"reuse_factorisation": True}, "dissection"),
        ("250um_plain-predictor_2thr", 250e-6, grid_ci, n_steps, 2, PLAIN_PREDICTOR, "dissection"),
        ("250um_blas-unlimited_2thr", 250e-6, grid_ci, n_steps, 2, {"blas_threads": None}, "dissection"),
    ]
    if not quick:
        cases += [
            ("100um_2thr", 100e-6, grid_prod, 10, 2, {}, "dissection"),
            ("100um_whole-band_2thr", 100e-6, grid_prod, 10, 2, {}, "whole band"),
            ("100um_plain-predictor_2thr", 100e-6, grid_prod, 10, 2, PLAIN_PREDICTOR, "dissection"),
            ("100um_blas-unlimited_2thr", 100e-6, grid_prod, 10, 2, {"blas_threads": None}, "dissection"),
        ]
    dissection = shell_newton._factorise

    def whole_band(k, workspace=None):
        try:
            with threadpool_limits(limits=1, user_api="blas"):
                return band.SplitBandCholesky(k, workspace, dissect=False)
        except np.linalg.LinAlgError:
            return dissection(k, workspace)

    try:
        # warm the numba caches (serial and colour-parallel kernels) so that compilation is not timed
        for threads, nw, dx in ((1, 2, 1e-3), (2, 4, 500e-6)):  # 2 threads: 416 active particles, parallel
            numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
            warm = CouplingGrid(nw=nw, nl=9, length=45e-3, width=4e-3)
            ShellModel(warm, config=ShellConfig(dx=dx)).step(0.0, 1.0, _load(warm, 1.0))
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        costs = {"250um": _operation_costs(grid_ci, 250e-6)}
        if not quick:
            costs["100um"] = _operation_costs(grid_prod, 100e-6, repeats=3)
        result["operation_costs"] = costs
        # the cases interleaved in rounds (the machine's speed drifts by up to 2× within minutes): each case's wall
        # is the fastest round's; the counts are the same in every round (deterministic solver)
        rounds = 1 if quick else 5
        for rnd in range(rounds):
            for label, dx, grid, steps, threads, overrides, factorisation in cases:
                if dx < 2e-4 and rnd >= 3:
                    continue  # 100 µm: three rounds (~20 s a history)
                numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
                shell_newton._factorise = whole_band if factorisation == "whole band" else dissection
                try:
                    model, rows = _history(grid, dx, steps, **overrides)
                finally:
                    shell_newton._factorise = dissection
                res_cost = costs[label.split("_")[0]]
                entry = _summary(rows, res_cost)
                previous = result.get(f"static_{label}")
                walls = (previous["time_per_step_rounds_s"] if previous else []) + [entry["time_per_step_s"]]
                steals = (previous["steal_per_step_rounds_s"] if previous else []) + [entry["steal_per_step_s"]]
                if previous and previous["time_per_step_s"] <= entry["time_per_step_s"]:
                    previous["time_per_step_rounds_s"] = walls
                    previous["steal_per_step_rounds_s"] = steals
                    continue
                if steps > 3:
                    entry["first_3_steps"] = _summary(rows[:3], res_cost)
                entry["time_per_step_rounds_s"] = walls
                entry["steal_per_step_rounds_s"] = steals
                entry["n_particles"] = int(model.disc.n)
                entry["n_dof"] = int(6 * model.disc.free_ids.size)
                entry["numba_threads"] = numba.get_num_threads()
                entry["factorisation"] = factorisation
                entry["theta_mid_rad"] = float(model.theta().max())
                entry["max_von_mises_MPa"] = model.outputs()["max_von_mises"] / 1e6
                result[f"static_{label}"] = entry
        # the same Newton iterations on a sparse LU (SuperLU, fill-reducing order) instead of the banded
        # Cholesky, 250 µm, 3 increments, 2 threads
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        banded = shell_newton._factorise

        def sparse_lu(k, workspace=None):
            factor = shell_newton._SparseLU(k)
            factor.kd = band.bandwidth(k)  # the band's cost figure, so the chord decisions are the same
            return factor

        shell_newton._factorise = sparse_lu
        try:
            model, rows = _history(grid_ci, 250e-6, 3)
        finally:
            shell_newton._factorise = banded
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
    # one untimed static step first: a solver's first use in a process loads its numba kernels from the cache
    ShellModel(small, geometry=geometry, config=ShellConfig(dx=0.5e-3)).step(0.0, 1.0, _load(small, Q_MAX / 10))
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
