"""The outputs of tests/reference_outputs.py's cases against their stored references (tests/data/reference_outputs).

What each case computes, and when a reference may be regenerated: tests/reference_outputs.py.

Tolerance. On a machine with the reference's fingerprint (CPU model, numpy, scipy, numba, BLAS build and kernel:
:func:`reference_outputs.fingerprint`) every array must be bit-identical, compared by the SHA-256 of the whole
array: each computation is deterministic there, whatever the thread count (numba's parallel loops write each
output row in one iteration, docs/contributing.md §3; the fast cases were checked at 1 and 2 threads). Elsewhere
the stored values must agree to 1e-12 of each array's largest magnitude: BLAS and LAPACK pick kernels per CPU
(dense Cholesky, matrix products, dot products summed in another order) and libm's results can differ in the last
bit, so bits are not portable across machines, while a change of behaviour shows far above round-off. A coupled
run whose iteration counts react to such a last-bit difference can exceed 1e-12 on another machine; there the
reference is regenerated from the commit before the change on that machine and the comparison repeated.
"""

import importlib.util
import pathlib

import numpy as np
import pytest

_PATH = pathlib.Path(__file__).with_name("reference_outputs.py")
_spec = importlib.util.spec_from_file_location("reference_outputs", _PATH)
reference_outputs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(reference_outputs)

RTOL = 1e-12  # of an array's largest magnitude, on another machine (module docstring)


def _compare(case: str) -> None:
    meta, stored = reference_outputs.load(case)
    values = reference_outputs.CASES[case]()
    assert sorted(values) == sorted(stored), f"{case}: datasets differ from the reference"
    same_machine = meta["fingerprint"] == reference_outputs.fingerprint()
    problems = []
    for name, value in values.items():
        view = reference_outputs.stored_view(value)
        ref = stored[name]
        if view.shape != ref.shape or view.dtype != ref.dtype:
            problems.append(f"{name}: {view.dtype}{view.shape}, reference {ref.dtype}{ref.shape}")
            continue
        if same_machine:
            if reference_outputs.digest(value) != meta["digests"][name]:
                diff = _largest_difference(view, ref)
                problems.append(f"{name}: not bit-identical (largest difference in the stored values: {diff})")
        elif view.dtype.kind == "f":
            diff = _largest_difference(view, ref)
            scale = float(np.abs(ref[np.isfinite(ref)]).max(initial=0.0))
            if not np.array_equal(np.isfinite(view), np.isfinite(ref)) or diff > RTOL * scale:
                problems.append(f"{name}: differs by {diff:.3g}, more than {RTOL:g} × {scale:.3g}")
        elif not np.array_equal(view, ref):
            problems.append(f"{name}: differs from the reference")
    where = "bit for bit" if same_machine else f"to {RTOL:g} relative (another machine: {meta['fingerprint']})"
    assert not problems, f"{case} compared {where}:\n" + "\n".join(problems)


def _largest_difference(a: np.ndarray, b: np.ndarray) -> float:
    if a.dtype.kind != "f":
        return float("nan") if not np.array_equal(a, b) else 0.0
    finite = np.isfinite(a) & np.isfinite(b)
    return float(np.abs(a[finite] - b[finite]).max(initial=0.0))


@pytest.mark.parametrize(
    "case", ["run_oscillator", "peec_seed_cycle", "shell_torsion", "solid_patch_3d", "solid_cantilever"]
)
def test_reference_output(case):
    _compare(case)


@pytest.mark.slow  # not in CI: on another CPU a last-bit difference can change an iteration count of the coupled run
def test_reference_output_quick():
    _compare("run_quick")


@pytest.mark.slow
def test_reference_output_quick_kmag():
    _compare("run_quick_kmag")
