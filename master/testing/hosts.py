"""Other FMI hosts as plain functions, so tests can run them in a child process (see :mod:`.isolated`).

Each function takes and returns plain data (paths, numbers, lists), never host objects.
"""

from __future__ import annotations


def libcosim_last_values(archive: str, step: float, stop: float, requests: dict[str, list[str]]) -> dict:
    """Run an SSP archive in libcosim (libcosimpy) with a fixed step and return the last values.

    archive : str — path of the .ssp file
    step, stop : float — macro-step and stop time [s]; libcosim counts integer nanoseconds, so both are rounded
    requests : dict — unit name → real variable names to read at the end
    Returns unit name → list of floats, in the order requested.
    """
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_ssp_file(str(archive), step_size=round(step * 1e9))
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    if not execution.simulate_until(round(stop * 1e9)):
        raise RuntimeError(f"libcosim failed to simulate {archive} until {stop} s")
    index = {s.name.decode(): s.index for s in execution.slave_infos()}
    out = {}
    for unit, names in requests.items():
        refs = {v.name.decode(): v.reference for v in execution.slave_variables(index[unit])}
        out[unit] = [float(v) for v in observer.last_real_values(index[unit], [refs[n] for n in names])]
    return out


def ecos_values(
    archive: str, step: float, stop: float, requests: dict[str, list[str]], parameter_set: str | None = None
) -> dict:
    """Run an SSP archive in ecos (ecospy) with a fixed step and return the values read at the end.

    archive : str — path of the .ssp file
    step, stop : float — macro-step and stop time [s]
    requests : dict — unit name → real variable names to read at the end
    parameter_set : str | None — the SSP parameter set to apply (ecos applies one only when asked)
    Returns unit name → list of floats, in the order requested.
    """
    import ecospy

    sim = ecospy.EcosSimulation(step_size=step, ssp_path=str(archive))
    try:
        if parameter_set is None:
            sim.init()
        else:
            sim.init(parameter_set=parameter_set)
        sim.step_until(stop)
        return {unit: [float(sim.get_real(f"{unit}::{n}")) for n in names] for unit, names in requests.items()}
    finally:
        sim.terminate()
