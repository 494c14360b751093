"""The PEEC FMU on the CI grid 10 × 45: validation, feedthrough, rollback, serialisation, errors.

Reference for the numbers: the same PeecModel driven directly (no FMI), which the FMU must reproduce to
round-off — it runs the same code, bundled under another package name.
"""

import json
import subprocess
import sys

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu, validate_model_description

from rebcosim.master.host import FmuInstance
from rebcosim.master.units import free_instance
from rebcosim.models.common import CouplingGrid
from rebcosim.models.peec import ConstantCriticalCurrent, FieldHistory, PeecConfig, PeecModel

N = 450
H = 1.0  # macro-step [s]: exact in binary, so t = k·H is the same double in every host


def _peec(path, params, name="peec"):
    unit = FmuInstance(path, name, params)
    unit.initialize(0.0)
    return unit


def _plain_model(**config):
    """The model the FMU wraps, configured like conftest.PEEC_TEST_PARAMETERS (ramp 0.5 T at 0.05 T/s, 18°)."""
    grid = CouplingGrid(nw=10, nl=45, length=45e-3, width=4e-3)
    field = FieldHistory.ramp(0.5, 10.0, angle=np.deg2rad(18.0))
    return PeecModel(grid, PeecConfig(field=field, **config))


def test_model_structure_and_fmutool_pass(peec_fmu_10x45, fmutool_check):
    md = read_model_description(str(peec_fmu_10x45))
    assert validate_model_description(md, validate_variable_names=False, validate_model_structure=True) == []
    log = fmutool_check(peec_fmu_10x45)
    assert "compliant with FMI-2.0" in log and "No semantic error" in log, log


@pytest.mark.slow
@pytest.mark.ci
def test_fmpy_validation_passes(peec_fmu_10x45):
    # everything, including fmpy's grammar check of 2700 structured names (a lark parse each: ~20 s here)
    assert validate_fmu(str(peec_fmu_10x45)) == []


def test_feedthrough_forces_follow_theta_and_match_the_model(peec_fmu_10x45, peec_parameters):
    unit = _peec(peec_fmu_10x45, peec_parameters)
    model = _plain_model()
    try:
        for _ in range(2):
            assert unit.step(H) == 0
            model.step(model.t, H, np.zeros(N))
        theta = np.linspace(0.0, 0.05, N)
        unit.set("theta", theta)  # no step: F must be F(θ) of this instant (docs/theory/coupling.md §5.4)
        expected = model.cell_forces(theta)
        got = np.column_stack([unit.get("Fx"), unit.get("Fy"), unit.get("Fz")])
        scale = np.abs(expected).max()
        assert scale > 0
        assert np.abs(got - expected).max() <= 1e-12 * scale  # same code, same inputs: round-off only
        assert np.allclose(unit.get("kmag"), model.kmag(theta), rtol=1e-12, atol=1e-14 * scale)
        outputs = model.outputs(theta)
        assert unit.get("torque")[0] == pytest.approx(outputs["torque"], rel=1e-12)
        assert unit.get("magnetic_energy")[0] == pytest.approx(outputs["magnetic_energy"], rel=1e-12)
        assert np.all(unit.get("I") == model.current)
    finally:
        unit.close()


def test_declared_dependencies_cover_the_real_ones(peec_fmu_10x45):
    """Every θ_j that changes F_k numerically is listed in F_k's ModelStructure dependencies."""
    md = read_model_description(str(peec_fmu_10x45))
    declared = {u.variable.name: {d.name for d in u.dependencies} for u in md.outputs}
    model = _plain_model()
    model.step(0.0, 2.0, np.zeros(N))
    base = model.cell_forces(np.zeros(N))
    missing = []
    for j in range(0, N, 7):  # every 7th cell: covers edges, interior and both ends of the 10 × 45 grid
        theta = np.zeros(N)
        theta[j] = 1e-3
        changed = np.nonzero(np.any(model.cell_forces(theta) != base, axis=1))[0]
        missing += [(k, j) for k in changed if f"theta[{j + 1}]" not in declared[f"Fz[{k + 1}]"]]
    assert not missing, f"undeclared dependencies (k, j): {missing[:10]}"
    assert declared["I[1]"] == set() and len(declared["torque"]) == N


def test_rollback_is_bit_identical(peec_fmu_10x45, peec_parameters):
    unit = _peec(peec_fmu_10x45, peec_parameters)
    try:
        unit.set("theta", 0.01)
        assert unit.step(H) == 0
        state = unit.get_state()
        t = unit.t
        assert unit.step(H) == 0
        first = unit.outputs()
        unit.set_state(state)
        unit.t = t
        unit.free_state(state)
        assert unit.step(H) == 0
        second = unit.outputs()
        for name, values in first.items():
            assert values.tobytes() == second[name].tobytes(), name  # bit-identical (docs/design.md §6)
    finally:
        unit.close()


_CHILD = """
import json, sys
import numpy as np
from rebcosim.master.host import FmuInstance
path, params, state_file, out_file = sys.argv[1], json.loads(sys.argv[2]), sys.argv[3], sys.argv[4]
unit = FmuInstance(path, "child", params)
unit.initialize(0.0)
unit.deserialize(open(state_file, "rb").read())
unit.t = 2.0
assert unit.step(1.0) == 0
np.savez(out_file, **unit.outputs())
unit.close()
"""


def test_serialised_state_continues_identically_in_a_new_process(peec_fmu_10x45, peec_parameters, tmp_path):
    unit = _peec(peec_fmu_10x45, peec_parameters)
    try:
        unit.set("theta", 0.02)
        for _ in range(2):
            assert unit.step(H) == 0
        (tmp_path / "state.bin").write_bytes(unit.serialize())
        assert unit.step(H) == 0
        here = unit.outputs()
    finally:
        unit.close()
    proc = subprocess.run(
        [sys.executable, "-c", _CHILD, str(peec_fmu_10x45), json.dumps(peec_parameters),
         str(tmp_path / "state.bin"), str(tmp_path / "child.npz")],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    there = np.load(tmp_path / "child.npz")
    for name, values in here.items():
        assert values.tobytes() == there[name].tobytes(), name  # identical continuation


def test_two_instances_are_independent(peec_fmu_10x45, peec_parameters):
    a = _peec(peec_fmu_10x45, peec_parameters, "a")
    b = _peec(peec_fmu_10x45, peec_parameters, "b")
    try:
        assert a.step(H) == 0 and b.step(H) == 0
        assert a.get("Fz").tobytes() == b.get("Fz").tobytes()
        before = b.outputs()
        a.set("theta", 0.1)
        assert a.step(H) == 0
        after = b.outputs()
        assert all(before[k].tobytes() == after[k].tobytes() for k in before)  # b untouched by a
        assert a.get("B")[0] == pytest.approx(0.1, rel=1e-12) and b.get("B")[0] == pytest.approx(0.05, rel=1e-12)
    finally:
        a.close()
        b.close()


def test_non_converging_step_is_discarded_with_the_state_unchanged(peec_fmu_10x45, peec_parameters):
    # one Newton iteration and no room to cut the substep: the first substep cannot converge
    params = dict(peec_parameters, max_newton=1, dt_min=1.0, dt_max=1.0, newton_tol=1e-15)
    unit = _peec(peec_fmu_10x45, params)
    try:
        before = unit.serialize()
        outputs = unit.outputs()
        assert unit.step(H) == 2  # fmi2Discard
        assert any(status == 2 and "ConvergenceError" in msg for status, _, msg in unit.messages), unit.messages
        after = unit.serialize()
        from rebcosim.fmus.ports import state_from_bytes

        sb, sa = state_from_bytes(before), state_from_bytes(after)
        assert sb["real"].tobytes() == sa["real"].tobytes()
        for key, value in sb["slave"]["model"].items():
            assert np.asarray(value).tobytes() == np.asarray(sa["slave"]["model"][key]).tobytes(), key
        assert all(outputs[k].tobytes() == unit.outputs()[k].tobytes() for k in outputs)
    finally:
        unit.close()


def test_nan_input_never_reaches_an_output(peec_fmu_10x45, peec_parameters):
    unit = _peec(peec_fmu_10x45, peec_parameters)
    try:
        assert unit.step(H) == 0
        fz = unit.get("Fz")
        theta = np.zeros(N)
        theta[17] = np.nan
        unit.set("theta", theta)
        assert np.all(unit.get("Fz") == fz)  # previous, finite values are kept
        assert unit.step(H) == 2  # a NaN input cannot be stepped: fmi2Discard
        assert all(np.all(np.isfinite(v)) for v in unit.outputs().values())
        assert any("theta" in msg and "not finite" in msg for _, _, msg in unit.messages)
    finally:
        unit.close()


def test_invalid_parameter_fails_initialisation_with_fmi2error_and_names_it(peec_fmu_10x45, peec_parameters):
    """FMI 2.0 §2.1.3: a user error is fmi2Error (3) — this instance is unusable, may be reset or freed, the
    others are unaffected — not fmi2Fatal (4). pythonfmu's binary alone gives 4 (test_shim.py); ours gives 3."""
    unit = FmuInstance(peec_fmu_10x45, "bad", dict(peec_parameters, dt_min=5.0, dt_max=1.0))
    unit.fmu.setupExperiment(startTime=0.0)
    unit.fmu.enterInitializationMode()
    status = unit._raw["fmi2ExitInitializationMode"](unit.fmu.component)
    assert status == 3  # fmi2Error
    errors = [msg for s, _, msg in unit.messages if s == 3]
    assert any("dt_min" in msg and "dt_max" in msg for msg in errors), unit.messages
    # fmi2Error leaves the instance resettable (FMI 2.0 §4.2.4 state machine: Error → fmi2Reset → instantiated)
    assert unit._raw["fmi2Reset"](unit.fmu.component) == 0
    for name, value in peec_parameters.items():
        unit.set_value(name, value)
    unit.initialize(0.0)
    assert unit.step(H) == 0
    unit.close()
    good = _peec(peec_fmu_10x45, peec_parameters, "good")  # the process and another instance still work
    try:
        assert good.step(H) == 0
    finally:
        good.close()


def test_bad_instance_can_be_freed_after_the_error(peec_fmu_10x45, peec_parameters):
    """pythonfmu drops its references to a failed instance twice: freeing it must not crash (fmus/ports.py)."""
    unit = FmuInstance(peec_fmu_10x45, "bad", dict(peec_parameters, kc_model="kim", kc_b0=-1.0))
    unit.fmu.setupExperiment(startTime=0.0)
    unit.fmu.enterInitializationMode()
    assert unit._raw["fmi2ExitInitializationMode"](unit.fmu.component) == 3
    assert any("kc_b0" in msg for s, _, msg in unit.messages if s == 3), unit.messages
    free_instance(unit.fmu)


def test_master_unit_reports_the_error_and_terminates_cleanly(peec_fmu_10x45, peec_parameters):
    """Through the master's Unit: fmi2Error (not fatal), so terminate/free run, and the process carries on."""
    from rebcosim.master.errors import UnitError
    from rebcosim.master.units import Unit

    unit = Unit("bad", peec_fmu_10x45, dict(peec_parameters, dt_min=5.0, dt_max=1.0))
    with pytest.raises(UnitError, match=r"fmi2ExitInitializationMode returned fmi2Error \(3\)"):
        unit.instantiate(0.0, 10.0)
    assert not unit._fatal
    unit.terminate()  # fmi2Terminate + fmi2FreeInstance on the failed instance: must not crash
    good = Unit("good", peec_fmu_10x45, peec_parameters)
    good.instantiate(0.0, 10.0)
    good.step(0.0, H)
    good.terminate()


def test_interpolated_input_hold_matches_the_model(peec_fmu_10x45, peec_parameters):
    """input_hold = interpolate: θ set before doStep(t, H) is θ(t + H), reached linearly (docs/design.md §3.3)."""
    # substeps of at most 0.25 s resolve the θ ramp inside the step; a low constant Kc puts the currents in the
    # dissipative (path-dependent) regime — below Kc the response is inductive, I = −L⁻¹ΔΦ, and the path is moot
    kc = ConstantCriticalCurrent(2e3)
    unit = _peec(peec_fmu_10x45, dict(peec_parameters, input_hold="interpolate", dt_max=0.25, kc_model="constant",
                                      kc0=kc.kc))  # fmt: skip
    model = _plain_model(dt_max=0.25, critical_current=kc)
    try:
        theta = np.full(N, 0.05)
        unit.set("theta", theta)
        assert unit.step(H) == 0
        model.step(0.0, H, theta, hold="interpolate")
        expected = model.cell_forces(theta)[:, 2]
        assert np.abs(unit.get("Fz") - expected).max() <= 1e-12 * np.abs(expected).max()
        zoh = _plain_model(dt_max=0.25, critical_current=kc)
        zoh.step(0.0, H, theta, hold="zoh")
        assert np.abs(zoh.cell_forces(theta)[:, 2] - expected).max() > 1e-6 * np.abs(expected).max()  # it matters
    finally:
        unit.close()


def test_snapshots_follow_the_interval(peec_fmu_10x45, peec_parameters, tmp_path):
    unit = _peec(peec_fmu_10x45, dict(peec_parameters, snapshot_dir=str(tmp_path), snapshot_interval=2.0))
    try:
        for _ in range(4):
            assert unit.step(H) == 0
    finally:
        unit.close()
    files = sorted(tmp_path.glob("peec_*.npz"))
    times = [float(np.load(f)["t"]) for f in files]
    assert times == [0.0, 2.0, 4.0]  # at initialisation, then every 2 s of simulated time
    last = np.load(files[-1])
    assert last["loop_currents"].shape == (N,) and last["forces"].shape == (N, 3)


def test_a_restored_state_writes_snapshots_where_the_new_instance_does(peec_fmu_10x45, peec_parameters, tmp_path):
    """A resumed copy of a run: an instance with its own snapshot_dir restores another instance's state (which
    carries that one's snapshot_dir) and writes its next snapshots into its own folder, not the original's."""
    original, copy = tmp_path / "original", tmp_path / "copy"
    first = _peec(peec_fmu_10x45, dict(peec_parameters, snapshot_dir=str(original), snapshot_interval=2.0))
    try:
        assert [first.step(H), first.step(H)] == [0, 0]
        state = first.serialize()
    finally:
        first.close()
    second = _peec(peec_fmu_10x45, dict(peec_parameters, snapshot_dir=str(copy), snapshot_interval=2.0), "copy")
    try:
        second.deserialize(state)
        second.t = 2 * H  # the host's clock: the restored unit is at t = 2 s
        assert [second.step(H), second.step(H)] == [0, 0]
    finally:
        second.close()
    times = {
        folder.name: [float(np.load(f)["t"]) for f in sorted(folder.glob("peec_*.npz"))] for folder in (original, copy)
    }
    assert times["original"] == [0.0, 2.0]  # the first instance's own snapshots, nothing added after the restore
    assert times["copy"][-1] == 4.0 and 2.0 not in times["copy"]  # t = 4 s, written by the resumed instance
