"""``rebcosim report DIR`` (master/report.py, fmus/tape_report.py) on a short oscillator run (fast) and on the
coupled tape run (slow: the figures of the REBCO case)."""

import numpy as np
import pytest

from rebcosim.fmus import tape_report
from rebcosim.master.cli import main
from rebcosim.master.recorder import read_results
from rebcosim.master.scenario import SCENARIO_DIR


@pytest.fixture(scope="module")
def oscillator_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("osc")
    assert (
        main(
            ["run", str(SCENARIO_DIR / "oscillator.toml"), "--set", "experiment.stop=0.2", "--out", str(out), "--quiet"]
        )
        == 0
    )
    return out


def test_report_of_a_generic_run_lists_every_figure(oscillator_run):
    assert main(["report", str(oscillator_run)]) == 0
    page = (oscillator_run / "report" / "report.md").read_text()
    for name in ("timeseries_s1.png", "timeseries_s2.png", "iterations.png", "energy_residual.png"):
        assert (oscillator_run / "report" / name).stat().st_size > 1000
        assert f"({name})" in page
    assert "200 accepted macro-steps" in page  # 0.2 s / 1 ms (scenarios/oscillator.toml step)


def test_tape_figures_skip_a_run_that_is_not_a_tape(oscillator_run, tmp_path):
    assert tape_report.tape_units(read_results(oscillator_run / "results.h5")) is None
    assert tape_report.figures(read_results(oscillator_run / "results.h5"), tmp_path) == []


def test_report_of_a_missing_run_is_one_error(tmp_path, capsys):
    assert main(["report", str(tmp_path / "nothing")]) == 1
    assert "no results.h5" in capsys.readouterr().err


def test_energy_balance_of_a_consistent_record_is_zero():
    # W = U + D exactly (made-up but consistent energies [J]): the mismatch is 0; a 1 % surplus of W reads 1 %
    t = np.linspace(0.0, 1.0, 5)
    u, d = 1e-4 * t, 2e-5 * t**2
    outputs = {f"peec.{k}": np.zeros(5) for k in ("B", "torque")}
    outputs.update({f"peec.{k}": np.zeros((5, 6)) for k in ("I", "Fx", "Fy", "Fz")})
    outputs.update({f"sph.{k}": np.zeros((5, 6)) for k in ("theta", "ux", "uy", "uz")})
    outputs.update({"sph.strain_energy": u, "sph.plastic_dissipation": d, "sph.external_work": u + d})
    results = {"time": t, "outputs": outputs, "scenario": {}}
    np.testing.assert_allclose(tape_report.energy_balance(results)["mismatch"], 0.0, atol=1e-15)
    outputs["sph.external_work"] = 1.01 * (u + d)
    assert tape_report.energy_balance(results)["mismatch"][-1] == pytest.approx(0.01 / 1.01, rel=1e-12)


# ------------------------------------------------------------------------------------------ shell snapshots


def _edge_forces(grid, line_load):
    """Opposite out-of-plane line loads [N/m] on the two edge rows of cells (the seed's K × B∥ pattern)."""
    i, _ = grid.cell_ij(np.arange(grid.n_cells))
    f = np.zeros((grid.n_cells, 3))
    f[i == 0, 2] = -line_load * grid.hx
    f[i == grid.nw - 1, 2] = line_load * grid.hx
    return f


@pytest.fixture(scope="module")
def small_tape():
    """A 9 × 2 mm tape (36 × 8 particles, clips of 2 mm) twisted past a low yield stress (60 MPa: 30 N/m edge
    loads give σ_vM ≈ 100 MPa elastically, so the sections next to the clips yield)."""
    from rebcosim.models.common import CouplingGrid, TapeGeometry, TapeMaterial
    from rebcosim.models.sph.shell.model import ShellConfig, ShellModel

    grid = CouplingGrid(nw=4, nl=9, length=9e-3, width=2e-3)
    geometry = TapeGeometry(length=9e-3, width=2e-3, thickness=50e-6, clip_length=2e-3)
    model = ShellModel(grid, geometry, TapeMaterial(yield_stress=60e6), ShellConfig(dx=0.25e-3))
    model.step(0.0, 1.0, _edge_forces(grid, 30.0))
    return model


def test_surface_map_reads_back_the_shell_snapshot(small_tape, tmp_path):
    m = small_tape
    vtu = m.write_snapshot(tmp_path, 1.0)
    series = tape_report.read_series(tmp_path / "shell.pvd")
    assert series == [(1.0, vtu)]
    smap = tape_report.read_surface_map(vtu, 1.0)
    nx, ny = m.shape
    # the lattice is recovered from the file alone: columns and rows at the particles' reference coordinates
    # (reference = (bottom + top)/2 − displacement: float64 round-off on 1e-2 m, hence 1e-15 m)
    assert smap.von_mises_top.shape == (nx, ny) == (36, 8)
    np.testing.assert_allclose(smap.x, m.X[::ny, 0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(smap.y, m.X[:ny, 1], rtol=0, atol=1e-15)
    # the surface fields are those of the surface points ξ = ±1 (written as float64: equal bit for bit)
    vm, ep = m.von_mises(), m.plastic_strain()
    np.testing.assert_array_equal(smap.von_mises_top, vm[:, -1].reshape(nx, ny))
    np.testing.assert_array_equal(smap.von_mises_bottom, vm[:, 0].reshape(nx, ny))
    np.testing.assert_array_equal(smap.plastic_top, ep[:, -1].reshape(nx, ny))
    np.testing.assert_array_equal(smap.plastic_bottom, ep[:, 0].reshape(nx, ny))
    # the surfaces lie half the thickness either side of the mid-surface along the directors
    gap = np.linalg.norm(smap.top - smap.bottom, axis=2)
    np.testing.assert_allclose(gap, 50e-6, rtol=1e-3)  # |d| = 1 to the solver's tolerance (test_shell.py)
    # the physics of the map: the clamped sections yield first; all plastic columns lie within 2 mm of a clip end
    plastic = np.any((smap.plastic_top > 0) | (smap.plastic_bottom > 0), axis=1)
    assert plastic.any()
    distance = np.minimum(np.abs(smap.x - 2e-3), np.abs(smap.x - 7e-3))
    assert distance[plastic].max() < tape_report.NEAR_CLIP
    # columns within 2 mm of the clip ends: x ∈ (2, 4) ∪ (5, 7) mm, 8 columns of 0.25 mm each side
    assert np.sum(smap.near_clips(2e-3, 9e-3)) == 16


def test_surface_map_rejects_other_files(tmp_path):
    import meshio

    path = tmp_path / "points.vtu"
    meshio.Mesh(np.zeros((4, 3)), [("vertex", np.arange(4)[:, None])], point_data={"p": np.zeros(4)}).write(path)
    with pytest.raises(ValueError, match="not a shell snapshot"):
        tape_report.read_surface_map(path)
    (tmp_path / "bad.pvd").write_text("<VTKFile type='UnstructuredGrid'/>")
    with pytest.raises(ValueError, match="not a ParaView .pvd collection"):
        tape_report.read_series(tmp_path / "bad.pvd")


def test_a_rolled_back_or_resumed_shell_continues_its_series(small_tape, tmp_path):
    # the series is part of the shell's state: a step repeated after rollback rewrites its own entry, and a fresh
    # model restored from serialised bytes (a resumed run) continues the series instead of starting it again
    from rebcosim.fmus.ports import state_from_bytes, state_to_bytes
    from rebcosim.models.sph.shell.model import ShellModel

    m = small_tape
    saved_series = list(m._snapshots)
    try:
        m._snapshots = []
        m.write_snapshot(tmp_path, 1.0)
        state = m.get_state()
        m.write_snapshot(tmp_path, 2.0)
        m.set_state(state)  # rollback of the step that wrote t = 2
        m.write_snapshot(tmp_path, 2.0)
        assert [t for t, _ in tape_report.read_series(tmp_path / "shell.pvd")] == [1.0, 2.0]
        fresh = ShellModel(m.grid, m.geometry, m.material, m.config)
        fresh.set_state(state_from_bytes(state_to_bytes(state)))
        fresh.write_snapshot(tmp_path, 2.0)
        fresh.write_snapshot(tmp_path, 3.0)
        series = tape_report.read_series(tmp_path / "shell.pvd")
        assert [t for t, _ in series] == [1.0, 2.0, 3.0]
        assert [p.name for _, p in series] == ["shell_00000.vtu", "shell_00001.vtu", "shell_00002.vtu"]
    finally:
        m._snapshots = saved_series


def _tape_results(time, nw=10, nl=45, snapshot_dir=None):
    """A made-up record of a coupled tape run (zeros, the field a triangle to 1 T), for the figure plumbing."""
    n = len(time)
    outputs = {f"peec.{k}": np.zeros(n) for k in ("torque", "mx", "my", "mz")}
    outputs["peec.B"] = 1.0 - np.abs(2 * time / time[-1] - 1.0)
    outputs.update({f"peec.{k}": np.zeros((n, nw * nl)) for k in ("I", "Fx", "Fy", "Fz")})
    outputs.update({f"sph.{k}": np.zeros((n, nw * nl)) for k in ("theta", "ux", "uy", "uz")})
    outputs.update({f"sph.{k}": np.zeros(n) for k in ("strain_energy", "plastic_dissipation", "max_plastic_strain")})
    units = {"peec": {"grid": f"{nw}x{nl}", "parameters": {}}, "sph": {"grid": f"{nw}x{nl}", "parameters": {}}}
    return {
        "time": time,
        "outputs": outputs,
        "scenario": {"units": units},
        "snapshot_dirs": {"sph": snapshot_dir} if snapshot_dir else {},
    }


def test_von_mises_figure_says_when_there_are_no_snapshots(tmp_path):
    title, name, caption = tape_report.von_mises_figure(_tape_results(np.linspace(0, 120, 5)), tmp_path, "peec", "sph")
    assert name is None and "no shell snapshots" in caption and "output.snapshots" in caption


def test_von_mises_figure_from_snapshots(small_tape, tmp_path):
    m = small_tape
    saved_series = list(m._snapshots)
    try:
        m._snapshots = []
        for t in (0.0, 1.0, 2.0):
            m.write_snapshot(tmp_path / "snap", t)
    finally:
        m._snapshots = saved_series
    results = _tape_results(np.linspace(0.0, 2.0, 3), nw=4, nl=9, snapshot_dir=tmp_path / "snap")
    results["scenario"]["units"]["sph"]["parameters"] = {"length": 9e-3, "clip_length": 2e-3, "yield_stress": 60e6}
    # the field peaks at t = 1 s: the figure shows that snapshot and the last one
    assert [t for t, _ in tape_report.chosen_snapshots(results, "peec", tape_report.shell_series(results, "sph"))] == [
        1.0,
        2.0,
    ]
    title, name, caption = tape_report.von_mises_figure(results, tmp_path, "peec", "sph")
    assert name == "von_mises_surfaces.png" and (tmp_path / name).stat().st_size > 10_000


def test_stress_near_the_clips_takes_the_cells_next_to_the_clip_ends(tmp_path):
    # per-cell σ_vM = the cell's centroid x [m → Pa]: the largest within 2 mm of the clip ends (x ∈ (10, 12) ∪
    # (33, 35) mm on the 1 mm cells of the 10 × 45 grid) is the cell at x = 34.5 mm
    results = _tape_results(np.linspace(0, 120, 3))
    grid = tape_report._grid(results, "peec", 450)
    results["outputs"]["sph.von_mises"] = np.tile(grid.centroids()[:, 0], (3, 1))
    t, stress, source = tape_report.near_clip_stress(results, "sph", grid)
    assert source == "cells" and stress == pytest.approx(np.full(3, 34.5e-3), rel=1e-12)


def test_compare_draws_every_figure_and_checks_the_grids(tmp_path):
    a, b = _tape_results(np.linspace(0, 120, 7)), _tape_results(np.linspace(0, 120, 7))
    made = tape_report.compare_figures(a, b, ("plastic", "elastic"), tmp_path)
    drawn = [name for _, name, _ in made if name]
    assert drawn == ["compare_theta.png", "compare_cross_sections.png", "compare_clip_stress.png"]
    assert all((tmp_path / name).stat().st_size > 10_000 for name in drawn)
    assert made[-1][1] is None and "no shell snapshots" in made[-1][2]
    coarse = _tape_results(np.linspace(0, 120, 7), nw=5, nl=45)
    with pytest.raises(ValueError, match="different coupling grids"):
        tape_report.compare_figures(a, coarse, ("fine", "coarse"), tmp_path)


def test_runs_on_different_time_axes_cannot_be_compared():
    from rebcosim.master.report import check_comparable

    a, b = _tape_results(np.linspace(0, 120, 7)), _tape_results(np.linspace(0, 120, 5))
    with pytest.raises(ValueError, match="'a' and 'b' cannot be compared: 7 and 5 recorded times"):
        check_comparable(a, b, ("a", "b"))
    b = _tape_results(np.linspace(0, 60, 7))
    with pytest.raises(ValueError, match=r"time axes differ \(row 1: t = 20 s and 10 s\)"):
        check_comparable(a, b, ("a", "b"))
    b = _tape_results(np.linspace(0, 120, 7), nw=5, nl=45)
    with pytest.raises(ValueError, match="different grids"):
        check_comparable(a, b, ("a", "b"))
    check_comparable(a, _tape_results(np.linspace(0, 120, 7)), ("a", "b"))  # the same axes: no error


def test_compare_cli_reports_mismatched_runs_as_one_error(oscillator_run, tmp_path, capsys):
    short = tmp_path / "short"
    args = ["run", str(SCENARIO_DIR / "oscillator.toml"), "--set", "experiment.stop=0.1", "--out", str(short)]
    assert main([*args, "--quiet"]) == 0
    assert main(["report", str(oscillator_run), "--compare", str(short), "--out", str(tmp_path / "r")]) == 1
    err = capsys.readouterr().err
    assert "cannot be compared: 201 and 101 recorded times" in err  # 0.2 s and 0.1 s at 1 ms, both ends included
    with pytest.raises(SystemExit):
        main(["report", str(oscillator_run), "--labels", "a,b"])  # --labels without --compare: a usage error
    assert main(["report", str(oscillator_run), "--compare", str(oscillator_run), "--labels", "x,x"]) == 1
    assert "two different names" in capsys.readouterr().err


def test_compare_of_two_generic_runs_has_a_comparison_section(oscillator_run, tmp_path):
    out = tmp_path / "r"
    assert (
        main(
            ["report", str(oscillator_run), "--compare", str(oscillator_run), "--labels", "one,two", "--out", str(out)]
        )
        == 0
    )
    page = (out / "report.md").read_text()
    assert "## Comparison: one vs two" in page and "No unit-specific comparison figures" in page
    assert "## Snapshots" in page and "No snapshots" in page


# ------------------------------------------------------------------------------------------ coupled runs (slow)


@pytest.fixture(scope="module")
def tape_pair(tmp_path_factory):
    """quick_kmag.toml to t = 30 s (0.5 T, five macro-steps) with snapshots every step, plastic and elastic."""
    base = tmp_path_factory.mktemp("tape_pair")
    common = [str(SCENARIO_DIR / "quick_kmag.toml"), "--set", "experiment.stop=30", "--set", "output.snapshots=6 s"]
    assert main(["run", *common, "--out", str(base / "plastic"), "--quiet"]) == 0
    elastic = ["--set", "units.sph.parameters.plasticity=false", "--out", str(base / "elastic"), "--quiet"]
    assert main(["run", *common, *elastic]) == 0
    return base / "plastic", base / "elastic"


@pytest.mark.slow
@pytest.mark.ci
def test_report_of_a_coupled_run_with_snapshots(tape_pair):
    plastic, _ = tape_pair
    assert main(["report", str(plastic)]) == 0
    page = (plastic / "report" / "report.md").read_text()
    # snapshots at t = 0, 6, …, 30 s (output.snapshots = 6 s = H): six entries in the shell's series
    assert "ParaView series `snapshots/sph/shell.pvd` (6 time steps" in page
    assert "`peec`: 6 snapshot files (.npz)" in page  # the PEEC unit has the parameters too (fmus/slave.py)
    assert (plastic / "report" / "von_mises_surfaces.png").stat().st_size > 10_000
    assert "(von_mises_surfaces.png)" in page
    # each snapshot is the accepted state of its step: its largest surface σ_vM is the recorded max_von_mises
    # (bending and twist put the largest stress on a surface point; both are read from the same state)
    results = read_results(plastic / "results.h5")
    for t, path in tape_report.read_series(plastic / "snapshots" / "sph" / "shell.pvd"):
        smap = tape_report.read_surface_map(path, t)
        row = int(np.argmin(np.abs(results["time"] - t)))
        recorded = results["outputs"]["sph.max_von_mises"][row]
        assert max(smap.von_mises_top.max(), smap.von_mises_bottom.max()) == pytest.approx(recorded, rel=1e-12)


@pytest.mark.slow
@pytest.mark.ci
def test_plastic_and_elastic_runs_side_by_side(tape_pair, tmp_path):
    plastic, elastic = tape_pair
    out = tmp_path / "cmp"
    assert (
        main(["report", str(plastic), "--compare", str(elastic), "--labels", "plastic,elastic", "--out", str(out)]) == 0
    )
    page = (out / "report.md").read_text()
    for name in ("compare_theta", "compare_cross_sections", "compare_clip_stress", "compare_von_mises"):
        assert (out / f"{name}.png").stat().st_size > 10_000 and f"({name}.png)" in page
    runs = {label: read_results(d / "results.h5") for label, d in (("plastic", plastic), ("elastic", elastic))}
    # the elastic shell never yields (plasticity = false: no return mapping, ε̄_p stays exactly 0); the plastic one
    # has yielded by 0.5 T (σ_vM reaches 800 MPa at 0.4 T in quick_kmag.toml's measured cycle)
    assert np.all(runs["elastic"]["outputs"]["sph.max_plastic_strain"] == 0.0)
    assert runs["plastic"]["outputs"]["sph.max_plastic_strain"][-1] > 0.0
    # the return mapping caps σ_vM at σ_y = 800 MPa (to round-off); the elastic run's stress passes it
    assert runs["plastic"]["outputs"]["sph.max_von_mises"].max() <= 800e6 * (1 + 1e-9)
    assert runs["elastic"]["outputs"]["sph.max_von_mises"][-1] > 800e6
    # where the plastic strain is at the end: next to the clips (docs/design.md §1: it appears there first)
    (t_end, last), *_ = reversed(tape_report.read_series(plastic / "snapshots" / "sph" / "shell.pvd"))
    assert t_end == pytest.approx(30.0)
    smap = tape_report.read_surface_map(last, t_end)
    plastic_columns = np.any((smap.plastic_top > 0) | (smap.plastic_bottom > 0), axis=1)
    distance = np.minimum(np.abs(smap.x - 10e-3), np.abs(smap.x - 35e-3))
    assert plastic_columns.any() and distance[plastic_columns].max() < tape_report.NEAR_CLIP


@pytest.mark.slow
def test_a_resumed_tape_run_writes_the_same_snapshot_series(tape_pair, tmp_path, monkeypatch):
    # quick_kmag to 30 s as in tape_pair, checkpointed every 2 steps and interrupted after step 3: the resumed run
    # continues the series from the checkpoint of step 2, and every file equals the uninterrupted run's byte for
    # byte (the shell and PEEC units are deterministic; test_checkpoint.py shows the same for the results)
    from rebcosim.master.progress import ProgressBar
    from rebcosim.master.runner import resume_run, run_scenario
    from rebcosim.master.scenario import load_scenario

    plastic, _ = tape_pair
    resolved = load_scenario(SCENARIO_DIR / "quick_kmag.toml", ["experiment.stop=30", "output.snapshots=6 s"])
    original = ProgressBar.on_step

    def interrupt(self, sim, record):
        original(self, sim, record)
        if sim.step_index == 3:
            raise KeyboardInterrupt

    monkeypatch.setattr(ProgressBar, "on_step", interrupt)
    with pytest.raises(KeyboardInterrupt):
        run_scenario(resolved, out_dir=tmp_path / "cut", quiet=True, checkpoint_every=2)
    monkeypatch.setattr(ProgressBar, "on_step", original)
    resume_run(tmp_path / "cut", quiet=True)
    for unit in ("sph", "peec"):
        reference = sorted(p.name for p in (plastic / "snapshots" / unit).iterdir())
        resumed = sorted(p.name for p in (tmp_path / "cut" / "snapshots" / unit).iterdir())
        assert resumed == reference and len(reference) >= 6
        for name in reference:
            a, b = plastic / "snapshots" / unit / name, tmp_path / "cut" / "snapshots" / unit / name
            assert a.read_bytes() == b.read_bytes(), f"{unit}/{name}"
