"""Master overhead per macro-step iteration, beside libcosimpy on the same system (docs/design.md §8).

System: two native C FMUs (benchmarks/native_vec_fmu.c, built here with gcc; doStep copies u into y, so the
units cost next to nothing) with N = 1000 outputs of each connected to the N inputs of the other: 2 × 1000
exchanged scalars per step. Budget (docs/theory/coupling.md §5.6): ≤ 50 µs + 5 ns per exchanged scalar, i.e.
60 µs per macro-step iteration for 2 × 1000 scalars.

Figures (µs per step unless named otherwise):

- ``raw_ctypes_loop``: the floor — the same set/doStep/get calls in a bare Python loop, no master logic;
- ``jacobi``: CoSimulation, Jacobi, ZOH, fixed step: ``total`` wall per step, ``in_units`` the time inside the
  units' FMI calls (measured by the Unit wrappers), ``overhead`` = total − in_units;
- ``gs_fixed3``: Gauss–Seidel with 3 iterations per step and rollback (fresh get/free of both FMU states
  every step): per step and per iteration;
- ``libcosimpy``: libcosim's fixed-step algorithm (C++) on the same two FMUs and connections, per step.

    python benchmarks/run.py master           # full (5000 steps each)
    python benchmarks/run.py master --quick   # 300 steps each
"""

from __future__ import annotations

import ctypes
import hashlib
import shutil
import subprocess
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "native_vec_fmu.c"
CACHE = Path(tempfile.gettempdir()) / "rebcosim_bench_master"  # build cache outside the repository
N = 1000
BUDGET_BASE_US, BUDGET_PER_SCALAR_US = 50.0, 0.005


def _model_description(n: int) -> str:
    variables, outputs = [], []
    for k in range(1, n + 1):
        variables.append(
            f'<ScalarVariable name="u[{k}]" valueReference="{k - 1}" causality="input" variability="continuous">'
            '<Real start="0.0"/></ScalarVariable>'
        )
    for k in range(1, n + 1):
        variables.append(
            f'<ScalarVariable name="y[{k}]" valueReference="{n + k - 1}" causality="output" variability="continuous"'
            ' initial="exact"><Real start="0.0"/></ScalarVariable>'
        )
        outputs.append(f'<Unknown index="{n + k}" dependencies=""/>')
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        f'<fmiModelDescription fmiVersion="2.0" modelName="NativeVec" guid="{{native-vec-{n}}}" '
        'variableNamingConvention="structured" generationTool="rebcosim benchmarks">'
        '<CoSimulation modelIdentifier="NativeVec" canHandleVariableCommunicationStepSize="true" '
        'canGetAndSetFMUstate="true" canSerializeFMUstate="true"/>'
        f"<ModelVariables>{''.join(variables)}</ModelVariables>"
        f"<ModelStructure><Outputs>{''.join(outputs)}</Outputs></ModelStructure>"
        "</fmiModelDescription>"
    )


def build_native_fmu(n: int = N, cache_dir: Path = CACHE) -> Path:
    """Compile native_vec_fmu.c with NVEC = n into an FMU (cached by a hash of the source and n)."""
    digest = hashlib.sha256(SOURCE.read_bytes() + str(n).encode()).hexdigest()[:12]
    target = cache_dir / f"NativeVec_{n}_{digest}.fmu"
    if target.is_file():
        return target
    import fmpy

    include = Path(fmpy.__file__).parent / "c-code"
    cache_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        lib = Path(tmp) / "NativeVec.so"
        subprocess.run(
            ["gcc", "-O2", "-shared", "-fPIC", f"-DNVEC={n}", f"-I{include}", str(SOURCE), "-o", str(lib)],
            check=True,
            capture_output=True,
        )
        partial = Path(tmp) / target.name
        with zipfile.ZipFile(partial, "w") as z:
            z.writestr("modelDescription.xml", _model_description(n))
            z.write(lib, "binaries/linux64/NativeVec.so")
        shutil.copyfile(partial, target)
    return target


def _system(fmu: Path, scheme, n: int):
    from rebcosim.master.config import Connection, StepConfig
    from rebcosim.master.cosim import CoSimulation
    from rebcosim.master.units import Unit

    u = tuple(f"u[{k}]" for k in range(1, n + 1))
    y = tuple(f"y[{k}]" for k in range(1, n + 1))
    units = {"a": Unit("a", fmu), "b": Unit("b", fmu)}
    connections = [Connection("a", y, "b", u), Connection("b", y, "a", u)]
    return CoSimulation(units, connections, scheme, StepConfig(H=1e-3))


def _time_master(fmu: Path, scheme, steps: int, n: int) -> dict:
    sim = _system(fmu, scheme, n)
    sim.initialize(0.0, 1e9)
    for _ in range(20):  # warm-up
        sim.advance()
    in_units0 = sum(unit.elapsed for unit in sim.units.values())
    start = time.perf_counter()
    for _ in range(steps):
        sim.advance()
    total = (time.perf_counter() - start) / steps
    in_units = (sum(unit.elapsed for unit in sim.units.values()) - in_units0) / steps
    iterations = sim.records[-1].iterations
    sim.terminate()
    return {
        "total_us": total * 1e6,
        "in_units_us": in_units * 1e6,
        "overhead_us": (total - in_units) * 1e6,
        "iterations_per_step": iterations,
        "total_per_iteration_us": total / iterations * 1e6,
        "overhead_per_iteration_us": (total - in_units) / iterations * 1e6,
    }


def _time_raw_loop(fmu: Path, steps: int, n: int) -> float:
    """The same FMI calls as a Jacobi step, from a bare loop over raw ctypes functions [µs per step]."""
    from rebcosim.master.units import Unit

    a, b = Unit("a", fmu), Unit("b", fmu)
    for unit in (a, b):
        unit.instantiate(0.0, None)
    ports = {
        (unit, kind): unit.port([f"{kind}[{k}]" for k in range(1, n + 1)]) for unit in (a, b) for kind in ("u", "y")
    }
    get, set_, step = a._get_real, a._set_real, a._do_step
    ya, yb, ua, ub = ports[a, "y"], ports[b, "y"], ports[a, "u"], ports[b, "u"]
    t = 0.0
    start = time.perf_counter()
    for _ in range(steps):
        set_(a._c, ua.vrs, n, yb.pointer)
        set_(b._c, ub.vrs, n, ya.pointer)
        step(a._c, ctypes.c_double(t), ctypes.c_double(1e-3), 0)
        step(b._c, ctypes.c_double(t), ctypes.c_double(1e-3), 0)
        get(a._c, ya.vrs, n, ya.pointer)
        get(b._c, yb.vrs, n, yb.pointer)
        t += 1e-3
    elapsed = (time.perf_counter() - start) / steps
    for unit in (a, b):
        unit.terminate()
    return elapsed * 1e6


def _time_libcosim(fmu: Path, steps: int, n: int) -> dict:
    try:
        from libcosimpy.CosimExecution import CosimExecution
        from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
        from libcosimpy.CosimSlave import CosimLocalSlave
    except ImportError as exc:
        return {"error": f"libcosimpy not importable: {exc}"}
    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_step_size(step_size=int(1e6))  # 1 ms in ns
    a = execution.add_local_slave(CosimLocalSlave(fmu_path=str(fmu), instance_name="a"))
    b = execution.add_local_slave(CosimLocalSlave(fmu_path=str(fmu), instance_name="b"))
    for k in range(n):
        execution.connect_real_variables(a, n + k, b, k)
        execution.connect_real_variables(b, n + k, a, k)
    execution.step(20)  # warm-up (includes initialisation)
    start = time.perf_counter()
    ok = execution.step(steps)
    elapsed = (time.perf_counter() - start) / steps
    return {"per_step_us": elapsed * 1e6, "ok": bool(ok)}


def _check_dataflow(fmu: Path, n: int) -> bool:
    """The benchmark system moves data: with y = u + 1 in both units, Jacobi from zeros gives y = k after k steps."""
    from rebcosim.master.config import SchemeConfig

    sim = _system(fmu, SchemeConfig(), n)
    sim.initialize(0.0, 1.0)
    for _ in range(5):
        sim.advance()
    values = sim.units["b"].get(sim.units["b"].port([f"y[{k}]" for k in range(1, n + 1)]))
    sim.terminate()
    return bool(np.all(values == 5.0))


def run(quick: bool = False) -> dict:
    from rebcosim.master.config import SchemeConfig

    steps = 300 if quick else 5000
    fmu = build_native_fmu(N)
    scalars = 2 * N
    budget = BUDGET_BASE_US + BUDGET_PER_SCALAR_US * scalars
    jacobi = _time_master(fmu, SchemeConfig(kind="jacobi"), steps, N)
    gs = _time_master(
        fmu, SchemeConfig(kind="gauss_seidel", order=("a", "b"), iteration="fixed", max_iterations=3), steps, N
    )
    import os

    raw = _time_raw_loop(fmu, steps, N)
    libcosim = _time_libcosim(fmu, steps, N)
    return {
        "load_average_1min": os.getloadavg()[0],
        "system": f"2 native C FMUs, 2 × {N} connected scalars (native_vec_fmu.c), H = 1 ms, {steps} steps",
        "dataflow_ok": _check_dataflow(fmu, N),
        "budget_per_iteration_us": budget,
        "raw_ctypes_loop_us": raw,
        "jacobi": jacobi,
        "gs_fixed3": gs,
        "libcosimpy": libcosim,
        "ratios": {  # same run, same load: comparable even on a busy machine
            "jacobi_total_over_raw_loop": jacobi["total_us"] / raw,
            "jacobi_total_over_libcosim": jacobi["total_us"] / libcosim["per_step_us"]
            if "per_step_us" in libcosim
            else None,
        },
        "within_budget": {
            "jacobi_total": jacobi["total_per_iteration_us"] <= budget,
            "gs_fixed3_total_per_iteration": gs["total_per_iteration_us"] <= budget,
        },
    }
