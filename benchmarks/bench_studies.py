"""Throughput of `rebcosim study`: the same sweep serially (baseline) and on a two-worker LocalCluster.

The sweep: scenarios/oscillator.toml, Jacobi and Gauss–Seidel × n macro-steps, 0.4 s of simulated time
(100–400 steps per run), plus the reference run; no plots. Figures: wall time of each study, runs per
second, the cluster's start-up (spawning the worker processes), its first study (cold workers: imports, FMU
loading) and a second one (warm), and the speed-up of the warm cluster over the warm serial baseline.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "oscillator.toml"


def _study(steps):
    from rebcosim.master.studies import Study, parse_vary

    return Study(
        scenario=str(SCENARIO),
        axes=(parse_vary("scheme.kind=jacobi,gauss_seidel"), parse_vary("experiment.step=" + ",".join(steps))),
        reference=("experiment.step=0.0005",),
        base=("experiment.stop=0.4",),
        state=("s1.x", "s1.v", "s2.x", "s2.v"),
    )


def run(quick: bool) -> dict:
    from distributed import Client, LocalCluster

    from rebcosim.master.studies import run_study

    steps = ["0.001", "0.002", "0.004"] if quick else ["0.001", "0.0015", "0.002", "0.003", "0.004", "0.006"]
    study = _study(steps)
    n_runs = 1 + 2 * len(steps)
    with tempfile.TemporaryDirectory() as tmp:
        run_study(study, Path(tmp) / "warm", workers=0, progress=False, plots=False)  # FMU build, imports
        t0 = time.perf_counter()
        run_study(study, Path(tmp) / "serial", workers=0, progress=False, plots=False)
        serial = time.perf_counter() - t0
        t0 = time.perf_counter()
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
        client.run(lambda: __import__("rebcosim.master.studies"))
        start_up = time.perf_counter() - t0
        try:
            t0 = time.perf_counter()
            run_study(study, Path(tmp) / "cold", scheduler=cluster.scheduler_address, progress=False, plots=False)
            cold = time.perf_counter() - t0  # each worker's first runs import the master and load the FMUs
            t0 = time.perf_counter()
            run_study(study, Path(tmp) / "dask", scheduler=cluster.scheduler_address, progress=False, plots=False)
            parallel = time.perf_counter() - t0
        finally:
            client.close()
            cluster.close()
    return {
        "runs": n_runs,
        "serial_s": serial,
        "serial_runs_per_s": n_runs / serial,
        "cluster_start_s": start_up,
        "cluster_cold_s": cold,
        "cluster_s": parallel,
        "cluster_runs_per_s": n_runs / parallel,
        "speedup": serial / parallel,
        "speedup_with_start": serial / (parallel + start_up),
    }
