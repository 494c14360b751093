"""FMU-state rollback (cosim_master.md §3, pitfalls 2 and 4; §5 item 8)."""

import ctypes
import os
from pathlib import Path

import numpy as np
import pytest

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


STATM = Path("/proc/self/statm")


def _rss_mb() -> float:
    """Resident set size of this process [MiB] (Linux /proc; no extra dependency)."""
    return int(STATM.read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


@pytest.mark.skipif(not STATM.exists(), reason="needs Linux /proc/self/statm")
def test_fresh_get_free_pairs_do_not_grow_the_process(coupled):
    """10 000 get/free pairs leave RSS flat (pitfall 2). The positive control reuses one handle, as libcosim's
    overwrite path does, and must leak: each leaked state (a dict of three numpy arrays) holds ≳ 0.5 kB, so 10 000
    of them are ≳ 5 MB, while the fresh pairs must stay below 2 MB (allocator noise)."""
    for _ in range(1000):  # warm up the allocator and the pythonfmu wrapper
        coupled.free_state(coupled.get_state())
    start = _rss_mb()
    for _ in range(10_000):
        state = coupled.get_state()
        coupled.set_state(state)
        coupled.free_state(state)
    fresh_growth = _rss_mb() - start
    handle = coupled.get_state()
    get = coupled._fmu._functions["fmi2GetFMUstate"]
    start = _rss_mb()
    for _ in range(10_000):  # the forbidden pattern: GetFMUstate into an existing handle
        get(coupled._c, ctypes.byref(handle))
    reuse_growth = _rss_mb() - start
    coupled.free_state(handle)
    print(f"RSS growth: fresh pairs {fresh_growth:.2f} MB, reused handle {reuse_growth:.2f} MB")
    assert fresh_growth < 2.0, f"fresh get/free pairs grew RSS by {fresh_growth:.1f} MB"
    assert reuse_growth > 5.0, f"the reused handle did not leak ({reuse_growth:.1f} MB): the control is void"
