"""SPH mechanics throughput, each figure beside its baseline measured in the same run.

1. Pair kernel (3-D): our TLSPH force pass (PK1 gather + Ganzenmüller hourglass) and full residual
   (both passes) in pair-interactions per second, against a bare numba pair loop over the same CSR lists
   (distance, Wendland C2 gradient, a 6-component stress gather). Target: ours ≥ 50 % of the bare loop
   (docs/design.md §8). 1 and 2 threads.
2. Gray oscillating plate (2-D): PySPH's ``pysph.examples.solid_mech.oscillating_plate`` (Cython backend,
   installed by this script into its own virtual environment under the cache folder, never the project's)
   against our TLSPH plate with the same particle count, in particle-steps per second. Target: ours ≥ 5×.
   If PySPH cannot be installed the error is reported and the pair-kernel ratio still stands.

    python benchmarks/run.py sph          # full sizes
    python benchmarks/run.py sph --quick  # small sizes
"""

from __future__ import annotations

import os
import pathlib
import re
import subprocess
import sys
import time

import numba
import numpy as np
from numba import njit, prange

from rebcosim.models.common import TapeMaterial
from rebcosim.models.sph.core.boundary import Boundary
from rebcosim.models.sph.core.kernels import WENDLAND_C2, kernel_dw
from rebcosim.models.sph.solid.tlsph import TLSPHSolid, _force_pass, _force_rows, _stress_pass, _stress_rows
from rebcosim.models.sph.solvers.dynamic import run_dynamic

CACHE = pathlib.Path(os.environ.get("XDG_CACHE_HOME", pathlib.Path.home() / ".cache")) / "rebcosim" / "bench_sph"
# PySPH 1.0b2 is built without isolation against cyarray's .pxd files, so cyarray must be installed first
# (otherwise pysph/base/nnps_base.pxd: 'cyarray/carray.pxd' not found). Cython 3 is needed: with Cython 0.29
# gpu_nnps_base.cpp reads PyArrayObject->data, hidden by NPY_NO_DEPRECATED_API (gcc error).
PYSPH_BUILD = ["cython>=3", "numpy<2", "mako", "setuptools<70", "wheel"]
PYSPH_DEPS = ["cyarray", "compyle", "pytools"]
PYSPH_REQ = ["pysph==1.0b2"]


# not cached: run.py loads this file as a dynamic module, whose numba cache entries do not reload
@njit(parallel=True)
def bare_pair_loop(x, nbr_ptr, nbr_idx, sig6, h, out):
    """Baseline: f_a = Σ_b (σ_a + σ_b)·∇W_ab with the distance and the kernel gradient computed per pair."""
    for a in prange(x.shape[0]):
        f0 = 0.0
        f1 = 0.0
        f2 = 0.0
        for p in range(nbr_ptr[a], nbr_ptr[a + 1]):
            b = nbr_idx[p]
            d0 = x[a, 0] - x[b, 0]
            d1 = x[a, 1] - x[b, 1]
            d2 = x[a, 2] - x[b, 2]
            r = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            g = kernel_dw(WENDLAND_C2, r, h, 3) / r
            g0, g1, g2 = g * d0, g * d1, g * d2
            s0 = sig6[a, 0] + sig6[b, 0]
            s1 = sig6[a, 1] + sig6[b, 1]
            s2 = sig6[a, 2] + sig6[b, 2]
            s3 = sig6[a, 3] + sig6[b, 3]
            s4 = sig6[a, 4] + sig6[b, 4]
            s5 = sig6[a, 5] + sig6[b, 5]
            f0 += s0 * g0 + s5 * g1 + s4 * g2
            f1 += s5 * g0 + s1 * g1 + s3 * g2
            f2 += s4 * g0 + s3 * g1 + s2 * g2
        out[a, 0] = f0
        out[a, 1] = f1
        out[a, 2] = f2


def _best(fn, repeats):
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def pair_kernel(quick: bool) -> dict:
    n_side = 12 if quick else 30
    dx = 1e-3
    axes = [(np.arange(n_side) + 0.5) * dx] * 3
    x = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    mat = TapeMaterial(density=1000.0, youngs_modulus=1e9, shear_modulus=1e9 / 2.6, yield_stress=np.inf)
    body = TLSPHSolid(x, dx, mat, stress="svk")
    rng = np.random.default_rng(0)
    u = rng.normal(size=x.shape) * 1e-7
    body.evaluate(u)
    nb = body.nbrs
    sig6 = rng.normal(size=(body.n, 6))
    out = np.zeros((body.n, 3))
    m = body.material
    args1 = (body._u3, body.vol, nb.nbr_ptr, nb.nbr_idx, body.gradw, body.lmat, 1, False, body._lam, body._mu,
             m.youngs_modulus, m.poisson_ratio, m.yield_stress, body.eps_p, body.grad_u, body._pl, body.cauchy,
             body._eps_p_trial, body._dep_trial, body._psi, body._status)  # fmt: skip
    args2 = (body._x3, body._u3, body.vol, nb.nbr_ptr, nb.nbr_idx, body.gradw, body._w_hg, body.grad_u, body._pl,
             0.1 * m.youngs_modulus, 1.0, body._f3, body._e_hg)  # fmt: skip
    repeats = 3 if quick else 10
    result = {"particles": body.n, "pairs": nb.n_pairs, "mean_neighbours": nb.n_pairs / body.n}
    for threads in (1, 2):
        if threads > numba.config.NUMBA_NUM_THREADS:
            continue
        numba.set_num_threads(threads)
        if threads == 1:  # what TLSPHSolid.evaluate runs with one thread: the serial row kernels
            force = lambda: _force_rows(0, body.n, *args2)
            stress = lambda: _stress_rows(0, body.n, *args1)
        else:
            force = lambda: _force_pass(4 * threads, *args2)  # noqa: B023 (called inside this iteration)
            stress = lambda: _stress_pass(4 * threads, *args1)  # noqa: B023
        bare_pair_loop(body._x3, nb.nbr_ptr, nb.nbr_idx, sig6, body.h, out)
        force()
        stress()
        t_bare = _best(lambda: bare_pair_loop(body._x3, nb.nbr_ptr, nb.nbr_idx, sig6, body.h, out), repeats)
        t_force = _best(force, repeats)
        t_full = _best(lambda: (stress(), force()), repeats)  # noqa: B023
        result[f"threads_{threads}"] = {
            "bare_pairs_per_s": nb.n_pairs / t_bare,
            "force_pass_pairs_per_s": nb.n_pairs / t_force,
            "full_residual_pairs_per_s": nb.n_pairs / t_full,
            "ratio_force_pass_vs_bare": t_bare / t_force,
            "ratio_full_residual_vs_bare": t_bare / t_full,
        }
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    return result


def our_plate(n_particles: int, steps: int, parallel: bool = False) -> dict:
    """Our TLSPH Gray plate (plane strain, SVK, Wendland C2 h = 1.3 dx, dx = 2 mm as PySPH) with ≈ n_particles.

    parallel : force the threaded row kernels (the model runs problems this small serially by default,
    ``tlsph.PARALLEL_MIN_PAIRS``).
    """
    from rebcosim.models.sph.analytic import gray_plate_velocity
    from rebcosim.models.sph.solid import tlsph

    saved_threshold = tlsph.PARALLEL_MIN_PAIRS
    tlsph.PARALLEL_MIN_PAIRS = 0 if parallel else saved_threshold
    dx, ny = 0.002, 11  # PySPH's plate: dx = 2 mm, 11 particle rows across H = 0.02 m
    nl = max(4, int(round(n_particles / ny)))
    axes = [(np.arange(nl) - 3 + 0.5) * dx, (np.arange(ny) + 0.5) * dx - ny * dx / 2]
    x = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 2)
    mat = TapeMaterial(density=1000.0, youngs_modulus=2e6, shear_modulus=2e6 / (2 * 1.3975), yield_stress=np.inf)
    body = TLSPHSolid(x, dx, mat, plane="strain", stress="svk")
    bc = Boundary(body.n, 2)
    bc.fix(x[:, 0] < 0)
    c0 = np.sqrt(mat.bulk_modulus / mat.density)
    body.v[:, 1] = np.where(x[:, 0] > 0, gray_plate_velocity(x[:, 0], 0.2, 0.05 * c0), 0.0)
    dt = body.critical_dt(0.3)
    run_dynamic(body, bc, 5 * dt, dt=dt, record_every=10**9)  # compile
    t0 = time.perf_counter()
    run_dynamic(body, bc, steps * dt, dt=dt, record_every=10**9)
    wall = time.perf_counter() - t0
    tlsph.PARALLEL_MIN_PAIRS = saved_threshold
    rate = body.n * steps / wall
    threaded = parallel or body.nbrs.n_pairs >= saved_threshold
    return {"particles": body.n, "steps": steps, "wall_s": wall, "particle_steps_per_s": rate,
            "pairs": body.nbrs.n_pairs, "parallel_kernels": threaded}  # fmt: skip


def _pysph_python() -> pathlib.Path:
    """The benchmark's own venv with PySPH (created on first use); raises RuntimeError with pip's error."""
    venv = CACHE / "pysph-venv"
    py = venv / "bin" / "python"
    if py.exists() and subprocess.run([py, "-c", "import pysph"], capture_output=True).returncode == 0:
        return py
    CACHE.mkdir(parents=True, exist_ok=True)
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    for args in (
        ["--upgrade", "pip"],
        PYSPH_BUILD,
        ["--no-build-isolation", *PYSPH_BUILD, *PYSPH_DEPS],
        ["--no-build-isolation", *PYSPH_BUILD, *PYSPH_DEPS, *PYSPH_REQ],
    ):
        proc = subprocess.run([py, "-m", "pip", "install", "--quiet", *args], capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(f"pip install {' '.join(args)} failed: {proc.stderr.strip()[-2000:]}")
    return py


def pysph_plate(steps: int, openmp: bool = False) -> dict:
    """Wall time of PySPH's oscillating plate for ``steps`` steps, net of start-up (two runs differenced)."""
    py = _pysph_python()
    out = CACHE / "pysph-out"

    def once(n):
        cmd = [str(py), "-m", "pysph.examples.solid_mech.oscillating_plate", "--max-steps", str(n),
               "--disable-output", "-d", str(out), "--pfreq", "1000000000"]  # fmt: skip
        if openmp:
            cmd.append("--openmp")
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "2"})
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            raise RuntimeError(f"PySPH run failed: {proc.stderr.strip()[-2000:]}")
        return wall, proc.stdout + proc.stderr

    once(2)  # compiles the generated Cython once (cached by PySPH under ~/.pysph)
    w_small, log = once(10)
    w_big, _ = once(10 + steps)
    counts = [int(v) for v in re.findall(r"(?:No of particles|particles)\D+(\d+)", log)]
    n_particles = _pysph_particle_count(py)
    wall = w_big - w_small
    rate = n_particles * steps / wall
    return {"particles": n_particles, "steps": steps, "wall_s": wall, "particle_steps_per_s": rate, "log": counts[:4]}


def _pysph_particle_count(py) -> int:
    code = ("from pysph.examples.solid_mech.oscillating_plate import OscillatingPlate as A\n"
            "app = A(); app.initialize(); ps = app.create_particles()\n"
            "print(sum(p.get_number_of_particles() for p in ps))")  # fmt: skip
    proc = subprocess.run([str(py), "-c", code], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"counting PySPH particles failed: {proc.stderr.strip()[-1000:]}")
    return int(proc.stdout.strip().splitlines()[-1])


def plate(quick: bool) -> dict:
    steps = 200 if quick else 2000
    result = {}
    try:
        theirs = pysph_plate(steps)
        result["pysph"] = theirs
        n = theirs["particles"]
    except Exception as exc:  # reported, not hidden: BENCHMARKS.md records it
        result["pysph_error"] = f"{type(exc).__name__}: {exc}"
        theirs, n = None, 1593  # the example's 1386 plate + 207 wall particles (docs/theory/sph.md §7)
    for threads in (1, 2):
        if threads > numba.config.NUMBA_NUM_THREADS:
            continue
        numba.set_num_threads(threads)
        ours = our_plate(n, steps, parallel=threads > 1)
        result[f"ours_threads_{threads}"] = ours
        if theirs is not None:
            result[f"speedup_threads_{threads}"] = ours["particle_steps_per_s"] / theirs["particle_steps_per_s"]
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    return result


def run(quick: bool = False) -> dict:
    return {"pair_kernel_3d": pair_kernel(quick), "gray_plate_2d": plate(quick)}


if __name__ == "__main__":
    import json

    print(json.dumps(run(quick="--quick" in sys.argv), indent=2))
