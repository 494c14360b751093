"""The SPH shell FMU (250 µm, grid 10 × 45): validation, agreement with the model, rollback, errors, and both
FMUs in one process.

Reference: the ShellModel driven directly with the same forces (same code, bundled under another name).
Tests that step the shell are slow (a 250 µm equilibrium takes seconds on this machine).
"""

import os
import shutil
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu, validate_model_description

from rebcosim.fmus.ports import state_from_bytes
from rebcosim.master.host import FmuInstance
from rebcosim.master.units import free_instance
from rebcosim.models.common import CouplingGrid
from rebcosim.models.sph.shell.model import ShellModel

N = 450
H = 1.0
GRID = CouplingGrid(nw=10, nl=45, length=45e-3, width=4e-3)


def edge_forces(scale: float) -> np.ndarray:
    """Opposite out-of-plane line loads on the two edges of the free span: a pure twisting load [N per cell]."""
    forces = np.zeros((N, 3))
    i, j = GRID.cell_ij(np.arange(N))
    x = GRID.centroids()[:, 0]
    free = (x > 10e-3) & (x < 35e-3)
    forces[(i == 0) & free, 2] = -scale
    forces[(i == GRID.nw - 1) & free, 2] = scale
    return forces


def _sph(path, name="sph", params=None):
    unit = FmuInstance(path, name, params or {})
    unit.initialize(0.0)
    return unit


def _set_forces(unit, forces):
    for axis, column in zip("xyz", forces.T, strict=True):
        unit.set(f"F{axis}", column)


def test_model_structure_and_fmutool_pass(sph_fmu_10x45, fmutool_check):
    md = read_model_description(str(sph_fmu_10x45))
    assert validate_model_description(md, validate_variable_names=False, validate_model_structure=True) == []
    log = fmutool_check(sph_fmu_10x45)
    assert "compliant with FMI-2.0" in log and "No semantic error" in log, log


@pytest.mark.slow
@pytest.mark.ci
def test_fmpy_validation_passes(sph_fmu_10x45):
    # everything, including fmpy's grammar check of 4000 structured names (a lark parse each: ~30 s here)
    assert validate_fmu(str(sph_fmu_10x45)) == []


@pytest.mark.slow
@pytest.mark.ci
def test_fmu_reproduces_the_model_and_rolls_back_bit_identically(sph_fmu_10x45):
    unit = _sph(sph_fmu_10x45)
    model = ShellModel(GRID)
    try:
        assert np.all(unit.get("theta") == 0.0)  # initial="exact" start value: the undeformed tape
        forces = edge_forces(2e-4)
        _set_forces(unit, forces)
        assert unit.step(H) == 0
        model.step(0.0, H, forces)
        assert np.abs(unit.get("theta") - model.theta()).max() <= 1e-12 * np.abs(model.theta()).max()
        assert np.abs(model.theta()).max() > 1e-4  # the load really twists the tape
        assert unit.get("strain_energy")[0] == pytest.approx(model.outputs()["strain_energy"], rel=1e-12)
        state = unit.get_state()
        _set_forces(unit, 2 * forces)
        assert unit.step(H) == 0
        first = unit.outputs()
        unit.set_state(state)  # restores the inputs of that instant too: set the new load again, as a master does
        unit.free_state(state)
        unit.t = H
        _set_forces(unit, 2 * forces)
        assert unit.step(H) == 0
        second = unit.outputs()
        for name, values in first.items():
            assert values.tobytes() == second[name].tobytes(), name
    finally:
        unit.close()


@pytest.mark.slow
def test_non_converging_step_is_discarded_with_the_state_unchanged(sph_fmu_10x45):
    # one Newton iteration, no load cuts, no overdamped passage: a large load cannot reach equilibrium
    unit = _sph(sph_fmu_10x45, params={"max_iter": 1, "max_load_cuts": 0, "passage": "none"})
    try:
        before = state_from_bytes(unit.serialize())
        _set_forces(unit, edge_forces(5e-2))
        assert unit.step(H) == 2
        after = state_from_bytes(unit.serialize())
        for key, value in before["slave"]["model"].items():
            assert value.tobytes() == after["slave"]["model"][key].tobytes(), key
        assert np.all(unit.get("theta") == 0.0)
    finally:
        unit.close()


@pytest.mark.slow
def test_a_discarded_step_reaches_the_master_in_the_shells_own_words(sph_fmu_10x45):
    # the master's Unit collects the FMU's log: the StepRejected a user sees carries the shell's last Newton residual
    from rebcosim.master.errors import StepRejected
    from rebcosim.master.units import Unit

    unit = Unit("sph", sph_fmu_10x45, {"max_iter": 1, "max_load_cuts": 0, "passage": "none"})
    unit.instantiate(0.0, 10.0)
    try:
        forces = edge_forces(5e-2)
        for axis, column in zip("xyz", forces.T, strict=True):
            port = unit.port([f"F{axis}[{k + 1}]" for k in range(column.size)])
            port.buffer[:] = column
            unit.set(port)
        with pytest.raises(StepRejected, match=r"the unit said: .*shell static solve did not converge: \|R\| = "):
            unit.step(0.0, H)
    finally:
        unit.terminate()


def test_invalid_parameter_fails_initialisation_with_fmi2error_and_names_it(sph_fmu_10x45):
    unit = FmuInstance(sph_fmu_10x45, "bad", {"n_thickness_points": 3})
    unit.fmu.setupExperiment(startTime=0.0)
    unit.fmu.enterInitializationMode()
    # fmi2Error (FMI 2.0 §2.1.3), through rebcosim's binary (fmus/shim.py; pythonfmu's alone gives fmi2Fatal)
    assert unit._raw["fmi2ExitInitializationMode"](unit.fmu.component) == 3
    assert any("n_thickness_points" in msg for s, _, msg in unit.messages if s == 3), unit.messages
    free_instance(unit.fmu)


def _bundle_name(fmu) -> str:
    with zipfile.ZipFile(fmu) as archive:
        names = {n.split("/")[1] for n in archive.namelist() if n.startswith("resources/rebcosim_")}
    (name,) = names
    return name


def test_both_bundles_load_from_the_stable_code_folder(sph_fmu_10x45, peec_fmu_10x45, peec_parameters):
    """numba keys its cache on the source path (docs/design.md §6): each FMU's code must be imported from the stable
    per-version folder, also for the second FMU of a process, after pythonfmu has put that FMU's own extraction
    folder first on sys.path — or every run recompiles the shell (minutes)."""
    units = [FmuInstance(peec_fmu_10x45, "peec", peec_parameters), FmuInstance(sph_fmu_10x45, "sph")]
    try:
        for unit in units:
            module = sys.modules[_bundle_name(unit.path)]
            source = Path(module.__file__).resolve()
            assert not source.is_relative_to(Path(unit.unzip_dir).resolve()), source
            assert source.parent.parent.name == "fmu-code" or "REBCOSIM_FMU_CODE_DIR" in os.environ, source
    finally:
        for unit in units:
            free_instance(unit.fmu)
            shutil.rmtree(unit.unzip_dir, ignore_errors=True)


@pytest.mark.slow
@pytest.mark.ci
def test_both_fmus_and_two_instances_in_one_process(sph_fmu_10x45, peec_fmu_10x45, peec_parameters):
    units = [
        _sph(sph_fmu_10x45, "sph_a"),
        _sph(sph_fmu_10x45, "sph_b"),
        FmuInstance(peec_fmu_10x45, "peec", peec_parameters),
    ]
    units[2].initialize(0.0)
    try:
        forces = edge_forces(1e-4)
        for unit in units[:2]:
            _set_forces(unit, forces)
        assert [u.step(H) for u in units] == [0, 0, 0]
        assert units[0].get("theta").tobytes() == units[1].get("theta").tobytes()
        assert np.abs(units[2].get("Fz")).max() > 0  # the PEEC unit runs beside them
    finally:
        for unit in units:
            unit.close()
