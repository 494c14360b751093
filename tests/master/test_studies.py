"""Coupling-scheme studies (`rebcosim study`) verified on problems with an analytic answer.

References (docs/theory/coupling.md §2):
- two-mass oscillator, c_k/c = 10, d = 0.02: H*_J-ZOH = 4d/(3c_k), H*_GS-ZOH = 4d/c_k (§2.3); iterated with
  interpolation: the exact limit of the amplification matrix, ~90× the GS-ZOH one (table of §2.3);
- orders of accuracy (§2.7): ZOH schemes 1, GS with only S2 interpolating 1, Jacobi-FOH 2, iterated FOH 2;
- 1-DOF algebraic force (§2.4): det M = 1 + (k/c)(1 − cos ωH) for d = 0; H* ≈ 2d/k with damping.
"""

import math
from pathlib import Path

import numpy as np
import pytest

from rebcosim.master import studies
from rebcosim.master.oscillator_units import analytic
from rebcosim.master.recorder import read_results
from rebcosim.master.studies import (
    Study,
    StudyError,
    identify_amplification,
    parse_vary,
    read_table,
    run_study,
    trajectory_error,
)
from rebcosim.master.study_plots import ANALYTIC_GID, plot_stability_map

OSCILLATOR = str(Path(__file__).resolve().parents[2] / "scenarios" / "oscillator.toml")
STATE = ("s1.x", "s1.v", "s2.x", "s2.v")
CK, D = 10.0, 0.02  # scenarios/oscillator.toml

ALGEBRAIC = """
name = "algebraic"
connections = ["s2.F -> s1.F", "s1.x -> s2.theta"]
[experiment]
stop = 1.0
step = 0.01
[units.s1]
build = "oscillator.mass"
parameters = {{ m = 1.0, c = 1.0, d = {d}, x0 = 1.0 }}
[units.s2]
build = "oscillator.algebraic"
parameters = {{ k = {k} }}
[scheme]
kind = "gauss_seidel"
order = ["s1", "s2"]
"""


def algebraic_scenario(tmp_path, d, k):
    path = tmp_path / f"algebraic_d{d}_k{k}.toml"
    path.write_text(ALGEBRAIC.format(d=d, k=k))
    return str(path)


def groups(result):
    return {b["group"]: b for b in result.boundaries}


# ------------------------------------------------------------------------------------------------ parts


def test_parse_vary_errors_name_the_option():
    with pytest.raises(StudyError, match="expected key=v1,v2"):
        parse_vary("scheme.kind")
    with pytest.raises(StudyError, match="must give 2 value"):
        parse_vary("scheme.hold&scheme.iteration=zoh,interpolate&tolerance")
    with pytest.raises(StudyError, match="repeated"):
        parse_vary("experiment.step=0.1,0.1")
    with pytest.raises(StudyError, match="more than one axis"):
        studies.expand([parse_vary("scheme.kind=jacobi"), parse_vary("scheme.kind=gauss_seidel")])


def test_expand_is_the_cartesian_product_in_order():
    specs = studies.expand([parse_vary("scheme.kind=jacobi,gauss_seidel"), parse_vary("experiment.step=1,2,3")])
    assert [s.run for s in specs] == [f"r{i:03d}" for i in range(6)]
    assert specs[4].overrides == ("scheme.kind=gauss_seidel", "experiment.step=2")
    assert specs[4].group == "scheme.kind=gauss_seidel"  # the macro-step is not part of the scheme


def test_identify_amplification_through_a_partial_delayed_view():
    """z ∈ R⁴ observed through 3 outputs (like the coupling vector F, x₁, v₁): with one delay the reduced map
    has exactly the eigenvalues of M (exact DMD, Tu et al. 2014); tolerance: round-off of a 40-step fit."""
    M = analytic.amplification(0.004, "gs_zoh", ck=CK, d1=D, d2=D)
    C = np.array([[-CK, 0.0, CK, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
    z = np.array([1.0, 0.3, -0.5, 0.1])
    Y = []
    for _ in range(40):
        Y.append(C @ z)
        z = M @ z
    A = identify_amplification(np.array(Y), delays=1)
    assert A.shape == (4, 4)  # rank truncation keeps the 4 observable dimensions of the 6-D embedding
    assert np.allclose(np.sort_complex(np.linalg.eigvals(A)), np.sort_complex(np.linalg.eigvals(M)), atol=1e-10)


def test_trajectory_error_is_relative_per_output():
    t = np.linspace(0, 1, 11)
    ref = np.column_stack([np.sin(t), 100 * np.cos(t), np.zeros_like(t)])
    run = ref + np.array([1e-3, 1e-3, 5.0])  # third output has a zero reference: skipped
    assert trajectory_error(t, run, t, ref) == pytest.approx(1e-3 / np.sin(1.0), rel=1e-12)


# ------------------------------------------------------------------------------------------------ oscillator


@pytest.fixture(scope="module")
def zoh_map(tmp_path_factory):
    """Jacobi-ZOH and GS-ZOH over a coarse H grid with two bisection runs per boundary (serial)."""
    study = Study(
        scenario=OSCILLATOR,
        axes=(parse_vary("scheme.kind=jacobi,gauss_seidel"), parse_vary("experiment.step=0.002,0.003,0.006,0.01")),
        reference=("experiment.step=0.0005",),
        base=("experiment.stop=0.24",),  # 24 steps at the largest H: enough for the 8-D embedded fit
        state=STATE,
        refine=2,
    )
    return run_study(study, tmp_path_factory.mktemp("zoh_map"), workers=0, progress=False)


@pytest.mark.parametrize("kind, formula", [("jacobi", 4 * D / (3 * CK)), ("gauss_seidel", 4 * D / CK)])
def test_zoh_stability_limits(zoh_map, kind, formula):
    """The map's boundary matches 4d/(3c_k) (Jacobi) and 4d/c_k (GS) within 2 %
    (docs/theory/coupling.md §2.3: the closed form is a first-order small-ζ result, exact H* differs by < 0.01 %)."""
    b = groups(zoh_map)[f"scheme.kind={kind}"]
    assert b["H_stable"] < formula < b["H_unstable"]
    assert abs(b["H_star"] - formula) < 0.02 * formula
    assert abs(b["H_star_analytic"] - formula) < 0.02 * formula


def test_identified_rho_matches_amplification_matrix(zoh_map):
    """ρ̂ from the master's trajectories equals ρ(M(H)) of the exact linear map (docs/theory/coupling.md §1: identified
    to 8 digits); tolerance 1e-9, far above the fit's round-off and far below the |ρ − 1| that decides a verdict
    here."""
    runs = [r for r in zoh_map.rows if r["group"] != "reference"]
    assert len(runs) == 8 + 2 * 2
    for r in runs:
        assert abs(r["rho"] - r["rho_analytic"]) < 1e-9, r["label"]
        assert r["verdict"] == ("stable" if r["rho_analytic"] <= 1 else "unstable")


def test_default_state_is_the_delayed_coupling_vector(tmp_path):
    """Without --state the fit uses the coupling vector (F, x₁, v₁) with one delay: 3 of the 4 state
    dimensions per sample, observable through the delay; ρ̂ still equals ρ(M(H)) (measured |Δρ| ≤ 1.2e-11,
    1e-9 as above)."""
    study = Study(
        scenario=OSCILLATOR,
        axes=(parse_vary("scheme.kind=jacobi,gauss_seidel"), parse_vary("experiment.step=0.004,0.012")),
        reference=("experiment.step=0.002",),
        base=("experiment.stop=0.5",),
    )
    result = run_study(study, tmp_path, workers=0, progress=False, plots=False)
    for r in result.rows:
        assert abs(r["rho"] - r["rho_analytic"]) < 1e-9, r["label"]


def test_adaptive_steps_are_judged_by_the_divergence_checks(tmp_path):
    """With adaptive steps there is no fixed one-step map to identify (ρ̂ = NaN, no analytic ρ): the verdict
    comes from the divergence checks alone and says so."""
    study = Study(
        scenario=OSCILLATOR,
        axes=(parse_vary("experiment.step=0.004"),),
        reference=("experiment.step=0.001", "experiment.step_control.mode=fixed"),
        base=("experiment.stop=0.2", "experiment.step_control.mode=adaptive"),
        state=STATE,
    )
    (r,) = run_study(study, tmp_path, workers=0, progress=False, plots=False).rows[1:]
    assert r["verdict"] == "stable" and "not identified" in r["reason"]
    assert math.isnan(r["rho"]) and math.isnan(r["rho_analytic"])
    assert r["t_end"] == pytest.approx(0.2) and math.isfinite(r["error"])  # ran to the end, compared


def test_error_bound_marks_bounded_but_wrong_runs(tmp_path):
    """``accurate`` = stable and error ≤ error_bound. GS-ZOH is first order (docs/theory/coupling.md §2.7): against
    the H_ref = 0.002 reference the error goes as H − H_ref, a ratio (0.012 − 0.002)/(0.004 − 0.002) = 5 between the
    two runs (20 %: the O(H²) terms at these H; measured 5.09). A bound at the geometric mean of the two errors
    splits them."""
    common = dict(
        scenario=OSCILLATOR,
        axes=(parse_vary("scheme.kind=gauss_seidel"), parse_vary("experiment.step=0.004,0.012")),
        reference=("experiment.step=0.002",),
        base=("experiment.stop=0.5",),
        stability="bound",
    )
    free = run_study(Study(**common), tmp_path / "free", workers=0, progress=False, plots=False)
    small, large = (r for r in free.rows if r["group"] != "reference")
    assert small["verdict"] == large["verdict"] == "stable" and small["accurate"] and large["accurate"]
    assert large["error"] / small["error"] == pytest.approx(5, rel=0.2)
    bound = math.sqrt(small["error"] * large["error"])
    bounded = run_study(Study(**common, error_bound=bound), tmp_path / "bound", workers=0, progress=False, plots=False)
    assert [r["accurate"] for r in bounded.rows if r["group"] != "reference"] == [True, False]
    assert [r["accurate"] for r in read_table(tmp_path / "bound" / "results.csv")][1:] == [True, False]
    with pytest.raises(StudyError, match="error_bound"):
        Study(**common, error_bound=0.0)


def test_table_columns_and_csv_round_trip(zoh_map):
    rows = read_table(zoh_map.out_dir / "results.csv")
    assert [r["run"] for r in rows] == [r["run"] for r in zoh_map.rows]
    for written, kept in zip(rows, zoh_map.rows, strict=True):
        for column in studies.COLUMNS:
            a, b = written[column], kept[column]
            assert (a == b) or (isinstance(b, float) and math.isnan(b) and math.isnan(a)), column
    jacobi = [r for r in rows if r["group"] == "scheme.kind=jacobi"]
    assert all(r["iterations_mean"] == 1.0 for r in jacobi)  # no iteration: one evaluation per step
    assert all(r["max_residual"] > 0 for r in jacobi)  # the held force lags: a non-zero coupling defect
    assert all(math.isfinite(r["energy_residual"]) for r in jacobi)  # the scenario's power bond


def test_stability_map_overlays_the_analytic_boundary(zoh_map):
    fig = plot_stability_map(zoh_map.rows, zoh_map.boundaries)
    bars = [line for line in fig.axes[0].lines if line.get_gid() == ANALYTIC_GID]
    expected = sorted(b["H_star_analytic"] for b in zoh_map.boundaries)
    assert sorted(line.get_xdata()[0] for line in bars) == pytest.approx(expected, rel=1e-12)
    for name in ("error_vs_step", "stability_map", "spectral_radius", "iterations"):
        assert (zoh_map.out_dir / "plots" / f"{name}.png").stat().st_size > 1000


def test_iterated_interpolation_limit_is_far_larger(tmp_path):
    """Converged iteration with FOH interpolation (IQN-ILS): boundary at the exact limit of its amplification
    matrix within 2 %, and ≥ 50× the GS-ZOH limit 4d/c_k
    (docs/theory/coupling.md §2.3 table: 0.734 vs 0.008 at c_k/c = 10)."""
    exact = analytic.stability_limit("iter_foh", ck=CK, d1=D, d2=D)
    study = Study(
        scenario=OSCILLATOR,
        axes=(parse_vary("experiment.step=0.5,0.9"),),
        reference=("experiment.step=0.1",),
        base=(
            "experiment.stop=18",
            "scheme.hold=interpolate",
            "scheme.iteration=tolerance",
            "scheme.max_iterations=30",
            "scheme.acceleration.kind=iqn_ils",
        ),
        state=STATE,
        refine=3,
    )
    result = run_study(study, tmp_path, workers=0, progress=False, plots=False)
    (b,) = result.boundaries
    assert b["H_star_analytic"] == pytest.approx(exact, rel=1e-6)
    assert abs(b["H_star"] - exact) < 0.02 * exact
    assert b["H_star"] > 50 * 4 * D / CK
    iterated = [r for r in result.rows if r["group"] != "reference"]
    assert all(r["iterations_mean"] <= 5 + 1e-12 for r in iterated)  # IQN-ILS: ≤ m + 2 for m = 3 (coupling.md §2.5)


def _extrapolation_rho(H, ramp_from_last_set):
    """ρ of Jacobi with first-order extrapolation on the oscillator, both units ramping (``input_hold``).

    The coupling values are u = C z = (F, x₁, v₁), and each unit ramps to the extrapolated end value
    ũₙ₊₁ = 2uₙ − uₙ₋₁:
    - ramp_from_last_set=True starts the ramp at the value set last step, ũₙ (master/holds.py). The state is
      (z, uₙ₋₁, ũₙ), 10-D;
    - False starts it at uₙ (the J-FOH of docs/theory/coupling.md §2.3). The state is (z, uₙ₋₁), 7-D.
    """
    A1 = np.array([[0.0, 1.0], [-1.0, -D]])
    B1 = np.array([[0.0], [1.0]])
    A2 = np.array([[0.0, 1.0], [-(1.0 + CK), -D]])
    B2 = np.array([[0.0, 0.0], [CK, 0.0]])
    C = np.vstack([[-CK, 0.0, CK, 0.0], np.eye(4)[:2]])
    P1, G1, R1 = analytic.discretize(A1, B1, H)
    P2, G2, R2 = analytic.discretize(A2, B2, H)
    Phi, G, R = np.zeros((4, 4)), np.zeros((4, 3)), np.zeros((4, 3))
    Phi[:2, :2], Phi[2:, 2:] = P1, P2
    G[:2, :1], G[2:, 1:], R[:2, :1], R[2:, 1:] = G1, G2, R1, R2
    if not ramp_from_last_set:  # z⁺ = Φz + G uₙ + R (uₙ − uₙ₋₁)
        M = np.zeros((7, 7))
        M[:4, :4], M[:4, 4:], M[4:, :4] = Phi + (G + R) @ C, -R, C
        return analytic.spectral_radius(M)
    M = np.zeros((10, 10))  # z⁺ = Φz + G ũₙ + R (ũₙ₊₁ − ũₙ)
    M[:4, :4], M[:4, 4:7], M[:4, 7:] = Phi + 2 * R @ C, -R, G - R
    M[4:7, :4] = C
    M[7:, :4], M[7:, 4:7] = 2 * C, -np.eye(3)
    return analytic.spectral_radius(M)


def test_master_extrapolation_ramps_from_its_last_prediction(tmp_path):
    """The master's Jacobi-extrapolate scheme, with both units ramping, follows the map that starts each ramp at
    the previous prediction ũₙ: ρ̂ agrees with it to 1e-9 (measured ≤ 4e-12). The J-FOH map of
    docs/theory/coupling.md §2.3 ramps from uₙ and gives other ρ: at H = 0.045 s it is stable (0.99976), while the
    master's scheme is unstable (1.00021). That is why the study finds H* = 0.0397 s, not that table's 0.0573 s
    (docs/coupling-stability.md §1).
    State with two delays: the scheme carries z and two past coupling vectors."""
    study = Study(
        scenario=OSCILLATOR,
        axes=(parse_vary("experiment.step=0.03,0.045"),),
        reference=("experiment.step=0.005",),
        base=("experiment.stop=1.8", "scheme.kind=jacobi", "scheme.hold=extrapolate"),
        state=STATE,
        delays=2,
    )
    result = run_study(study, tmp_path, workers=0, progress=False, plots=False)
    for r in result.rows[1:]:
        assert abs(r["rho"] - _extrapolation_rho(r["H"], True)) < 1e-9
    H = 0.045
    assert _extrapolation_rho(H, False) < 1 < _extrapolation_rho(H, True)
    assert result.rows[2]["verdict"] == "unstable"


# ------------------------------------------------------------------------------------------------ 1-DOF


def test_algebraic_det_without_damping(tmp_path):
    """d = 0: det M̂ = 1 + (k/c)(1 − cos ωH), ω = √(c/m) (docs/theory/coupling.md §2.4) to 1e-10 (fit round-off on exact
    data); every H unstable."""
    k = 10.0
    study = Study(
        scenario=algebraic_scenario(tmp_path, 0.0, k),
        axes=(parse_vary("experiment.step=0.1,0.2,0.3"),),
        reference=("experiment.step=0.05",),
        base=("experiment.stop=4",),
        state=("s1.x", "s1.v"),
    )
    result = run_study(study, tmp_path / "out", workers=0, progress=False, plots=False)
    runs = [r for r in result.rows if r["group"] != "reference"]
    assert len(runs) == 3
    for r in runs:
        assert abs(r["det"] - (1 + k * (1 - math.cos(r["H"])))) < 1e-10
        assert r["verdict"] == "unstable"


def test_algebraic_limit_with_damping(tmp_path):
    """d = 0.1, k/c = 10: the boundary at 2d/k within 2 % (docs/theory/coupling.md §2.4: within 1 % for k/c from 1
    to 100)."""
    d, k = 0.1, 10.0
    study = Study(
        scenario=algebraic_scenario(tmp_path, d, k),
        axes=(parse_vary("experiment.step=0.01,0.016,0.025"),),
        reference=("experiment.step=0.005",),
        base=("experiment.stop=0.75",),
        state=("s1.x", "s1.v"),
        refine=2,
    )
    result = run_study(study, tmp_path / "out", workers=0, progress=False, plots=False)
    (b,) = result.boundaries
    assert abs(b["H_star"] - 2 * d / k) < 0.02 * 2 * d / k
    assert abs(b["H_star_analytic"] - 2 * d / k) < 0.01 * 2 * d / k


# ------------------------------------------------------------------------------------------------ failures


def test_divergence_stops_the_run_at_the_step_it_happens(tmp_path):
    """d = 0, H = 0.5: the state grows by ρ per step; with a bound of 1e3 × its scale the run stops at the
    first step beyond it, marked unstable with that step (ρ from the analytic amplification matrix)."""
    study = Study(
        scenario=algebraic_scenario(tmp_path, 0.0, 10.0),
        axes=(parse_vary("experiment.step=0.5"),),
        reference=("experiment.step=0.05", "experiment.stop=1"),
        base=("experiment.stop=100",),
        state=("s1.x", "s1.v"),
        divergence_factor=1e3,
        stability="bound",
        record_dir=str(tmp_path / "runs"),
    )
    result = run_study(study, tmp_path / "out", workers=0, progress=False, plots=False)
    r = result.rows[1]
    assert r["verdict"] == "unstable" and "‖state‖∞" in r["reason"]
    assert r["steps"] == r["fail_step"] and r["fail_time"] == pytest.approx(0.5 * r["fail_step"])
    rho = analytic.spectral_radius(analytic.algebraic_amplification(0.5, d=0.0, k=10.0))
    expected = math.log(1e3) / math.log(rho)  # steps for a growth of 1e3 (± the modes' phase)
    assert abs(r["fail_step"] - expected) < 4
    recorded = read_results(tmp_path / "runs" / "r000" / "results.h5")  # kept up to the step that diverged
    assert len(recorded["time"]) == r["fail_step"] + 1 and recorded["time"][-1] == pytest.approx(r["fail_time"])
    last = max(abs(recorded["outputs"]["s1.x"][-1]), abs(recorded["outputs"]["s1.v"][-1]))
    assert f"‖state‖∞ = {last:.3g} >" in r["reason"]  # the recorded last step is the one that crossed the bound


def test_discard_at_minimum_step_is_unstable_and_others_survive(tmp_path):
    """fmi2Discard with no room to cut (fixed step, H_min = H) marks the run unstable at the discarded step;
    an invalid point is kept as 'invalid'; a crashing task as 'failed'; the other rows are kept."""
    study = Study(
        scenario=OSCILLATOR,
        axes=(
            parse_vary(
                "units.s1.parameters.discard_start&units.s1.parameters.discard_stop&scheme.kind="
                "0.0&0.0&gauss_seidel,0.0505&0.2&gauss_seidel,0.0&0.0&bogus"
            ),
        ),
        reference=("experiment.step=0.0025",),
        base=("experiment.stop=0.1", "experiment.step=0.005", "units.s1.parameters.discard_max_step=1e-9"),
        state=STATE,
    )
    result = run_study(study, tmp_path / "out", workers=0, progress=False, plots=False)
    ok, discarded, invalid = result.rows[1:]
    assert ok["verdict"] == "stable" and ok["steps"] == 20
    assert discarded["verdict"] == "unstable" and "H_min" in discarded["reason"]
    assert discarded["fail_step"] == 11 and discarded["fail_time"] == pytest.approx(0.05)  # step [0.05, 0.055]
    assert invalid["verdict"] == "invalid" and "bogus" in invalid["reason"]


def test_crashing_task_is_kept_as_failed(tmp_path, monkeypatch):
    real = studies.execute_run

    def flaky(study, spec, reference=None):
        if spec.run == "r001":
            raise RuntimeError("worker lost")
        return real(study, spec, reference)

    monkeypatch.setattr(studies.run, "execute_run", flaky)  # what run_study calls
    study = Study(
        scenario=OSCILLATOR,
        axes=(parse_vary("experiment.step=0.002,0.004"),),  # GS-ZOH, stable below 4d/c_k = 0.008
        reference=("experiment.step=0.001",),
        base=("experiment.stop=0.1",),
        state=STATE,
    )
    result = run_study(study, tmp_path, workers=0, progress=False, plots=False)
    assert [r["verdict"] for r in result.rows] == ["stable", "stable", "failed"]
    assert "worker lost" in result.rows[2]["reason"]
    assert len(read_table(tmp_path / "results.csv")) == 3


def test_failing_reference_is_a_study_error(tmp_path):
    study = Study(scenario=OSCILLATOR, axes=(parse_vary("experiment.step=0.01"),), reference=("scheme.kind=bogus",))
    with pytest.raises(StudyError, match="reference run"):
        run_study(study, tmp_path, workers=0, progress=False, plots=False)


def test_cli_runs_a_study_and_reports_usage_errors(tmp_path, capsys):
    argv = [OSCILLATOR, "--vary", "experiment.step=0.002,0.004", "--reference", "experiment.step=0.001"]
    argv += ["--set", "experiment.stop=0.1", "--state", ",".join(STATE), "--workers", "0", "--out", str(tmp_path)]
    argv += ["--no-plots"]  # the plots are checked on the stability map above
    from rebcosim.master.cli import main as rebcosim

    assert rebcosim(["study", *argv]) == 0
    assert "3 runs: 3 stable" in capsys.readouterr().out
    assert len(read_table(tmp_path / "results.csv")) == 3 and (tmp_path / "orders.csv").is_file()
    assert studies.main([*argv[:2], "experiment.step", *argv[3:]]) == 2
    assert "--vary 'experiment.step'" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------------ orders

SCHEMES = (
    "scheme.kind&scheme.hold&scheme.iteration&scheme.acceleration.kind&scheme.max_iterations="
    "jacobi&zoh&none&none&1,gauss_seidel&zoh&none&none&1,gauss_seidel&interpolate&none&none&1,"
    "jacobi&extrapolate&none&none&1,gauss_seidel&interpolate&tolerance&iqn_ils&30"
)


def test_observed_orders_of_accuracy(tmp_path):
    """Orders of docs/theory/coupling.md §2.7 (Arnold, Clauß & Schierz 2013: O(H^{p+1}) for extrapolation of
    degree p): ZOH 1, GS with only S2 interpolating 1, Jacobi-FOH 2, iterated FOH 2; ±0.1 on the fitted
    log–log slope (1.02–1.06 measured for ZOH there). c_k/c = 1, d = 0.1 so all three H are stable
    (H*_J-ZOH = 0.134 s); reference: iterated FOH at H/8 (its O(H²) error is 1.6 % of the finest run's)."""
    study = Study(
        scenario=OSCILLATOR,
        axes=(parse_vary(SCHEMES), parse_vary("experiment.step=0.01,0.02,0.04")),
        reference=(
            "experiment.step=0.00125",
            "scheme.hold=interpolate",
            "scheme.iteration=tolerance",
            "scheme.max_iterations=30",
            "scheme.acceleration.kind=iqn_ils",
        ),
        base=(
            "experiment.stop=1.6",
            "units.s2.parameters.ck=1.0",
            "units.s1.parameters.d=0.1",
            "units.s2.parameters.d=0.1",
        ),
        state=STATE,
    )
    result = run_study(study, tmp_path, workers=0, progress=False, plots=False)
    orders = {o["group"]: o["order"] for o in result.orders}
    assert len(orders) == 5 and all(o["runs"] == 3 for o in result.orders)
    for group, order in orders.items():
        kind, hold, iteration = (v.split("=")[1] for v in group.split(", ")[:3])
        expected = 2 if hold == "extrapolate" or iteration == "tolerance" else 1
        assert abs(order - expected) < 0.1, (group, order)


# ------------------------------------------------------------------------------------------------ dask


@pytest.mark.slow
@pytest.mark.ci
def test_local_cluster_gives_the_serial_table(tmp_path):
    """A two-worker LocalCluster (processes) gives the same table as the serial run: every column but the
    wall time equal bit for bit (the runs are deterministic; floats are written with repr)."""
    study = Study(
        scenario=OSCILLATOR,
        axes=(parse_vary("scheme.kind=jacobi,gauss_seidel"), parse_vary("experiment.step=0.002,0.004,0.01")),
        reference=("experiment.step=0.001",),
        base=("experiment.stop=0.2",),
        state=STATE,
        refine=1,
    )
    serial = run_study(study, tmp_path / "serial", workers=0, progress=False, plots=False)
    parallel = run_study(study, tmp_path / "dask", workers=2, progress=False, plots=False)
    a, b = (read_table(r.out_dir / "results.csv") for r in (serial, parallel))
    assert len(a) == len(b) == 1 + 6 + 2  # reference, grid, one bisection run per bracketed scheme
    for ra, rb in zip(a, b, strict=True):
        ra.pop("wall"), rb.pop("wall")
        assert ra == rb or all((ra[k] == rb[k]) or (ra[k] != ra[k] and rb[k] != rb[k]) for k in ra), ra["run"]


def test_cases_run_with_their_own_overrides_and_references(tmp_path):
    """Each case of a --cases file is run at every point of the axes with its own overrides (ρ̂ equals ρ(M(H)) of
    its own c_k, to 1e-9 as above), and a case with ``reference = true`` is measured against a reference run of
    that case: its error equals, bit for bit, that of a plain study of the scenario with the case's overrides."""
    cases = tmp_path / "cases.toml"
    cases.write_text(
        '[cases.stiff]\nset = { "units.s2.parameters.ck" = 10.0 }\nreference = true\n\n'
        '[cases.soft]\nset = { "units.s2.parameters.ck" = 5.0, "experiment.stop" = "0.3 s" }\n'
    )
    common = dict(scenario=OSCILLATOR, state=STATE, base=("scheme.kind=gauss_seidel", "experiment.stop=0.24"))
    study = Study(
        axes=(parse_vary("experiment.step=0.002,0.006"),),
        reference=("experiment.step=0.0005",),
        cases=studies.load_cases(cases),
        **common,
    )
    rows = {r["run"]: r for r in run_study(study, tmp_path / "cases", workers=0, progress=False, plots=False).rows}
    assert sorted(rows) == ["r000", "r001", "r002", "r003", "ref-stiff"]
    assert [rows[r]["case"] for r in ("r000", "r001", "r002", "r003")] == ["stiff", "stiff", "soft", "soft"]
    for run, ck in (("r000", 10.0), ("r001", 10.0), ("r002", 5.0), ("r003", 5.0)):
        H = rows[run]["H"]
        assert (
            abs(rows[run]["rho"] - max(abs(np.linalg.eigvals(analytic.amplification(H, "gs_zoh", ck=ck, d1=D, d2=D)))))
            < 1e-9
        )
    assert rows["r003"]["t_end"] == pytest.approx(0.3)  # the case's own stop time
    assert math.isnan(rows["r002"]["error"]) and not rows["r002"]["accurate"]  # no reference for this case
    plain = Study(axes=(parse_vary("experiment.step=0.002,0.006"),), reference=("experiment.step=0.0005",), **common)
    expected = {r["run"]: r for r in run_study(plain, tmp_path / "plain", workers=0, progress=False, plots=False).rows}
    for run in ("r000", "r001"):
        assert rows[run]["error"] == expected[run]["error"] > 0
        assert rows[run]["error_abs"] == expected[run]["error_abs"] > 0


def test_cases_file_errors_name_the_file_and_case(tmp_path):
    bad = tmp_path / "bad.toml"
    for text, message in (
        ("[cases.a]\nset = 3\n", "'set' must be a table"),
        ("[cases.a]\nsett = {}\n", "case 'a': a case holds 'set'"),
        ("[cases.a]\nreference = 'yes'\n", "'reference' must be true or false"),
        ("[other]\nx = 1\n", "expected \\[cases.<name>\\] tables only"),
        ("[cases.a\n", "cannot read it"),
    ):
        bad.write_text(text)
        with pytest.raises(StudyError, match=message):
            studies.load_cases(bad)
    assert studies.load_cases(_write(tmp_path / "ok.toml", '[cases.a]\nset = { "scheme.kind" = "jacobi" }\n'))[0] == (
        studies.Case("a", ('scheme.kind="jacobi"',), False)
    )


def _write(path, text):
    path.write_text(text)
    return path


def test_a_case_whose_reference_fails_keeps_the_other_cases(tmp_path):
    """With --cases, a reference that does not run (here: its overrides make an invalid scenario) costs only its own
    case's error column; the study and the other cases go on."""
    cases = _write(
        tmp_path / "cases.toml",
        '[cases.good]\nset = { "units.s2.parameters.ck" = 10.0 }\nreference = true\n\n'
        '[cases.bad]\nset = { "units.s2.parameters.ck" = 10.0, "experiment.step_control.H_min" = 1.0 }\n'
        "reference = true\n",
    )
    study = Study(
        scenario=OSCILLATOR,
        axes=(parse_vary("experiment.step=0.002"),),
        reference=("experiment.step=0.0005",),  # H_min = 1 s > H: the bad case's reference is invalid
        base=("scheme.kind=gauss_seidel", "experiment.stop=0.05"),
        cases=studies.load_cases(cases),
    )
    rows = {r["run"]: r for r in run_study(study, tmp_path / "out", workers=0, progress=False, plots=False).rows}
    assert rows["ref-bad"]["verdict"] == "invalid" and rows["ref-good"]["verdict"] == "stable"
    assert math.isnan(rows["r001"]["error"]) and rows["r001"]["case"] == "bad"
    assert rows["r000"]["error"] > 0 and rows["r000"]["case"] == "good"
