"""rebcosim's linux64 model binary (fmus/shim.py, fmus/fmi2_python.c): what it fixes, and that it changes nothing else.

Reference: pythonfmu 0.7.0's own binary, taken out of the same FMU (``without_shim``). It returns fmi2Fatal for an
invalid parameter (every Python exception becomes pythonfmu::fatal_error: PySlaveInstance.cpp
handle_py_exception, lines 628–660 at NTNU-IHB/PythonFMU f301adc). If a pythonfmu release ever returns fmi2Error
by itself, ``test_pythonfmu_alone_reports_an_invalid_parameter_as_fatal`` fails. The reference-count checks
below hold for rebcosim's binary only: pythonfmu's findClass releases the entry module's globals once per
instantiation, and after an exception releases the instance twice (the faults behind CI's garbage-collector
crashes).
"""

import ctypes
import gc
import shutil
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from rebcosim.fmus.shim import WRAPPED, shim_binary_name, without_shim
from rebcosim.master.host import FmuInstance
from rebcosim.master.units import free_instance

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="rebcosim's binary is built for linux64 only")

BAD = {"dt_min": 5.0, "dt_max": 1.0}  # dt_min > dt_max: PeecConfig rejects it, naming both
H = 1.0


def _without_shim(fmu, target):
    """A copy of ``fmu`` whose linux64 model binary is pythonfmu's wrapper again (as pythonfmu builds it)."""
    return without_shim(fmu, target, "RebcosimPeec")


def _exit_status(path, params, name):
    unit = FmuInstance(path, name, params)
    unit.fmu.setupExperiment(startTime=0.0)
    unit.fmu.enterInitializationMode()
    status = unit._raw["fmi2ExitInitializationMode"](unit.fmu.component)
    return unit, status


def _exported_fmi2(path) -> set[str]:
    out = subprocess.run(["nm", "-D", "--defined-only", str(path)], capture_output=True, text=True, check=True)
    return {line.split()[-1] for line in out.stdout.splitlines() if line.split()[-1].startswith("fmi2")}


@pytest.mark.skipif(shutil.which("nm") is None, reason="needs nm (binutils)")
def test_shim_exports_every_fmi_function_of_pythonfmu(peec_fmu_10x45, tmp_path):
    """A host resolves each FMI function in the model binary: ours must export all that pythonfmu's does."""
    with zipfile.ZipFile(peec_fmu_10x45) as fmu:
        fmu.extract(shim_binary_name("RebcosimPeec"), tmp_path)
        fmu.extract(f"binaries/linux64/{WRAPPED}", tmp_path)
    shim = _exported_fmi2(tmp_path / shim_binary_name("RebcosimPeec"))
    wrapped = _exported_fmi2(tmp_path / "binaries" / "linux64" / WRAPPED)
    assert len(wrapped) == 34  # FMI 2.0 co-simulation API: 34 functions (fmi2Functions.h, CS + common)
    assert shim == wrapped
    lib = ctypes.CDLL(str(tmp_path / shim_binary_name("RebcosimPeec")))
    assert lib.rebcosim_status_shim_version() == 2  # fmi2_python.c (1 was a shim forwarding to pythonfmu)


def test_pythonfmu_alone_reports_an_invalid_parameter_as_fatal(peec_fmu_10x45, peec_parameters, tmp_path):
    """The behaviour the shim corrects, pinned: without it the same FMU returns fmi2Fatal (4)."""
    stock = _without_shim(peec_fmu_10x45, tmp_path / "stock.fmu")
    unit, status = _exit_status(stock, dict(peec_parameters, **BAD), "stock")
    assert status == 4  # fmi2Fatal: pythonfmu 0.7 maps every Python exception to it
    assert any("dt_min" in msg for s, _, msg in unit.messages if s == 3), unit.messages  # same logged message
    free_instance(unit.fmu)


def test_shim_changes_no_other_status_or_value(peec_fmu_10x45, peec_parameters, tmp_path):
    """Valid parameters: the shimmed and the stock FMU step to bit-identical forces (the shim only forwards)."""
    stock = _without_shim(peec_fmu_10x45, tmp_path / "stock.fmu")
    results = []
    for path, name in ((peec_fmu_10x45, "shimmed"), (stock, "stock")):
        unit = FmuInstance(path, name, peec_parameters)
        unit.initialize(0.0)
        try:
            unit.set("theta", 0.01)
            assert [unit.step(H), unit.step(H)] == [0, 0]
            assert unit._raw["fmi2DoStep"](unit.fmu.component, ctypes.c_double(0.0), ctypes.c_double(H), 0) == 2
            results.append(unit.get("Fz"))
        finally:
            unit.close()
    assert np.abs(results[0]).max() > 0
    assert results[0].tobytes() == results[1].tobytes()


def _slave_class(fmu):
    """The Python class of the ``.fmu``'s slave: ``RebcosimPeec`` of the entry module its slavemodule.txt names."""
    with zipfile.ZipFile(fmu) as archive:
        module = archive.read("resources/slavemodule.txt").decode().strip()
    return sys.modules[module].RebcosimPeec


def test_instantiation_keeps_the_entry_module_and_class_references_balanced(peec_fmu_10x45, peec_parameters):
    """Three instantiate/free cycles in one process leave the entry module's globals and the slave class with the
    same reference counts as after the first (pythonfmu's binary: the globals lose one per instantiation)."""
    counts = []
    for k in range(3):
        unit = FmuInstance(peec_fmu_10x45, f"cycle{k}", peec_parameters)
        unit.initialize(0.0)
        cls = _slave_class(peec_fmu_10x45)
        module = sys.modules[cls.__module__]
        unit.close()
        del unit
        gc.collect()
        counts.append((sys.getrefcount(module.__dict__), sys.getrefcount(cls)))
    assert counts[1] == counts[0] and counts[2] == counts[0], counts


def test_a_failed_initialisation_releases_the_instance_exactly_once(peec_fmu_10x45, peec_parameters):
    """fmi2Error from exit-initialisation, then fmi2FreeInstance: the slave object is freed (no extra
    reference kept, none released twice), and the class's count returns to what it was."""
    warm, status = _exit_status(peec_fmu_10x45, peec_parameters, "warm")
    assert status == 0
    cls = _slave_class(peec_fmu_10x45)
    free_instance(warm.fmu)
    del warm
    gc.collect()
    before = sys.getrefcount(cls)
    alive_before = sum(isinstance(o, cls) for o in gc.get_objects())
    unit, status = _exit_status(peec_fmu_10x45, dict(peec_parameters, **BAD), "bad")
    assert status == 3
    assert sum(isinstance(o, cls) for o in gc.get_objects()) == alive_before + 1
    free_instance(unit.fmu)
    del unit
    gc.collect()
    assert sum(isinstance(o, cls) for o in gc.get_objects()) == alive_before
    assert sys.getrefcount(cls) == before


def test_state_handles_follow_fmi_2_0(peec_fmu_10x45, peec_parameters):
    """fmi2GetFMUstate into an existing state updates that state (the same handle, FMI 2.0 §2.1.8: pythonfmu's
    binary allocates a new one and leaks the old); fmi2FreeFMUstate sets the handle to NULL; restoring the updated
    handle gives the later outputs, bit for bit."""
    unit = FmuInstance(peec_fmu_10x45, "states", peec_parameters)
    unit.initialize(0.0)
    get, set_, free = (unit._raw[f"fmi2{n}FMUstate"] for n in ("Get", "Set", "Free"))
    c = unit.fmu.component
    try:
        handle = ctypes.c_void_p()
        assert get(c, ctypes.byref(handle)) == 0 and handle.value is not None
        first = handle.value
        unit.set("theta", 0.01)
        assert unit.step(H) == 0
        later = unit.get("Fz").copy()
        assert get(c, ctypes.byref(handle)) == 0
        assert handle.value == first  # updated in place
        assert unit.step(H) == 0
        assert set_(c, handle) == 0
        np.testing.assert_array_equal(unit.get("Fz"), later)
        assert free(c, ctypes.byref(handle)) == 0
        assert handle.value is None
    finally:
        unit.close()
