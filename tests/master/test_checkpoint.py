"""Checkpoints and resume (master/checkpoint.py, master/runner.py).

A resumed run must give the same results as an uninterrupted one, bit for bit: the IO test units are
deterministic (explicit arithmetic on Python floats) and a checkpoint holds their serialised FMU states
plus the driver's loop state (coupling vectors, acceleration memory, t, H). Wall-time columns are the only
ones allowed to differ.
"""

import hashlib
import io
import os
import pickle
import signal
import subprocess
import sys
import time
import zipfile

import h5py
import numpy as np
import pytest
import tomli_w

from rebcosim.master.checkpoint import (
    CheckpointError,
    CheckpointWarning,
    checkpoints,
    from_bytes,
    latest_checkpoint,
    read_checkpoint,
)
from rebcosim.master.cli import EXIT_OK, EXIT_USAGE, main
from rebcosim.master.progress import ProgressBar
from rebcosim.master.runner import resume_run, run_scenario
from rebcosim.master.scenario import load_scenario

TIMING = ("wall", "wall_master")


def scenario(tmp_path, io_fmus, stop, every, record_every=1):
    doc = {
        "name": "io",
        "experiment": {"start": 0.0, "stop": stop, "step": 0.1},
        "units": {"src": {"fmu": str(io_fmus["source"])}, "snk": {"fmu": str(io_fmus["sink"])}},
        "connections": ["src.theta[*] -> snk.theta[*]", "snk.F[*] -> src.F[*]"],
        # iterated Gauss–Seidel with Aitken: the checkpoint must carry the acceleration memory too
        "scheme": {
            "kind": "gauss_seidel",
            "iteration": "tolerance",
            "max_iterations": 20,
            "convergence": {"measure": "absolute", "abs_tol": 1e-12},
            "acceleration": {"kind": "aitken"},
        },
        "output": {"checkpoint_every": every, "flush_interval": 0.0, "every": record_every},
    }
    path = tmp_path / f"io_{stop}.toml"
    path.write_text(tomli_w.dumps(doc))
    return path


def datasets(path) -> dict:
    out = {}
    with h5py.File(path, "r", libver="latest", swmr=True) as f:
        f.visititems(lambda name, obj: out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
    return out


def assert_same_results(a, b):
    da, db = datasets(a), datasets(b)
    assert sorted(da) == sorted(db)
    compared = 0
    for name in da:
        if name.split("/")[-1] in TIMING or name.startswith("steps/wall/"):
            continue
        np.testing.assert_array_equal(da[name], db[name], err_msg=name)  # bit-identical
        compared += 1
    assert compared > 10


@pytest.mark.parametrize("record_every", [1, 4])  # 4: the checkpoint at step 15 has an unrecorded step pending
def test_resume_after_an_interruption_equals_the_uninterrupted_run(tmp_path, io_fmus, monkeypatch, record_every):
    path = scenario(tmp_path, io_fmus, stop=3.0, every=5, record_every=record_every)
    reference = run_scenario(load_scenario(path), out_dir=tmp_path / "ref", quiet=True)
    assert reference.steps == 30 and reference.checkpoints == 6

    original = ProgressBar.on_step

    def interrupt(self, sim, record):  # Ctrl-C after step 17: the newest checkpoint is the one of step 15
        original(self, sim, record)
        if sim.step_index == 17:
            raise KeyboardInterrupt

    monkeypatch.setattr(ProgressBar, "on_step", interrupt)
    with pytest.raises(KeyboardInterrupt):
        run_scenario(load_scenario(path), out_dir=tmp_path / "cut", quiet=True)
    monkeypatch.setattr(ProgressBar, "on_step", original)
    assert [p.name for p in checkpoints(tmp_path / "cut")] == ["step_000000010.ckpt", "step_000000015.ckpt"]
    with h5py.File(tmp_path / "cut" / "results.h5", "r") as f:
        assert f["steps/t"].shape == (17,)  # the interrupted file holds steps 16, 17 beyond the checkpoint

    resumed = resume_run(tmp_path / "cut", quiet=True)
    assert resumed.steps == 30 and resumed.t == reference.t
    assert_same_results(reference.results, resumed.results)
    log_ref = (tmp_path / "ref" / "iterations.log").read_text().splitlines()
    log_cut = (tmp_path / "cut" / "iterations.log").read_text().splitlines()
    assert [line.split()[:8] for line in log_ref] == [line.split()[:8] for line in log_cut]


RUN = """
import sys
from rebcosim.master.runner import run_scenario
from rebcosim.master.scenario import load_scenario
run_scenario(load_scenario(sys.argv[1]), out_dir=sys.argv[2], quiet=True)
import os
os._exit(0)  # as the rebcosim console script: no interpreter teardown after the run (rebcosim.master.cli.console)
"""


@pytest.mark.slow
@pytest.mark.ci
def test_resume_after_sigkill_equals_the_uninterrupted_run(tmp_path, io_fmus):
    path = scenario(tmp_path, io_fmus, stop=30.0, every=25)  # 300 steps, checkpoints every 25
    run_dir = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-c", RUN, str(path), str(run_dir)])
    deadline = time.monotonic() + 120
    while not checkpoints(run_dir) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert checkpoints(run_dir), "no checkpoint was written before the kill"
    resumed = resume_run(run_dir, quiet=True)
    reference = run_scenario(load_scenario(path), out_dir=tmp_path / "ref", quiet=True)
    assert resumed.steps == reference.steps == 300
    assert_same_results(reference.results, resumed.results)


def test_resume_without_checkpoints_says_so(tmp_path, io_fmus):
    path = scenario(tmp_path, io_fmus, stop=0.3, every=0)
    run_scenario(load_scenario(path), out_dir=tmp_path / "run", quiet=True)
    with pytest.raises(CheckpointError, match="no checkpoints"):
        resume_run(tmp_path / "run")
    with pytest.raises(CheckpointError, match="no checkpoints"):
        latest_checkpoint(tmp_path / "nowhere")


def test_a_damaged_newest_checkpoint_falls_back_to_the_previous(tmp_path, io_fmus):
    path = scenario(tmp_path, io_fmus, stop=1.0, every=4)
    run_scenario(load_scenario(path), out_dir=tmp_path / "run", quiet=True)
    older, newest = checkpoints(tmp_path / "run")
    newest.write_bytes(b"truncated")
    with pytest.warns(CheckpointWarning, match=f"{newest.name}: not a rebcosim checkpoint.*from the older checkpoint "
                      f"{older.name} instead"):  # fmt: skip
        found, data = latest_checkpoint(tmp_path / "run")
    assert found == older and data["driver"]["step_index"] == 4


def flip_bit(path, bit: int) -> None:
    blob = bytearray(path.read_bytes())
    blob[bit // 8] ^= 1 << (bit % 8)
    path.write_bytes(bytes(blob))


def test_a_flipped_bit_falls_back_and_still_resumes_to_the_same_numbers(tmp_path, io_fmus, capsys):
    path = scenario(tmp_path, io_fmus, stop=3.0, every=5)
    reference = run_scenario(load_scenario(path), out_dir=tmp_path / "ref", quiet=True)
    run_scenario(load_scenario(path), out_dir=tmp_path / "run", quiet=True)
    older, newest = checkpoints(tmp_path / "run")
    assert (older.name, newest.name) == ("step_000000025.ckpt", "step_000000030.ckpt")
    flip_bit(newest, 8 * (newest.stat().st_size // 2))  # a bit in the middle of the FMU states and arrays
    assert main(["resume", str(tmp_path / "run"), "--quiet"]) == EXIT_OK
    err = capsys.readouterr().err
    assert err.startswith(f"rebcosim: warning: {newest}: damaged (its SHA-256 does not match the one it carries); "
                          f"resuming from the older checkpoint {older.name} instead"), err  # fmt: skip
    assert_same_results(reference.results, tmp_path / "run" / "results.h5")  # bit for bit from step 25


def test_no_single_bit_flip_passes_the_checksum(tmp_path, io_fmus):
    path = scenario(tmp_path, io_fmus, stop=0.5, every=5)
    run_scenario(load_scenario(path), out_dir=tmp_path / "run", quiet=True)
    (good,) = checkpoints(tmp_path / "run")
    blob = good.read_bytes()
    read_checkpoint(good)  # the intact file reads
    for bit in range(0, 8 * len(blob), max(1, 8 * len(blob) // 400)):  # ~400 bits over header and payload
        damaged = bytearray(blob)
        damaged[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(CheckpointError, match="damaged|not a rebcosim checkpoint|checkpoint format"):
            from_bytes(bytes(damaged), "cp")


def test_every_checkpoint_damaged_is_a_clear_error(tmp_path, io_fmus, capsys):
    path = scenario(tmp_path, io_fmus, stop=1.0, every=4)
    run_scenario(load_scenario(path), out_dir=tmp_path / "run", quiet=True)
    for cp in checkpoints(tmp_path / "run"):
        flip_bit(cp, 8 * 100)
    assert main(["resume", str(tmp_path / "run"), "--quiet"]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert "none of the 2 checkpoint files can be used" in err and "Traceback" not in err, err


class WritesAFile:
    """Unpickling this creates the file ``target``: the stand-in for any code a crafted pickle runs."""

    def __init__(self, target):
        self.target = str(target)

    def __reduce__(self):
        return (open, (self.target, "w"))


def test_a_crafted_pickle_checkpoint_is_never_executed(tmp_path, io_fmus, capsys):
    path = scenario(tmp_path, io_fmus, stop=1.0, every=4)
    run_scenario(load_scenario(path), out_dir=tmp_path / "run", quiet=True)
    marker = tmp_path / "pwned"
    payload = pickle.dumps({"driver": WritesAFile(marker)})
    folder = tmp_path / "run" / "checkpoints"
    pickle.loads(payload)  # the control: loading the payload does create the file
    assert marker.exists()
    marker.unlink()
    for cp in checkpoints(tmp_path / "run"):
        cp.unlink()
    (folder / "step_000000012.pkl").write_bytes(payload)  # the former format, as an attacker would plant it
    assert main(["resume", str(tmp_path / "run"), "--quiet"]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert "step_000000012.pkl: a checkpoint of the former pickle format, which resume does not load" in err, err
    (folder / "step_000000012.ckpt").write_bytes(payload)  # the same under the current name
    header = f"rebcosim-checkpoint 2 sha256={hashlib.sha256(payload).hexdigest()}\n".encode()
    (folder / "step_000000008.ckpt").write_bytes(header + payload)  # with a valid checksum
    inner = io.BytesIO()  # an npz whose member is a pickled object array, also with a valid checksum
    np.save(inner, np.array([WritesAFile(marker)], dtype=object), allow_pickle=True)
    npz = io.BytesIO()
    with zipfile.ZipFile(npz, "w") as archive:
        archive.writestr("state.npy", inner.getvalue())
    body = npz.getvalue()
    (folder / "step_000000004.ckpt").write_bytes(
        f"rebcosim-checkpoint 2 sha256={hashlib.sha256(body).hexdigest()}\n".encode() + body
    )
    assert main(["resume", str(tmp_path / "run"), "--quiet"]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert "none of the 3 checkpoint files can be used" in err and "Traceback" not in err, err
    assert not marker.exists()  # nothing planted ran


def test_resume_refuses_a_results_file_shorter_than_the_checkpoint(tmp_path, io_fmus):
    path = scenario(tmp_path, io_fmus, stop=1.0, every=4)
    run_scenario(load_scenario(path), out_dir=tmp_path / "run", quiet=True)
    results = tmp_path / "run" / "results.h5"
    whole = results.read_bytes()
    with h5py.File(results, "r+") as f:  # as a copy that stopped early: 3 rows, 2 steps
        for name in ["time"] + [f"outputs/{u}/{n}" for u in f["outputs"] for n in f["outputs"][u]]:
            f[name].resize(3, axis=0)
        f.visititems(lambda name, obj: obj.resize(2, axis=0) if name.startswith("steps/") and
                     isinstance(obj, h5py.Dataset) else None)  # fmt: skip
    before = results.read_bytes()
    with pytest.raises(CheckpointError, match=r"holds 3 complete rows and 2 steps, but the checkpoint "
                       r"step_000000008\.ckpt continues after 9 rows and 8 steps"):  # fmt: skip
        resume_run(tmp_path / "run")
    assert results.read_bytes() == before  # left as it was
    results.write_bytes(whole[: len(whole) // 2])  # the complete file cut in half
    with pytest.raises(CheckpointError, match=r"results\.h5: (cannot be read|holds \d+ complete rows)"):
        resume_run(tmp_path / "run")
    assert results.read_bytes() == whole[: len(whole) // 2]


def test_resume_needs_the_results_file(tmp_path, io_fmus):
    path = scenario(tmp_path, io_fmus, stop=0.5, every=2)
    run_scenario(load_scenario(path), out_dir=tmp_path / "run", quiet=True)
    (tmp_path / "run" / "results.h5").unlink()
    with pytest.raises(CheckpointError, match="results.h5 is missing"):
        resume_run(tmp_path / "run")


def test_resume_with_more_iterations_keeps_the_residual_history(tmp_path, io_fmus):
    """Resuming with a larger scheme.max_iterations (e.g. to push a stalled run on) widens the residual history:
    the rows before the checkpoint keep their residuals, NaN-padded (NaN: no such iteration)."""
    path = scenario(tmp_path, io_fmus, stop=0.5, every=2)
    run_scenario(load_scenario(path), out_dir=tmp_path / "run", quiet=True)
    before = datasets(tmp_path / "run" / "results.h5")["steps/residuals"]
    saved = tmp_path / "run" / "scenario.toml"
    text = saved.read_text()
    assert "max_iterations = 20" in text
    saved.write_text(text.replace("max_iterations = 20", "max_iterations = 30"))
    resume_run(tmp_path / "run")
    after = datasets(tmp_path / "run" / "results.h5")["steps/residuals"]
    assert before.shape == (5, 20) and after.shape == (5, 30)
    np.testing.assert_array_equal(after[:, :20], before)  # same deterministic iterations, first 4 rows copied
    assert np.isnan(after[:, 20:]).all()


def test_resume_refuses_a_changed_unit_parameter(tmp_path, io_fmus):
    """A restored FMU state carries the parameters it was instantiated with: resuming after editing one in the run's
    scenario.toml would silently keep the old value, so resume refuses and names the parameter."""
    path = scenario(tmp_path, io_fmus, stop=0.5, every=2)
    run_scenario(load_scenario(path), out_dir=tmp_path / "run", quiet=True)
    saved = tmp_path / "run" / "scenario.toml"
    text = saved.read_text()
    assert "[units.src.parameters]\n" in text
    saved.write_text(text.replace("[units.src.parameters]\n", "[units.src.parameters]\ngain = 3.0\n", 1))
    assert "gain = 3.0" in saved.read_text()
    with pytest.raises(CheckpointError, match=r"units\.src\.parameters\.gain: \(default\) at the checkpoint, 3\.0"):
        resume_run(tmp_path / "run")
    saved.write_text(text)  # back as it was: resumes
    resume_run(tmp_path / "run")
