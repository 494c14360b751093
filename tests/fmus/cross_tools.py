"""Fixed-step Jacobi (ZOH) runs of a small FMU system in three hosts: a plain fmpy loop, libcosim, ecos.

A system is ``units`` (name → (fmu path, parameters)), ``connections`` ((source unit, variable, target unit,
variable)), ``inputs`` (unit → {variable: value} held constant, unconnected) and ``record`` ((unit, variable)
pairs). Every runner returns ``{(unit, variable): array(n_steps)}`` sampled after each macro-step. All three
are deterministic ZOH Jacobi: step every unit from t_n with the inputs of t_n, then read outputs and pass them
on, so their trajectories agree to round-off (issue 6). Outputs are sampled right after the steps, before the
exchange, as libcosim's last-value observer sees them; inputs are not compared (libcosim sets them lazily, just
before the next step).

Loaded by the tests by file path (the test folder is not a package).
"""

from __future__ import annotations

import numpy as np

from rebcosim.master.host import FmuInstance


def run_plain(units, connections, inputs, record, h: float, n_steps: int) -> tuple[dict, dict]:
    """The reference: fmpy FMU2Slave instances stepped by a plain Jacobi loop.

    Returns the samples taken right after each step (what libcosim's observer sees) and those taken after the
    exchange (what ecos's ``get_real`` sees: a feedthrough output such as PEEC's F then reflects the new θ).
    """
    inst = {name: FmuInstance(path, name, params) for name, (path, params) in units.items()}
    try:
        for name, unit in inst.items():
            unit.fmu.setupExperiment(startTime=0.0)
            unit.fmu.enterInitializationMode()
            for var, value in inputs.get(name, {}).items():
                unit.set_value(var, value)
            unit.fmu.exitInitializationMode()

        pairs: dict = {}
        for su, sv, tu, tv in connections:
            sources, targets = pairs.setdefault((su, tu), ([], []))
            sources.append(sv)
            targets.append(tv)

        def exchange():  # read every output first, then set: Jacobi
            values = {key: inst[key[0]].get_many(src) for key, (src, _) in pairs.items()}
            for key, (_, dst) in pairs.items():
                inst[key[1]].set_many(dst, values[key])

        exchange()
        before = {key: [] for key in record}
        after = {key: [] for key in record}
        for _ in range(n_steps):
            statuses = [unit.step(h) for unit in inst.values()]
            if any(statuses):
                raise RuntimeError(f"doStep statuses {statuses}")
            for unit_name, var in record:  # outputs as the step left them, before new inputs arrive
                before[(unit_name, var)].append(inst[unit_name].get_many([var])[0])
            exchange()
            for unit_name, var in record:  # feedthrough outputs now see the new inputs
                after[(unit_name, var)].append(inst[unit_name].get_many([var])[0])
        return {key: np.array(v) for key, v in before.items()}, {key: np.array(v) for key, v in after.items()}
    finally:
        for unit in inst.values():
            unit.close()


def run_master(units, connections, record, h: float, n_steps: int, read_order: str) -> dict:
    """The same system under rebcosim's master: fixed-step Jacobi, ZOH, no iteration, the given read order.

    Connections between the same two units become one vector :class:`Connection` each (one fmi2GetReal and one
    fmi2SetReal per port). Samples are taken after each accepted step, before the next one sets new inputs —
    what libcosim's observer sees. No unconnected ``inputs``: the master has no constant-input source.
    """
    from rebcosim.master.config import Connection, SchemeConfig, StepConfig
    from rebcosim.master.cosim import CoSimulation
    from rebcosim.master.units import Unit

    master_units = {name: Unit(name, path, dict(params)) for name, (path, params) in units.items()}
    pairs: dict = {}
    for su, sv, tu, tv in connections:
        sources, targets = pairs.setdefault((su, tu), ([], []))
        sources.append(sv)
        targets.append(tv)
    wiring = [Connection(su, tuple(src), tu, tuple(dst)) for (su, tu), (src, dst) in pairs.items()]
    scheme = SchemeConfig(kind="jacobi", hold="zoh", iteration="none", read_order=read_order)
    sim = CoSimulation(master_units, wiring, scheme, StepConfig(H=h))
    sim.initialize(0.0, h * n_steps)
    try:
        ports = {key: master_units[key[0]].port([key[1]]) for key in record}
        out = {key: [] for key in record}
        for _ in range(n_steps):
            sim.advance()
            for key, port in ports.items():
                out[key].append(master_units[key[0]].get(port)[0])
    finally:
        sim.terminate()
    return {key: np.array(v) for key, v in out.items()}


def run_libcosim(units, connections, inputs, record, h: float, n_steps: int) -> dict:
    """The same system under libcosim's fixed-step algorithm (libcosimpy; time in integer nanoseconds)."""
    from fmpy import read_model_description
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.WARNING)

    execution = CosimExecution.from_step_size(step_size=int(round(h * 1e9)))
    index, refs, types = {}, {}, {}
    for name, (path, params) in units.items():
        md = read_model_description(str(path))
        refs[name] = {v.name: v.valueReference for v in md.modelVariables}
        types[name] = {v.name: v.type for v in md.modelVariables}
        index[name] = execution.add_local_slave(CosimLocalSlave(fmu_path=str(path), instance_name=name))
        for var, value in {**params, **inputs.get(name, {})}.items():
            kind = types[name][var]
            if kind == "Real":
                execution.real_initial_value(index[name], refs[name][var], float(value))
            elif kind == "Integer":
                execution.integer_initial_value(index[name], refs[name][var], int(value))
            elif kind == "Boolean":
                execution.boolean_initial_value(index[name], refs[name][var], bool(value))
            else:
                execution.string_initial_value(index[name], refs[name][var], str(value))
    for su, sv, tu, tv in connections:
        execution.connect_real_variables(index[su], refs[su][sv], index[tu], refs[tu][tv])
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    out = {key: [] for key in record}
    for _ in range(n_steps):
        if not execution.step():
            raise RuntimeError(f"libcosim step failed: {execution.status()}")
        for unit_name, var in record:
            out[(unit_name, var)].append(observer.last_real_values(index[unit_name], [refs[unit_name][var]])[0])
    return {key: np.array(v) for key, v in out.items()}


def run_ecos(units, connections, inputs, record, h: float, n_steps: int) -> dict:
    """The same system under ecos's fixed-step algorithm (ecospy; parallel stepping on TBB)."""
    from ecospy.EcosSimulation import EcosSimulation
    from ecospy.EcosSimulationStructure import EcosSimulationStructure
    from ecospy.lib import EcosLib

    EcosLib.set_log_level("warn")

    from fmpy import read_model_description

    cast = {"Real": float, "Integer": int, "Boolean": bool, "String": str}
    structure = EcosSimulationStructure()
    initial = {}
    for name, (path, params) in units.items():
        structure.add_model(name, str(path))
        types = {v.name: v.type for v in read_model_description(str(path)).modelVariables}
        for var, value in {**params, **inputs.get(name, {})}.items():
            initial[f"{name}::{var}"] = cast[types[var]](value)
    structure.add_parameter_set("initial", initial)
    for su, sv, tu, tv in connections:
        structure.make_real_connection(f"{su}::{sv}", f"{tu}::{tv}")
    sim = EcosSimulation(structure=structure, step_size=h)
    try:
        sim.init(parameter_set="initial")
        out = {key: [] for key in record}
        for _ in range(n_steps):
            sim.step()
            for unit_name, var in record:
                out[(unit_name, var)].append(sim.get_real(f"{unit_name}::{var}"))
        sim.terminate()
    finally:
        sim.free()
    return {key: np.array(v) for key, v in out.items()}
