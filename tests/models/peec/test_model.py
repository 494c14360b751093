"""PeecModel against the analytic strip references (docs/theory/peec.md §5, T4–T9) and its stepping contract."""

import numpy as np
import pytest
from peec_helpers import B_D, KC, RATE, A, mid_moment, run_to, strip_model, tape_grid

from rebcosim.models.common import ConvergenceError, ModelInputError, PowerLaw
from rebcosim.models.peec import (
    ConstantCriticalCurrent,
    FieldHistory,
    KimCriticalCurrent,
    PeecConfig,
    PeecModel,
    analytic,
)


# ---------------------------------------------------------------- analytic strip and rectangle references
def test_t4_virgin_moment_brandt_indenbom(saturated_strip):
    _, m_half = saturated_strip
    expected = analytic.bean_strip_moment(0.5 * B_D, KC, A)  # Kc a² tanh 0.5 = 0.3697 A·m (T4)
    # T4 allows 2 % (n = 25 vs Bean, nx = 20); at nx = 10 the Meissner-part discretisation error adds ~1.5 %
    # (T2: +3.5 % at nx = 10 for the fully screened state, this state is half screened), so 3.5 % here
    assert m_half == pytest.approx(expected, rel=0.035)


def test_t5_steady_ramp_current_profile(saturated_strip):
    model, _ = saturated_strip
    grid, bars = model.grid, model.system.bars
    j = grid.nl // 2
    ib = model.bar_currents()[j * (grid.nw + 1) : (j + 1) * (grid.nw + 1)]  # x-bars of the middle column
    y = bars.midpoint[j * (grid.nw + 1) : (j + 1) * (grid.nw + 1), 1]
    k = ib / bars.width[j * (grid.nw + 1) : (j + 1) * (grid.nw + 1)]  # K_x = ∂T/∂y > 0 at y > 0 (diamagnetic)
    for x, ref in ((0.4e-3, 0.8562), (0.8e-3, 0.8802), (1.2e-3, 0.8946), (1.6e-3, 0.9050)):  # T5 table
        i = int(np.argmin(np.abs(y - x)))
        assert abs(y[i] - x) < 1e-12
        assert k[i] / KC == pytest.approx(ref, rel=0.005)  # T5: 0.5 %
    assert mid_moment(model) == pytest.approx(analytic.powerlaw_strip_moment(A, RATE, KC, 1e-4, 25.0), rel=0.005)


def test_t8_rectangle_roof_moment(saturated_strip):
    model, _ = saturated_strip
    m_total = -model.magnetisation()[2]
    factor = analytic.powerlaw_strip_moment(A, RATE, KC, 1e-4, 25.0) / (KC * A * A)  # 0.8952 steady-ramp factor
    expected = factor * analytic.rectangle_roof_moment(KC, A, 22.5e-3)  # 3.13e-2 A·m² (T8)
    assert m_total == pytest.approx(expected, rel=0.01)  # T8: 1 %


def test_t6_rate_scaling_is_exact():
    t_top = 6.0 * B_D / RATE
    moments = []
    for rate_factor in (1.0, 10.0):
        field = FieldHistory.table([0.0, t_top / rate_factor], [0.0, 6.0 * B_D], angle=np.pi / 2)
        model = strip_model(field, nw=6, nl=12)
        run_to(model, t_top / rate_factor)
        moments.append(-model.magnetisation()[2])
    # V(I) homogeneous of degree n: the steady state scales as Ḃ^(1/n) on any mesh (T6: 10^(1/25) = 1.0965, 1e-3)
    assert moments[1] / moments[0] == pytest.approx(10 ** (1 / 25), rel=1e-3)


def test_t7_creep_exponent():
    t_top = 6.0 * B_D / RATE
    field = FieldHistory.table([0.0, t_top], [0.0, 6.0 * B_D], angle=np.pi / 2)
    # implicit Euler needs h ≪ t in the creep phase (the relaxation time grows like t): dt_max = 5 s ≤ 0.0025 t here
    model = strip_model(field, nw=6, nl=12, dt_max=5.0)
    run_to(model, t_top + 2000.0)
    m1 = -model.magnetisation()[2]
    run_to(model, t_top + 4000.0)
    m2 = -model.magnetisation()[2]
    slope = np.log(m2 / m1) / np.log(2.0)
    # m ∝ (1 + t/τ)^(−1/(n−1)), late times (Gurevich & Brandt 1994; T7: −0.04167, 2 %)
    assert slope == pytest.approx(analytic.creep_exponent(25.0), rel=0.02)


def test_t9_reversal_crossing(saturated_strip):
    top, _ = saturated_strip
    grid = top.grid
    t_top = top.t
    field = FieldHistory.table([0.0, t_top, 2 * t_top], [0.0, 6 * B_D, 0.0], angle=np.pi / 2)
    model = strip_model(field)
    model.set_state(top.get_state())
    m_sat = mid_moment(model)
    kc_eff = m_sat / A**2  # Bean equivalent Kc of the steady ramp (moment Kc a²)
    expected = analytic.bean_reversal_drop(kc_eff)  # ln 3 · B_d,eff (T9)
    samples = run_to(model, t_top + 1.6 * expected / RATE, macro=0.5, record=lambda m: (m.t, mid_moment(m)))
    t, m = np.array(samples).T
    i = int(np.argmax(m < 0))
    t_cross = t[i - 1] + (t[i] - t[i - 1]) * m[i - 1] / (m[i - 1] - m[i])
    assert grid.nw == 10
    assert (t_cross - t_top) * RATE == pytest.approx(expected, rel=0.05)  # T9: 5 %


@pytest.mark.slow
@pytest.mark.ci
def test_grid_convergence_of_saturated_moment():
    t_top = 6.0 * B_D / RATE
    field = FieldHistory.table([0.0, t_top], [0.0, 6.0 * B_D], angle=np.pi / 2)
    moments = {}
    for nw, nl in ((10, 45), (20, 90)):
        model = strip_model(field, nw=nw, nl=nl)
        run_to(model, t_top)
        moments[nw] = -model.magnetisation()[2]
    factor = analytic.powerlaw_strip_moment(A, RATE, KC, 1e-4, 25.0) / (KC * A * A)
    expected = factor * analytic.rectangle_roof_moment(KC, A, 22.5e-3)
    # the two grids agree to the 1 % of T8 and the finer one is the closer to the roof formula
    assert moments[10] == pytest.approx(moments[20], rel=0.01)
    assert abs(moments[20] - expected) <= abs(moments[10] - expected) + 1e-4 * expected
    assert moments[20] == pytest.approx(expected, rel=0.01)


# ---------------------------------------------------------------- identities (T12) and energy
def _tilted_model(self_field):
    field = FieldHistory.table([0.0, 100.0], [0.0, 1.0], angle=np.deg2rad(18))
    grid = tape_grid(6, 12)
    return PeecModel(
        grid, PeecConfig(field=field, critical_current=KimCriticalCurrent.preset("4.2K"), self_field=self_field)
    )


def test_t12_force_and_torque_identities():
    model = _tilted_model(self_field=True)
    theta = np.full(model.grid.n_cells, 0.05)
    model.step(0.0, 30.0, theta)
    applied = _tilted_model(self_field=False)
    applied.set_state(model.get_state())
    f_app = applied.cell_forces(theta)
    scale = np.abs(f_app).sum()
    assert np.abs(f_app.sum(axis=0)).max() < 1e-9 * scale  # ΣF = 0 in uniform field (T12, 1e-9)
    b = applied.config.field.b(applied.t) * np.array([0.0, np.cos(np.deg2rad(18)), np.sin(np.deg2rad(18))])
    tau_ref = np.cross(applied.magnetisation(theta), b)[0]
    assert applied.outputs(theta)["torque"] == pytest.approx(tau_ref, rel=1e-9)  # τ = m × B (T12, 1e-9)
    f_self = model.cell_forces(theta) - f_app
    # midpoint Biot–Savart: Σ self-forces ≤ 1e-3 Σ|F_self| (T12)
    assert np.abs(f_self.sum(axis=0)).max() <= 1e-3 * np.abs(f_self).sum()
    assert model.outputs(theta)["torque"] == pytest.approx(tau_ref, rel=1e-9)  # self-forces are in-plane: no torque


def test_energy_balance_and_cycle_loss():
    bm = 3 * B_D
    period = 4 * bm / RATE
    field = FieldHistory.table([0, period / 4, 3 * period / 4, 5 * period / 4], [0, bm, -bm, bm], angle=np.pi / 2)
    model = strip_model(field, nw=6, nl=12)
    record = lambda m: (m.t, field.b(m.t), -m.magnetisation()[2], m.outputs()["dissipated_energy"])
    run_to(model, period / 4)
    rows = np.array([record(model)] + run_to(model, 5 * period / 4, macro=1.0, record=record))
    out = model.outputs()
    # discrete energy identity of implicit Euler: source work = ½IᵀLI + dissipation + ½ΔIᵀLΔI (Newton tolerance)
    total = out["magnetic_energy"] + out["dissipated_energy"] + out["numerical_dissipation"]
    assert out["source_work"] == pytest.approx(total, rel=1e-6)
    t, b, m_dia, diss = rows.T
    work = np.trapezoid(m_dia, b)  # ∮ m_dia dB (diamagnetic m_dia = −m_z): equals the loss per cycle
    assert diss[-1] - diss[0] == pytest.approx(work, rel=0.01)  # T12: ∮P dt = −∮ m dB_a, 1 % (time steps)


# ---------------------------------------------------------------- seed case
def test_torque_turns_tape_toward_field():
    field = FieldHistory.table([0.0, 60.0], [0.0, 1.0], angle=np.deg2rad(18))
    for theta0, sign in ((0.0, 1.0), (0.5, -1.0)):  # below α: +x torque raises θ; above α: it lowers θ
        model = PeecModel(tape_grid(6, 12), PeecConfig(field=field))
        theta = np.full(model.grid.n_cells, theta0)
        model.step(0.0, 1e-3, theta)  # set θ while the field is ~0
        torques = run_to_theta(model, theta, 60.0, 5.0)
        assert np.all(sign * np.array(torques) > 0)


def run_to_theta(model, theta, t_end, macro):
    out = []
    while model.t < t_end - 1e-9:
        model.step(model.t, min(macro, t_end - model.t), theta)
        out.append(model.outputs(theta)["torque"])
    return out


@pytest.mark.slow
@pytest.mark.ci
def test_seed_torque_reverses_near_4p7_tesla():
    alpha = np.deg2rad(18)
    field = FieldHistory.seed_cycle(5.0, 1 / 60, alpha)
    model = PeecModel(tape_grid(), PeecConfig(field=field))
    theta = np.zeros(model.grid.n_cells)
    run_to_theta(model, theta, 300.0, 10.0)
    kc_eff = -model.magnetisation()[2] / (2 * A**2 * (22.5e-3 - A / 3)) / np.sin(alpha) * np.sin(alpha)
    torques = run_to_theta(model, theta, 400.0, 1.0)
    t = 300.0 + np.arange(1, len(torques) + 1)
    i = int(np.argmax(np.array(torques) < 0))
    t_cross = t[i - 1] + (t[i] - t[i - 1]) * torques[i - 1] / (torques[i - 1] - torques[i])
    b_cross = field.b(t_cross)
    # docs/theory/peec.md §7.4: torque reverses ln 3·B_d/sin α after the peak; B_d from the saturated moment at 5 T
    # (Bean-equivalent Kc of the rectangle, roof formula), so the power-law dynamic factor is included: 5 % (T9)
    expected_drop = analytic.bean_reversal_drop(kc_eff) / np.sin(alpha)
    assert 5.0 - b_cross == pytest.approx(expected_drop, rel=0.05)
    assert 4.6 < b_cross < 4.8  # docs/theory/peec.md §7.4: "at B ≈ 4.7 T"


# ---------------------------------------------------------------- stepping contract
def _meissner_model(**kw):
    # Kc so high that |K|/Kc ≪ 1: the power-law voltage (K/Kc)^25 vanishes and the currents are purely inductive
    field = FieldHistory.table([0.0, 10.0], [0.0, 0.01], angle=np.deg2rad(18))
    return PeecModel(
        tape_grid(4, 8), PeecConfig(field=field, critical_current=ConstantCriticalCurrent(1e9), self_field=False, **kw)
    )


def test_theta_jump_induces_flux_difference():
    model = _meissner_model()
    n = model.grid.n_cells
    model.step(0.0, 10.0, np.zeros(n))
    before = model.current
    theta = np.linspace(0.0, 0.2, n)
    model.step(10.0, 1.0, theta, hold="zoh")
    b, alpha = 0.01, np.deg2rad(18)
    dflux = model.system.areas * b * (np.sin(alpha - theta) - np.sin(alpha))
    expected = before - np.linalg.solve(model.system.inductance, dflux)  # L ΔI = −ΔΦ, lossless
    assert np.allclose(model.current, expected, rtol=1e-7, atol=1e-9 * np.abs(expected).max())


def test_interpolate_equals_zoh_on_matching_substeps():
    theta1 = np.linspace(0.0, 0.3, 32)
    field = FieldHistory.table([0.0, 20.0], [0.0, 0.5], angle=np.deg2rad(18))
    cfg = dict(field=field, critical_current=ConstantCriticalCurrent(2e5), self_field=False, dt_max=0.5, dt_min=0.5)
    a = PeecModel(tape_grid(4, 8), PeecConfig(**cfg, predictor=False))
    b = PeecModel(tape_grid(4, 8), PeecConfig(**cfg, predictor=False))
    a.step(0.0, 2.0, theta1, hold="interpolate")  # substeps of 0.5 s with θ linear in time
    for k in range(1, 5):
        b.step(b.t, 0.5, theta1 * k / 4, hold="zoh")
    assert np.allclose(a.current, b.current, rtol=1e-9, atol=1e-9 * np.abs(b.current).max())


def test_split_step_agrees_within_integrator_error():
    field = FieldHistory.table([0.0, 60.0], [0.0, 0.5], angle=np.deg2rad(18))
    theta = np.zeros(32)

    def run(steps, eta):
        model = PeecModel(tape_grid(4, 8), PeecConfig(field=field, current_change=eta))
        for t0, dt in steps:
            model.step(t0, dt, theta)
        return -model.magnetisation()[2]

    whole, split = run([(0.0, 40.0)], 0.05), run([(0.0, 17.0), (17.0, 23.0)], 0.05)
    error = abs(run([(0.0, 40.0)], 0.025) - whole)  # halving the step target estimates the integrator error
    assert abs(split - whole) <= 2 * error + 1e-12 * abs(whole)


def test_state_roundtrip_is_bit_identical():
    field = FieldHistory.seed_cycle(1.0, 1 / 60, np.deg2rad(18))
    model = PeecModel(tape_grid(4, 8), PeecConfig(field=field))
    theta = np.full(32, 0.01)
    model.step(0.0, 20.0, theta)
    saved = model.get_state()
    model.step(20.0, 7.0, theta * 2)
    first = model.get_state(), model.cell_forces(theta * 2)
    model.set_state(saved)
    model.step(20.0, 7.0, theta * 2)
    second = model.get_state(), model.cell_forces(theta * 2)
    assert all(np.array_equal(first[0][k], second[0][k]) for k in first[0])
    assert np.array_equal(first[1], second[1])
    saved["current"][:] = 123.0  # the saved dict is a copy: mutating it leaves the model alone
    assert not np.any(model.current == 123.0)


def test_convergence_error_leaves_state_unchanged():
    field = FieldHistory.table([0.0, 10.0], [0.0, 2.0], angle=np.deg2rad(18))
    model = PeecModel(tape_grid(4, 8), PeecConfig(field=field, max_newton=1, dt_min=1.0, dt_max=1.0))
    before = model.get_state()
    with pytest.raises(ConvergenceError) as info:
        model.step(0.0, 5.0, np.zeros(32))
    assert info.value.t == 0.0 and info.value.dt == 5.0
    after = model.get_state()
    assert all(np.array_equal(before[k], after[k]) for k in before)


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda m: m.step(0.0, 1.0, np.zeros(5)), r"theta must have shape \(32,\)"),
        (lambda m: m.step(0.0, 1.0, np.full(32, np.nan)), "non-finite"),
        (lambda m: m.step(3.0, 1.0, np.zeros(32)), "model is at t = 0.0"),
        (lambda m: m.step(0.0, -1.0, np.zeros(32)), "dt must be"),
        (lambda m: m.step(0.0, 1.0, np.zeros(32), hold="linear"), "hold must be"),
        (lambda m: m.set_state({"t": 0.0}), "missing key"),
    ],
)
def test_bad_step_input(call, match):
    model = PeecModel(tape_grid(4, 8), PeecConfig(field=FieldHistory.ramp(1.0, 10.0)))
    with pytest.raises(ModelInputError, match=match):
        call(model)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(dt_max=-1.0), "dt_max"),
        (dict(dt_min=5.0, dt_max=1.0), "dt_min"),
        (dict(current_change=2.0), "current_change"),
        (dict(critical_current=3.0), "callable"),
        (dict(power_law=(1e-4, 25)), "PowerLaw"),
        (dict(max_newton=0), "max_newton"),
    ],
)
def test_bad_config(kw, match):
    with pytest.raises(ModelInputError, match=match):
        PeecConfig(field=FieldHistory.ramp(1.0, 10.0), **kw)


def test_bad_critical_current_is_caught_at_construction():
    with pytest.raises(ModelInputError, match="finite Kc > 0"):
        PeecModel(tape_grid(4, 8), PeecConfig(field=FieldHistory.ramp(1.0, 10.0), critical_current=lambda p, n: 0 * p))


def test_power_law_is_honoured():
    field = FieldHistory.table([0.0, 60.0], [0.0, 0.5], angle=np.pi / 2)
    moments = []
    for n in (15.0, 40.0):
        model = strip_model(field, nw=4, nl=8, power_law=PowerLaw(ec=1e-4, n=n))
        run_to(model, 60.0)
        moments.append(mid_moment(model))
    # saturated steady ramp: m' ∝ (aḂ/Ec)^(1/n)·2n/(2n+1) — a larger n gives the larger moment (aḂ/Ec < 1)
    ratio = analytic.powerlaw_strip_moment(A, 0.5 / 60, KC, 1e-4, 40.0) / analytic.powerlaw_strip_moment(
        A, 0.5 / 60, KC, 1e-4, 15.0
    )
    assert moments[1] / moments[0] == pytest.approx(ratio, rel=0.01)  # ratio of two T5-type states, 4×8 mesh


def test_near_field_pcg_matches_dense_cholesky():
    field = FieldHistory.table([0.0, 30.0], [0.0, 0.3], angle=np.deg2rad(18))
    results = {}
    for solver in ("cholesky", "pcg"):
        model = PeecModel(tape_grid(6, 12), PeecConfig(field=field, linear_solver=solver, newton_tol=1e-10))
        report = model.step(0.0, 30.0, np.zeros(72))
        results[solver] = (model.current, report)
    (dense, _), (pcg, report) = results["cholesky"], results["pcg"]
    assert report.cg_iterations > 0 and report.factorisations == 0  # every direction came from near-field PCG
    # both solve the same Newton systems, CG to 1e-10 relative residual: agreement to Newton's tolerance
    assert np.allclose(pcg, dense, rtol=0, atol=1e-7 * np.abs(dense).max())
