"""PEEC model: full seed cycle (0 → 5 → 0 T at ±1 T/min, α = 18°, θ = 0) at 10×45 and 20×90 cells.

The model runs with its defaults (near-field banded-Cholesky preconditioned CG for the Newton directions);
the first 100 s at 20×90 are also run with dense Cholesky directions.

Baseline: a plain numpy/scipy implementation of the same implicit-Euler step (vectorised numpy power law,
scipy.sparse incidence, J = L + Δt CᵀGC assembled with sparse products, float64 scipy Cholesky, Armijo
backtracking), run over the *same* substeps the model took, with the same Kc per substep, in the same process.
Both run with the same BLAS thread limit (1 thread: on the shared 2-core machine a 2-thread BLAS spins).

    python benchmarks/run.py peec            # full cycles (minutes)
    python benchmarks/run.py peec --quick    # a 30 s ramp only
"""

from __future__ import annotations

import os
import time

import numpy as np
from scipy import sparse
from scipy.linalg import cho_factor, cho_solve
from threadpoolctl import threadpool_limits

from rebcosim.models.common import CouplingGrid
from rebcosim.models.peec import FieldHistory, PeecConfig, PeecModel
from rebcosim.models.peec.loops import _CACHE


def _baseline_step(lmat, cmat, width, length, kc, ec, n, dt, previous, dflux, tol, max_iter=50):
    """One implicit-Euler step by plain numpy/scipy Newton (the textbook form of docs/theory/peec.md §3.1)."""
    current = previous.copy()
    iterations = 0

    def value_grad(i):
        ib = cmat @ i
        ratio = np.abs(ib) / (width * kc)
        volt = length * ec * ratio**n * np.sign(ib)
        cond = n * length * ec / (width * kc) * ratio ** (n - 1)
        pot = np.sum(length * width * kc * ec / (n + 1) * ratio ** (n + 1))
        e = i - previous
        le = lmat @ e
        return 0.5 * e @ le + dt * pot + dflux @ i, le + dt * (cmat.T @ volt) + dflux, cond

    value, grad, cond = value_grad(current)
    for iterations in range(1, max_iter + 1):  # noqa: B007
        jac = lmat + dt * (cmat.T @ sparse.diags(cond) @ cmat).toarray()
        step = -cho_solve(cho_factor(jac, lower=True), grad)
        s = 1.0
        while True:
            trial = current + s * step
            value_t, grad_t, cond_t = value_grad(trial)
            if value_t <= value + 1e-4 * s * (grad @ step) or s < 1e-10:
                break
            s *= 0.5
        current, value, grad, cond = trial, value_t, grad_t, cond_t
        if s * np.max(np.abs(step)) <= tol:
            break
    return current, iterations


def _seed_run(grid, t_end, record_kc=False, solver="auto"):
    """Model run over [0, t_end] in 10 s macro-steps; returns figures and the substep log for the baseline."""
    field = FieldHistory.seed_cycle(peak=5.0, rate=1.0 / 60, angle=np.deg2rad(18))
    config = PeecConfig(field=field, linear_solver=solver)
    _CACHE.clear()
    t0 = time.perf_counter()
    model = PeecModel(grid, config)
    build = time.perf_counter() - t0
    theta = np.zeros(grid.n_cells)
    totals = dict(substeps=0, newton=0, rejected=0, assembly=0.0, factor=0.0, residual=0.0)
    log = []
    t0, c0 = time.perf_counter(), time.process_time()
    torque_peak = 0.0
    while model.t < t_end - 1e-9:
        if record_kc:
            start = model.get_state()
        report = model.step(model.t, min(10.0, t_end - model.t), theta)
        if record_kc:
            log.append((start, report.substep_sizes))
        totals["substeps"] += report.substeps
        totals["newton"] += report.newton_iterations
        totals["rejected"] += report.rejected
        totals["assembly"] += report.time_assembly
        totals["factor"] += report.time_factor
        totals["residual"] += report.time_residual
        totals["factorisations"] = totals.get("factorisations", 0) + report.factorisations
        totals["cg"] = totals.get("cg", 0) + report.cg_iterations
        torque_peak = max(torque_peak, model.outputs(theta)["torque"])
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    figures = {
        "cells": grid.n_cells,
        "t_end_s": t_end,
        "build_L_s": round(build, 3),
        "memory_L_MB": round(model.system.inductance.nbytes / 2**20, 2),
        "memory_dense_MB": round(model.system.memory_bytes / 2**20, 2),
        "wall_s": round(wall, 2),
        "cpu_s": round(cpu, 2),
        "substeps": totals["substeps"],
        "rejected_substeps": totals["rejected"],
        "newton_iterations": totals["newton"],
        "newton_per_substep": round(totals["newton"] / max(totals["substeps"], 1), 2),
        "linear_solver": "pcg" if model._near_field is not None else "cholesky",
        "cholesky_factorisations": totals.get("factorisations", 0),
        "cg_iterations": totals.get("cg", 0),
        "time_assembly_s": round(totals["assembly"], 2),
        "time_factorisation_s": round(totals["factor"], 2),
        "time_residual_linesearch_s": round(totals["residual"], 2),
        "peak_torque_Nm": round(torque_peak, 5),
    }
    return figures, model, log


def _baseline(model, log):
    """Replay the model's substeps with the plain implementation; returns wall time and Newton iterations."""
    system, cfg = model.system, model.config
    bars = system.bars
    cmat = system.incidence.tocsr()
    lmat = system.inductance
    replay = PeecModel(model.grid, cfg)
    theta = np.zeros(model.grid.n_cells)
    wall, cpu, newton = 0.0, 0.0, 0
    for start, sizes in log:
        replay.set_state(start)
        current, flux, t = start["current"].copy(), start["flux"].copy(), float(start["t"])
        for h in sizes:
            t_new = t + h
            kc = replay._kc_bar(t_new, theta, current)  # same Kc as the model (not timed: not the step's solver)
            flux_new = replay._flux(t_new, theta)
            scale = max(np.max(np.abs(current)), np.mean(kc) * min(model.grid.hx, model.grid.hy))
            t0, c0 = time.perf_counter(), time.process_time()
            current, its = _baseline_step(
                lmat,
                cmat,
                bars.width,
                bars.length,
                kc,
                cfg.power_law.ec,
                cfg.power_law.n,
                h,
                current,
                flux_new - flux,
                cfg.newton_tol * scale,
            )
            wall += time.perf_counter() - t0
            cpu += time.process_time() - c0
            newton += its
            flux, t = flux_new, t_new
    # agreement with the model at the end (same substeps: the two solve the same equations to Newton tolerance)
    worst = float(np.max(np.abs(current - model.current)) / np.max(np.abs(model.current)))
    return {
        "wall_s": round(wall, 2),
        "cpu_s": round(cpu, 2),
        "newton_iterations": newton,
        "max_rel_current_difference": worst,
    }


def run(quick: bool = False) -> dict:
    out = {"load_average_1min": os.getloadavg()[0], "blas_threads": 1}
    with threadpool_limits(limits=1, user_api="blas"):
        cases = [("10x45", 30.0 if quick else 600.0, True), ("20x90", 30.0 if quick else 600.0, quick)]
        for label, t_end, with_baseline in cases:
            grid = CouplingGrid.parse(label, length=45e-3, width=4e-3)
            figures, model, log = _seed_run(grid, t_end, record_kc=with_baseline)
            if with_baseline:
                base = _baseline(model, log)
                figures["baseline"] = base
                figures["speedup_vs_baseline_cpu"] = round(base["cpu_s"] / max(figures["cpu_s"], 1e-9), 2)
            out[label] = figures
        if not quick:  # the baseline over the first 100 s of the 20×90 cycle (a full replay would take ~5 min)
            grid = CouplingGrid.parse("20x90", length=45e-3, width=4e-3)
            figures, model, log = _seed_run(grid, 100.0, record_kc=True)
            base = _baseline(model, log)
            dense, _, _ = _seed_run(grid, 100.0, solver="cholesky")
            out["20x90_first_100s"] = {
                "model_pcg": {key: figures[key] for key in ("wall_s", "cpu_s", "newton_iterations", "cg_iterations")},
                "model_cholesky": {
                    key: dense[key] for key in ("wall_s", "cpu_s", "newton_iterations", "cholesky_factorisations")
                },
                "baseline": base,
                "speedup_vs_baseline_cpu": round(base["cpu_s"] / max(figures["cpu_s"], 1e-9), 2),
            }
    out["load_average_1min_end"] = os.getloadavg()[0]
    return out
