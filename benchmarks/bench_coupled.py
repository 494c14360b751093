"""Wall time of the coupled REBCO scenario (scenarios/quick.toml, docs/design.md §8: ≤ 2 min on the 2-core machine).

Runs the scenario through the master (FMUs built beforehand, so the build is not timed) and reports the wall
time split into the time inside each unit (the master's per-step ``wall.<unit>`` columns) and the rest
(master: exchange, rollback, acceleration, recording), the iterations per macro-step and the peak memory
(ru_maxrss of this process: the units run in-process).

    python benchmarks/run.py coupled           # the whole quick scenario
    python benchmarks/run.py coupled --quick   # its first 15 s (three macro-steps)
"""

from __future__ import annotations

import resource
import tempfile
import time
from pathlib import Path


def run(quick: bool) -> dict:
    import numpy as np

    from rebcosim.master.prepare import prepare
    from rebcosim.master.recorder import read_results
    from rebcosim.master.runner import run_scenario
    from rebcosim.master.scenario import SCENARIO_DIR, load_scenario

    overrides = ["experiment.stop=15"] if quick else []
    resolved = prepare(load_scenario(SCENARIO_DIR / "quick.toml", overrides))  # builds (or finds) the FMUs
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run_scenario(resolved, out_dir=Path(tmp), quiet=True)
        wall = time.perf_counter() - t0
        steps = read_results(Path(tmp) / "results.h5")["steps"]
    units = {k[len("wall.") :]: float(np.sum(v)) for k, v in steps.items() if k.startswith("wall.")}
    its = steps["iterations"]
    return {
        "scenario": "quick" + (" (first 15 s)" if quick else ""),
        "wall_s": wall,
        "unit_wall_s": units,
        "master_and_rest_s": wall - sum(units.values()),
        "steps": int(len(its)),
        "iterations_mean": float(np.mean(its)),
        "iterations_max": int(np.max(its)),
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }
