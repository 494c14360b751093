"""FMU-state rollback (docs/theory/coupling.md §5.2, pitfalls 2 and 4; §6 item 8)."""

import io
import pickle

import numpy as np
import pytest

from rebcosim.master.errors import UnitError
from rebcosim.master.testing.isolated import call_isolated
from rebcosim.master.testing.leaks import STATM
from rebcosim.master.units import Unit


@pytest.fixture
def coupled(test_fmus):
    unit = Unit("s2", test_fmus["coupled"], {"ck": 10.0, "d": 0.1, "x0": 0.5, "v0": -0.2})
    unit.instantiate(0.0, 10.0)
    yield unit
    unit.terminate()


def test_rollback_is_bit_identical(coupled):
    """get state, step, set state, step again: the same bits (pitfall 4)."""
    inputs = coupled.port(["x1", "v1"])
    outputs = coupled.port(["x", "v", "F", "energy", "dissipation"])
    coupled.set(inputs, np.array([0.1, 0.3]))
    coupled.step(0.0, 0.01)
    before = coupled.get(outputs).copy()
    state = coupled.get_state()
    coupled.set(inputs, np.array([0.2, -0.1]))
    coupled.step(0.01, 0.01)
    first = coupled.get(outputs).copy()
    coupled.set_state(state)
    assert np.array_equal(coupled.get(outputs), before)  # inputs are part of the state, so F is too
    coupled.set(inputs, np.array([0.2, -0.1]))
    coupled.step(0.01, 0.01)
    coupled.free_state(state)
    assert np.array_equal(coupled.get(outputs), first)
    assert not np.array_equal(first, before)  # the step did change something


def test_serialised_state_restores_bit_identically(coupled):
    outputs = coupled.port(["x", "v", "F", "energy", "dissipation"])
    coupled.step(0.0, 0.02)
    state = coupled.get_state()
    data = coupled.serialize_state(state)
    coupled.free_state(state)
    reference = coupled.get(outputs).copy()
    coupled.step(0.02, 0.02)
    restored = coupled.deserialize_state(data)
    coupled.set_state(restored)
    coupled.free_state(restored)
    assert np.array_equal(coupled.get(outputs), reference)


class WritesAFile:
    """Unpickling this creates the file ``target``: the stand-in for any code a crafted pickle runs."""

    def __init__(self, target):
        self.target = str(target)

    def __reduce__(self):
        return (open, (self.target, "w"))


def test_serialised_state_is_data_only(coupled, tmp_path):
    """The bytes of fmi2SerializeFMUstate are an npz archive read without pickle, so the bytes a checkpoint hands
    back to fmi2DeSerializeFMUstate cannot run code (issue 19: run folders are shared)."""
    state = coupled.get_state()
    data = coupled.serialize_state(state)
    coupled.free_state(state)
    with np.load(io.BytesIO(data), allow_pickle=False) as archive:
        assert sorted(archive.files) == ["dissipated", "hold", "u_prev", "v", "z"]
    marker = tmp_path / "ran"
    with pytest.raises(UnitError, match="fmi2DeSerializeFMUstate"):
        coupled.deserialize_state(pickle.dumps(WritesAFile(marker)))
    assert not marker.exists()


@pytest.mark.skipif(not STATM.exists(), reason="needs Linux /proc/self/statm")
def test_fresh_get_free_pairs_do_not_grow_the_process(test_fmus, tmp_path):
    """10 000 get/free pairs leave RSS flat (pitfall 2), and so do 10 000 fmi2GetFMUstate calls into one reused
    handle (libcosim's overwrite path), which rebcosim's linux64 binary updates in place (FMI 2.0 §2.1.8). The
    positive control is the same FMU with pythonfmu's own binary, which allocates a new state on each reuse and
    must leak: each leaked state (a dict of three numpy arrays) holds ≳ 0.5 kB, so 10 000 of them are ≳ 5 MB,
    while the others must stay below 2 MB (allocator noise). Measured in fresh processes
    (master/testing/leaks.py): in a long session leaked states can fill pages freed by earlier tests."""
    from rebcosim.fmus.shim import without_shim

    parameters = {"ck": 10.0, "d": 0.1, "x0": 0.5, "v0": -0.2}
    ours = call_isolated("rebcosim.master.testing.leaks", "state_pair_growth", str(test_fmus["coupled"]), parameters)
    stock = without_shim(test_fmus["coupled"], tmp_path / "stock.fmu", "RebcosimCoupled")
    control = call_isolated("rebcosim.master.testing.leaks", "state_pair_growth", str(stock), parameters)
    print(
        f"RSS growth [MB]: ours fresh {ours['fresh']:.2f} reused {ours['reused']:.2f}; pythonfmu's binary "
        f"fresh {control['fresh']:.2f} reused {control['reused']:.2f}"
    )
    assert ours["fresh"] < 2.0, f"fresh get/free pairs grew RSS by {ours['fresh']:.1f} MB"
    assert ours["reused"] < 2.0, f"a reused state handle grew RSS by {ours['reused']:.1f} MB"
    assert control["fresh"] < 2.0, f"fresh get/free pairs (pythonfmu's binary) grew RSS by {control['fresh']:.1f} MB"
    assert control["reused"] > 5.0, f"pythonfmu's reused handle did not leak ({control['reused']:.1f} MB): void"
