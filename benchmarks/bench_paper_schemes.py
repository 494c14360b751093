"""The seed cycle (scenarios/paper.toml, production resolutions) under the default scheme and under the former
per-cell scheme, one after the other in one process, so that both wall times come from the same machine and load.

- ``default``: paper.toml as it is (the cross-section block spring ``kmag_section``, H = 6 s after start steps
  ending at 1.5 and 3 s, WRMS 1e-4 rad + 1e-3, ``criterion = "error"``, IQN-ILS with ω₀ = 1);
- ``per_cell``: the scheme paper.toml had before it (docs/coupling-stability.md §3.1): PEEC's per-cell
  ``dominant`` spring (no ``kmag_section`` connection), H = 12 s from the start, a tolerance 10× tighter
  (1e-5 rad + 1e-4) with the residual criterion, ω₀ = 0.5.

Reported per scheme: wall time, the time inside each unit, steps, evaluations (mean, max, total), attempts
retried, the peak RSS of the process, and mid-span θ every 60 s; and the largest |Δθ| at mid-span between the two
at the times both have (every 12 s).

    python benchmarks/run.py paper_schemes           # the whole cycle at 20 × 90, dx = 100 µm (about an hour)
    python benchmarks/run.py paper_schemes --quick   # the first 24 s at the CI resolutions
"""

from __future__ import annotations

import resource
import tempfile
import time
from pathlib import Path

CONNECTIONS_PER_CELL = (
    'connections=["peec.Fx[*] -> sph.Fx[*]", "peec.Fy[*] -> sph.Fy[*]", "peec.Fz[*] -> sph.Fz[*]", '
    '"peec.kmag[*] -> sph.kmag[*]", "peec.theta_ref[*] -> sph.theta_ref[*]", "sph.theta[*] -> peec.theta[*]"]'
)
SCHEMES = {
    "default": [],
    "per_cell": [
        CONNECTIONS_PER_CELL,
        "units.peec.parameters.kmag_mode=dominant",
        "experiment.step=12 s",
        "experiment.step_control.H_start=12 s",
        "scheme.convergence.abs_tol=1e-5",
        "scheme.convergence.rel_tol=1e-4",
        "scheme.convergence.criterion=residual",
        "scheme.acceleration.initial_relaxation=0.5",
    ],
}
CI_RESOLUTIONS = ["units.peec.grid=10x45", "units.sph.grid=10x45", "units.sph.parameters.dx=250 um"]


def _mid_span_theta(results: dict, nw: int, nl: int):
    """Mid-span θ(t) [deg]: the mean over the nw cells of row nl // 2 of the shell's cell angles."""
    import numpy as np

    theta = results["outputs"]["sph.theta"].reshape(len(results["time"]), nl, nw)
    return np.rad2deg(theta[:, nl // 2, :].mean(axis=1))


def run(quick: bool) -> dict:
    import numpy as np

    from rebcosim.master.prepare import prepare
    from rebcosim.master.recorder import read_results
    from rebcosim.master.runner import run_scenario
    from rebcosim.master.scenario import SCENARIO_DIR, load_scenario
    from rebcosim.models.common.grid import parse_grid

    base = ["output.snapshots=0"] + (CI_RESOLUTIONS + ["experiment.stop=24 s"] if quick else [])
    out, series = {}, {}
    for name, overrides in SCHEMES.items():
        resolved = prepare(load_scenario(SCENARIO_DIR / "paper.toml", base + overrides))  # builds (or finds) FMUs
        nw, nl = parse_grid(resolved.model.units["sph"].grid)
        rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            run_scenario(resolved, out_dir=Path(tmp), quiet=True)
            wall = time.perf_counter() - t0
            results = read_results(Path(tmp) / "results.h5")
        steps = results["steps"]
        its = steps["iterations"]
        theta = _mid_span_theta(results, nw, nl)
        minutes = np.isclose(results["time"] / 60.0, np.round(results["time"] / 60.0), rtol=0, atol=1e-9)
        every_60 = [round(float(th), 2) for th in theta[minutes]]
        series[name] = (results["time"], theta)
        out[name] = {
            "wall_s": wall,
            "unit_wall_s": {k[len("wall.") :]: float(np.sum(v)) for k, v in steps.items() if k.startswith("wall.")},
            "steps": int(len(its)),
            "evaluations": int(np.sum(its)),
            "evaluations_mean": float(np.mean(its)),
            "evaluations_max": int(np.max(its)),
            "retried": int(np.sum(steps["rejected"])),
            "peak_rss_mib": max(rss0, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) / 1024,
            "theta_mid_every_60s_deg": every_60,
        }
    (ta, tha), (tb, thb) = series["default"], series["per_cell"]
    common = np.isclose(ta[:, None], tb[None, :], rtol=0, atol=1e-9)
    keep = common.any(axis=1)
    diff = np.abs(tha[keep] - thb[np.argmax(common[keep], axis=1)])
    worst = int(np.argmax(diff))
    out["resolution"] = "10x45, dx 250 um (first 24 s)" if quick else "20x90, dx 100 um (paper.toml)"
    out["theta_mid_max_diff_deg"] = float(diff[worst])
    out["theta_mid_max_diff_at_s"] = float(ta[keep][worst])
    out["wall_ratio_default_over_per_cell"] = out["default"]["wall_s"] / out["per_cell"]["wall_s"]
    return out
