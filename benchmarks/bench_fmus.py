"""FMU costs: moving 1000 scalars in and out of a unit, a doStep's FMI overhead beside the model's own step,
state get/set/serialise, instantiation with a warm numba cache (alone, and both FMUs in one process), and the
cost per FMI call of rebcosim's linux64 model binary (fmus/fmi2_python.c) against pythonfmu's own binary
(docs/design.md §6).

    python benchmarks/run.py fmus            # both grids (10x45, 20x90)
    python benchmarks/run.py fmus --quick    # 10x45 only, fewer repetitions

Transfers go through the master's path: ``fmi2SetReal`` / ``fmi2GetReal`` on preallocated ctypes value-reference
arrays and numpy buffers (master/units.py). The baseline in the same run is fmpy's list API (``setReal`` /
``getReal``), which builds Python lists on every call.

The doStep overhead is measured three ways: (1) the FMI call floor — a doStep the slave rejects at once (wrong
time), i.e. the C++ → Python round trip; (2) the adapter's own work per accepted step, timed on the slave object
(state snapshot for the rollback guarantee, outputs, finiteness checks); (3) the end-to-end doStep wall time beside
the bare model's step on the same inputs, run alternately in the same process.
"""

from __future__ import annotations

import ctypes
import json
import statistics
import subprocess
import sys
import time

import numpy as np

from rebcosim.fmus.build import build_cached
from rebcosim.master.host import FmuInstance

PEEC_PARAMETERS = {"field_shape": "ramp", "field_peak": 0.5, "field_rate": 0.05}
H = 1.0


def _best(fn, repeat: int) -> float:
    """Median wall time of ``fn()`` over ``repeat`` calls [s]."""
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def transfer_1000(path, params, in_names, out_names, repeat: int) -> dict:
    """Set 1000 inputs / get 1000 outputs of one instance, raw ctypes vs fmpy's list API [s per call].

    ``in_names`` may repeat a variable (PEEC has N < 1000 inputs at 10 × 45): the cost is per value moved.
    """
    unit = FmuInstance(path, "bench", params)
    unit.initialize(0.0)
    try:
        raw = unit._raw
        c = unit.fmu.component
        vin = (ctypes.c_uint * 1000)(*(unit.variables[n].valueReference for n in in_names[:1000]))
        vout = (ctypes.c_uint * 1000)(*(unit.variables[n].valueReference for n in out_names[:1000]))
        buf_in = np.linspace(0.0, 1e-6, 1000)
        buf_out = np.zeros(1000)
        p_in = buf_in.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        p_out = buf_out.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        list_in, list_out = list(vin), list(vout)
        values = buf_in.tolist()
        raw["fmi2GetReal"](c, vout, 1000, p_out)  # settle the lazy outputs once
        return {
            "set_1000_raw_s": _best(lambda: raw["fmi2SetReal"](c, vin, 1000, p_in), repeat),
            "get_1000_raw_s": _best(lambda: raw["fmi2GetReal"](c, vout, 1000, p_out), repeat),
            "set_1000_fmpy_list_s": _best(lambda: unit.fmu.setReal(list_in, values), repeat),
            "get_1000_fmpy_list_s": _best(lambda: unit.fmu.getReal(list_out), repeat),
        }
    finally:
        unit.close()


def state_costs(path, params, repeat: int) -> dict:
    """get+set+free FMU state and serialise+deserialise after one step [s], and the state size [bytes]."""
    unit = FmuInstance(path, "bench", params)
    unit.initialize(0.0)
    try:
        unit.step(H)

        def get_set_free():
            s = unit.get_state()
            unit.set_state(s)
            unit.free_state(s)

        data = unit.serialize()
        return {
            "get_set_free_state_s": _best(get_set_free, repeat),
            "serialise_deserialise_s": _best(lambda: unit.deserialize(unit.serialize()), max(3, repeat // 10)),
            "state_bytes": len(data),
        }
    finally:
        unit.close()


def step_overhead(kind: str, path, grid: str, steps: int, sph_parameters: dict | None = None) -> dict:
    """FMI call floor, adapter work per step, and doStep beside the bare model's step [s].

    sph_parameters : the SPH FMU's build parameters (e.g. {"dx": 1e-4} at 20 × 90), also given to the bare model.
    """
    from rebcosim.models.common import CouplingGrid

    nw, nl = (int(v) for v in grid.split("x"))
    cells = CouplingGrid(nw=nw, nl=nl, length=45e-3, width=4e-3)
    n = cells.n_cells
    params = PEEC_PARAMETERS if kind == "peec" else dict(sph_parameters or {})
    unit = FmuInstance(path, "bench", params)
    unit.initialize(0.0)
    try:
        c = unit.fmu.component
        floor = _best(lambda: unit._raw["fmi2DoStep"](c, ctypes.c_double(-1.0), ctypes.c_double(H), 0), 200)
        if kind == "peec":
            from rebcosim.models.peec import FieldHistory, PeecConfig, PeecModel

            model = PeecModel(cells, PeecConfig(field=FieldHistory.ramp(0.5, 10.0, angle=np.deg2rad(18.0))))
            theta = np.zeros(n)
            unit.set("theta", theta)

            def model_step(t):
                model.step(t, H, theta)
                model.cell_forces(theta)
        else:
            from rebcosim.models.sph.shell.model import ShellConfig, ShellModel

            model = ShellModel(cells, config=ShellConfig(dx=float(params.get("dx", 250e-6))))
            forces = np.zeros((n, 3))
            i, _ = cells.cell_ij(np.arange(n))
            free = (cells.centroids()[:, 0] > 10e-3) & (cells.centroids()[:, 0] < 35e-3)

            def model_step(t):
                model.step(t, H, forces)
                model.theta()

        fmu_times, model_times = [], []
        for k in range(steps):
            if kind == "sph":  # a twist growing in time (opposite edge loads on the free span)
                forces[:, 2] = 0.0
                forces[(i == 0) & free, 2] = -1e-4 * (k + 1)
                forces[(i == nw - 1) & free, 2] = 1e-4 * (k + 1)
                for a, col in zip("xyz", forces.T, strict=True):
                    unit.set(f"F{a}", col)
            t = unit.t
            start = time.perf_counter()
            status = unit.step(H)
            fmu_times.append(time.perf_counter() - start)
            if status != 0:
                raise RuntimeError(f"{kind} doStep status {status} at t = {t}")
            start = time.perf_counter()
            model_step(t)
            model_times.append(time.perf_counter() - start)
    finally:
        unit.close()
    return {
        "fmi_call_floor_s": floor,
        "dostep_s": statistics.median(fmu_times),
        "model_step_s": statistics.median(model_times),
        "dostep_minus_model_s": statistics.median(np.subtract(fmu_times, model_times)),
        **adapter_work(kind, grid, params),
    }


def adapter_work(kind: str, grid: str, params: dict) -> dict:
    """The adapter's per-step work timed on the slave object: state snapshot and output computation [s]."""
    from rebcosim.fmus.build import slave_class

    nw, nl = (int(v) for v in grid.split("x"))
    slave = slave_class(kind)(instance_name="bench", resources=None, grid_shape=(nw, nl), build_parameters=params)
    slave.setup_experiment(0.0)
    slave.exit_initialization_mode()
    if kind == "peec":
        slave.view("theta")[:] = 0.0
    slave.do_step(0.0, H)
    return {
        "adapter_snapshot_s": _best(slave._get_fmu_state, 20),
        "adapter_outputs_s": _best(slave.compute_outputs, 5),
        "adapter_checks_s": _best(lambda: (slave.non_finite_inputs(), slave.non_finite_outputs()), 50),
    }


_INSTANTIATE = """
import json, sys, time
t0 = time.perf_counter()
from rebcosim.master.host import FmuInstance
t1 = time.perf_counter()
unit = FmuInstance(sys.argv[1], "warm", json.loads(sys.argv[2]))
unit.initialize(0.0)
t2 = time.perf_counter()
unit.close()
print(json.dumps({"import_host_s": t1 - t0, "instantiate_initialise_s": t2 - t1}))
"""


def warm_instantiation(path, params) -> dict:
    """Instantiate + initialise in a fresh process (new extraction), twice: the second sees a warm cache [s]."""
    runs = []
    for _ in range(2):
        proc = subprocess.run([sys.executable, "-c", _INSTANTIATE, str(path), json.dumps(params)],
                              capture_output=True, text=True, check=True)  # fmt: skip
        runs.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    return {"first": runs[0], "warm": runs[1]}


def _call_costs(unit, repeat: int) -> tuple[float, float]:
    """Median [s] of a rejected doStep (the C++ → Python round trip) and of a one-scalar fmi2GetReal."""
    c, raw = unit.fmu.component, unit._raw
    vr, value = (ctypes.c_uint * 1)(unit.variables["B"].valueReference), (ctypes.c_double * 1)()
    floor = _best(lambda: raw["fmi2DoStep"](c, ctypes.c_double(-1.0), ctypes.c_double(H), 0), repeat)
    return floor, _best(lambda: raw["fmi2GetReal"](c, vr, 1, value), repeat)


def shim_overhead(path, params, repeat: int, rounds: int = 5) -> dict:
    """The cost per FMI call of rebcosim's model binary (fmus/shim.py, fmus/fmi2_python.c): the call floor (a
    rejected doStep) and a one-scalar fmi2GetReal through it and — baseline, same process, alternating rounds
    (the box is loaded) — through pythonfmu's own binary; the best round's medians [s]. (The key
    ``status_shim`` and the label ``shim`` name this binary in the records.)"""
    import tempfile
    from pathlib import Path

    from rebcosim.fmus.shim import without_shim

    with tempfile.TemporaryDirectory() as tmp:
        stock = without_shim(path, Path(tmp) / "stock.fmu", "RebcosimPeec")
        units = {
            "shim": FmuInstance(path, "bench_shim", params),
            "pythonfmu": FmuInstance(stock, "bench_stock", params),
        }
        try:
            for unit in units.values():
                unit.initialize(0.0)
            samples = {label: [] for label in units}
            for _ in range(rounds):
                for label, unit in units.items():
                    samples[label].append(_call_costs(unit, repeat))
        finally:
            for unit in units.values():
                unit.close()
    return {
        label: {"call_floor_s": min(f for f, _ in rows), "get_one_s": min(g for _, g in rows)}
        for label, rows in samples.items()
    }


_PAIR = """
import json, sys, time
from rebcosim.master.host import FmuInstance
peec, sph, params = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
t0 = time.perf_counter()
a = FmuInstance(peec, "peec", params)
a.initialize(0.0)
t1 = time.perf_counter()
b = FmuInstance(sph, "sph", {})
b.initialize(0.0)
t2 = time.perf_counter()
print(json.dumps({"peec_s": t1 - t0, "second_fmu_sph_s": t2 - t1}))
"""


def pair_instantiation(peec, sph, params) -> dict:
    """Both FMUs instantiated + initialised in one fresh process, PEEC first: the second FMU must also import its
    code from the stable folder (warm numba cache), not from its extraction folder [s]; twice, the second warm."""
    runs = []
    for _ in range(2):
        proc = subprocess.run([sys.executable, "-c", _PAIR, str(peec), str(sph), json.dumps(params)],
                              capture_output=True, text=True, check=False)  # fmt: skip
        lines = proc.stdout.strip().splitlines()
        if not lines:
            raise RuntimeError(f"pair instantiation failed:\n{proc.stderr[-2000:]}")
        runs.append(json.loads(lines[-1]))  # the process may crash at exit (FMUs not freed): the line is out
    return {"first": runs[0], "warm": runs[1]}


SPH_PRODUCTION = {"dx": 1e-4}  # the SPH FMU's spacing at the 20 × 90 grid [m]


def run(quick: bool) -> dict:
    grids = ["10x45"] if quick else ["10x45", "20x90"]
    repeat = 50 if quick else 500
    out: dict = {}
    for grid in grids:
        peec = build_cached("peec", grid)
        n = int(grid.split("x")[0]) * int(grid.split("x")[1])
        if grid != "10x45":
            # the shell at the CI spacing (250 µm) leaves 20 × 90 cells (0.2 mm wide) without particles: the SPH
            # FMU runs at the production 100 µm there (60 000 DOFs; a few seconds per small load step)
            sph = build_cached("sph", grid, SPH_PRODUCTION)
            out[grid] = {
                "sph_step": step_overhead("sph", sph, grid, 3, SPH_PRODUCTION),  # median skips the first (warm-up)
                "peec_transfer": transfer_1000(
                    peec,
                    PEEC_PARAMETERS,
                    [f"theta[{k}]" for k in range(1, 1001)],
                    [f"Fz[{k}]" for k in range(1, 1001)],
                    repeat,
                ),
                "peec_state": state_costs(peec, PEEC_PARAMETERS, repeat),
                "peec_step": step_overhead("peec", peec, grid, 3),
                "peec_instantiation": warm_instantiation(peec, PEEC_PARAMETERS),
            }
            continue
        sph = build_cached("sph", grid)
        forces_in = [f"F{a}[{k}]" for a in "xyz" for k in range(1, n + 1)]
        theta_u_out = ["theta", "ux", "uy"]
        sph_out = [f"{p}[{k}]" for p in theta_u_out for k in range(1, n + 1)]
        peec_out = [f"F{a}[{k}]" for a in "xyz" for k in range(1, n + 1)]
        entry = {
            "sph_transfer": transfer_1000(sph, {}, forces_in, sph_out, repeat),
            "peec_transfer": transfer_1000(
                peec, PEEC_PARAMETERS, [f"theta[{k}]" for k in range(1, n + 1)] * 3, peec_out, repeat
            ),
            "peec_state": state_costs(peec, PEEC_PARAMETERS, repeat),
            "sph_state": state_costs(sph, {}, repeat),
            "peec_step": step_overhead("peec", peec, grid, 3 if quick else 5),
            "sph_step": step_overhead("sph", sph, grid, 2 if quick else 3),
        }
        if grid == "10x45":
            entry["peec_instantiation"] = warm_instantiation(peec, PEEC_PARAMETERS)
            entry["sph_instantiation"] = warm_instantiation(sph, {})
            entry["pair_instantiation"] = pair_instantiation(peec, sph, PEEC_PARAMETERS)
            entry["status_shim"] = shim_overhead(peec, PEEC_PARAMETERS, 4 * repeat)
        out[grid] = entry
    return out


if __name__ == "__main__":
    print(json.dumps(run(quick="--quick" in sys.argv), indent=2))
