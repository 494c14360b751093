"""``rebcosim report`` on a damaged or crafted results.h5 (master/report.py, master/recorder.py read_results): one
message naming the file and the dataset or attribute, exit 1, no traceback, and nothing loaded beyond the memory
there is."""

import shutil
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from rebcosim.master.cli import main as cli
from rebcosim.master.recorder import ResultsError, read_results
from rebcosim.master.report import main as report

ROOT = Path(__file__).resolve().parents[2]
OSCILLATOR = str(ROOT / "scenarios" / "oscillator.toml")


@pytest.fixture(scope="module")
def good_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("good") / "run"
    assert cli(["run", OSCILLATOR, "--set", "experiment.stop=0.02", "--quiet", "--out", str(out)]) == 0
    return out


def crafted(good_run, tmp_path, change) -> Path:
    run = tmp_path / "run"
    shutil.copytree(good_run, run)
    with h5py.File(run / "results.h5", "r+") as f:
        change(f)
    return run


def _string_time(f):
    n = f["time"].shape[0]
    del f["time"]
    f["time"] = np.array([b"t%d" % k for k in range(n)])


def _matrix_scenario(f):
    f.attrs["scenario"] = np.zeros((2, 3))


def _billion_rows(f):
    # every row group declared 10⁹ rows long, chunked, no data written: a read would allocate terabytes
    names = ["time"] + [f"outputs/{u}/{n}" for u in f["outputs"] for n in f["outputs"][u]]
    for name in names:
        del f[name]
        f.create_dataset(name, shape=(10**9,), maxshape=(None,), chunks=(1024,), dtype="f8")
    f.create_dataset("outputs/s1/field", shape=(10**9, 1000), chunks=(16, 1000), dtype="f8")


def _group_for_dataset(f):
    del f["outputs/s1/x"]
    f.create_group("outputs/s1/x")


def _no_scenario(f):
    del f.attrs["scenario"]


CASES = [
    (_string_time, "dataset /time holds |S"),
    (_matrix_scenario, "attribute 'scenario' of / is a ndarray of shape (2, 3), expected the scenario as JSON text"),
    (_billion_rows, "more than half the"),
    (_group_for_dataset, "/outputs/s1/x is a group where a dataset belongs"),
    (_no_scenario, "attribute 'scenario' of / is missing"),
]


@pytest.mark.parametrize("change, expected", CASES, ids=[c[0].__name__.strip("_") for c in CASES])
def test_a_crafted_results_file_gives_one_message(good_run, tmp_path, capsys, change, expected):
    run = crafted(good_run, tmp_path, change)
    assert report([str(run)]) == 1
    captured = capsys.readouterr()
    assert captured.err.startswith(f"rebcosim report: error: {run / 'results.h5'}: "), captured.err
    assert expected in captured.err and captured.err.count("\n") == 1, captured.err
    assert "Traceback" not in captured.err + captured.out


def test_a_billion_rows_are_refused_by_their_size_not_read(good_run, tmp_path):
    run = crafted(good_run, tmp_path, _billion_rows)
    with pytest.raises(ResultsError, match=r"the largest dataset, /outputs/s1/field, holds 1000000000 rows of shape "
                       r"\(1000,\)"):  # fmt: skip
        read_results(run / "results.h5")


def test_a_file_cut_in_half_is_named_not_waited_on(good_run, tmp_path, capsys):
    # read in SWMR mode, HDF5 would retry every read past the end for minutes
    run = tmp_path / "run"
    shutil.copytree(good_run, run)
    whole = (run / "results.h5").read_bytes()
    (run / "results.h5").write_bytes(whole[: len(whole) // 2])
    start = time.monotonic()
    assert report([str(run)]) == 1
    assert time.monotonic() - start < 30  # HDF5's default 100 tries per read took minutes here
    err = capsys.readouterr().err
    assert err.startswith(f"rebcosim report: error: {run / 'results.h5'}: ") and "cannot be read" in err, err
    assert err.count("\n") == 1 and "Traceback" not in err, err


def test_the_intact_file_still_reports(good_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(good_run, run)
    assert report([str(run)]) == 0
    assert (run / "report" / "report.md").is_file()
    assert read_results(run / "results.h5")["time"].shape == (21,)  # t0 and 20 steps of 1 ms
