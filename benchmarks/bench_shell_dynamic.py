"""The shell's explicit `dynamic` solver on the seed tape: step size, cost per simulated millisecond.

The seed tape (45 × 4 mm, 50 µm, clips 10 mm) at dx = 250 µm (quick: a 9 × 2 mm tape at 500 µm), free vibration
from a small twist. Baseline in the same run: the physical rotary inertia (s = 1), whose step the director modes
set; ours: the 'auto' rotary scale (module docstring of ``models/sph/solvers/shell_dynamic.py``); both with the serial
force kernel (threads = 1) and, for 'auto', also with numba's thread count.
"""

from __future__ import annotations

import time

import numba
import numpy as np

from rebcosim.models.common import CouplingGrid, TapeGeometry
from rebcosim.models.sph import ShellConfig, ShellModel
from rebcosim.models.sph.solvers.shell_dynamic import ShellDynamics


def _tape(quick):
    if quick:
        g = TapeGeometry(length=9e-3, width=2e-3, thickness=50e-6, clip_length=2e-3)
        grid, dx = CouplingGrid(nw=4, nl=18, length=g.length, width=g.width), 0.5e-3
    else:
        g = TapeGeometry()
        grid, dx = CouplingGrid(nw=10, nl=45, length=g.length, width=g.width), 250e-6
    return ShellModel(grid, geometry=g, config=ShellConfig(dx=dx, plasticity=False))


def _time_steps(dyn, steps):
    disc = dyn.disc
    u = np.zeros((disc.n, 3))
    w = np.zeros((disc.n, 3))
    v = np.zeros((disc.n, 6))
    v[~disc.fixed, 2] = 1e-3 * disc.X[~disc.fixed, 1] / disc.X[:, 1].max()  # a small twisting velocity [m/s]
    ep = np.zeros((disc.n, disc.n_points, 3))
    f = np.zeros((disc.n, 3))
    dyn.advance(u, w, v, ep, f, f, 5 * dyn.dt)  # compile / warm up
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        *_, st = dyn.advance(u, w, v, ep, f, f, steps * dyn.dt)
        best = min(best, (time.perf_counter() - t0) / st.steps)
    return best


def run(quick: bool = False) -> dict:
    model = _tape(quick)
    disc, rho = model.disc, model.material.density
    steps = 50 if quick else 200
    out = {"particles": disc.n, "dx": model.config.dx, "thickness": model.geometry.thickness, "cases": {}}
    threads0 = numba.get_num_threads()
    for name, scale, threads in (("s=1, 1 thread", 1.0, 1), ("auto, 1 thread", "auto", 1),
                                 (f"auto, {threads0} threads", "auto", threads0)):  # fmt: skip
        dyn = ShellDynamics(disc, rho, rotary_scale=scale, threads=threads)
        per_step = _time_steps(dyn, steps)
        out["cases"][name] = {
            "rotary_scale": dyn.rotary_scale,
            "dt": dyn.dt,
            "steps_per_simulated_ms": 1e-3 / dyn.dt,
            "wall_per_step": per_step,
            "wall_per_simulated_ms": per_step * 1e-3 / dyn.dt,
        }
    base, ours = out["cases"]["s=1, 1 thread"], out["cases"]["auto, 1 thread"]
    out["speedup_rotary_scaling"] = base["wall_per_simulated_ms"] / ours["wall_per_simulated_ms"]
    return out
