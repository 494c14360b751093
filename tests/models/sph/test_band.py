"""Two-way dissection of the band Cholesky (models/sph/shell/band.py) against LAPACK's whole-band factorisation."""

import os
import signal

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.linalg import lapack

from rebcosim.models.common import TapeMaterial
from rebcosim.models.sph import ShellConfig
from rebcosim.models.sph.shell.band import SplitBandCholesky, bandwidth
from rebcosim.models.sph.shell.model import strip_shell


@pytest.fixture(scope="module")
def tangent():
    """The scaled-positive-definite tangent of a mildly deformed clamped strip (BSR, 6 × 6 blocks)."""
    disc, _ = strip_shell(12e-3, 3e-3, 50e-6, TapeMaterial(), ShellConfig(dx=0.5e-3), fixed=lambda X: X[:, 0] < 1e-3)
    rng = np.random.default_rng(3)
    u = 1e-10 * rng.standard_normal((disc.n, 3))
    w = 1e-7 * rng.standard_normal((disc.n, 3))
    u[disc.fixed] = 0.0
    w[disc.fixed] = 0.0
    return disc.tangent(u, w, np.zeros((disc.n, disc.n_points, 3)))[4]


def _whole_band(k):
    """Reference: LAPACK dpbtrf/dpbtrs of the whole scaled band (the factorisation the dissection replaces)."""
    diag = np.abs(k.diagonal())
    scale = 1.0 / np.sqrt(diag)
    a = sp.diags(scale) @ k @ sp.diags(scale)
    kd = bandwidth(k)
    dense = a.toarray()
    ab = np.zeros((kd + 1, k.shape[0]), order="F")
    for r in range(kd + 1):
        ab[r, : k.shape[0] - r] = np.diagonal(dense, -r)
    factor, info = lapack.dpbtrf(ab, lower=1)
    assert info == 0

    def solve(rhs):
        return scale * lapack.dpbtrs(factor, scale * rhs, lower=1)[0]

    return solve


def test_the_strip_is_long_enough_to_be_split(tangent):
    # the case the other tests are about: two halves and a separator of ≥ kd unknowns in whole 6-blocks
    f = SplitBandCholesky(tangent)
    assert len(f.bands) == 2 and f.s >= f.kd and f.s % 6 == 0 and f.m % 6 == 0
    assert f.m + f.s + f.bands[1].shape[1] == tangent.shape[0]


def test_dissection_solves_like_the_whole_band_cholesky(tangent):
    # the same factorisation up to the order of the eliminations: agreement to the scaled tangent's condition
    # number (≈ 1e6: membrane against bending) times double precision, and a backward error of the same size
    # (within 10×: both are sums of round-off of random sign)
    rhs = np.random.default_rng(1).standard_normal(tangent.shape[0])
    ref = _whole_band(tangent)(rhs)
    x = SplitBandCholesky(tangent).solve(rhs)
    assert np.linalg.norm(x - ref) <= 1e-9 * np.linalg.norm(ref)
    assert np.linalg.norm(tangent @ x - rhs) <= 10 * np.linalg.norm(tangent @ ref - rhs)


def test_many_right_hand_sides_are_solved_column_by_column(tangent):
    rhs = np.random.default_rng(2).standard_normal((tangent.shape[0], 3))
    f = SplitBandCholesky(tangent)
    x = f.solve(rhs)
    assert x.shape == rhs.shape
    for c in range(3):  # the same eliminations per column: to round-off of the sums' order
        assert np.linalg.norm(x[:, c] - f.solve(rhs[:, c])) <= 1e-12 * np.linalg.norm(x[:, c])


def test_the_factor_does_not_depend_on_the_thread_count(tangent):
    # the same operations in the same order on one thread or two: bit-identical factors and solutions
    rhs = np.random.default_rng(4).standard_normal(tangent.shape[0])
    one, two = SplitBandCholesky(tangent, threads=1), SplitBandCholesky(tangent, threads=2)
    for a, b in zip(one.bands, two.bands, strict=True):
        assert np.array_equal(a, b)
    assert np.array_equal(one.ls, two.ls)
    assert np.array_equal(one.solve(rhs), two.solve(rhs))


def test_a_reused_workspace_gives_the_same_factor(tangent):
    ws = {}
    first = SplitBandCholesky(tangent, ws)
    keep = [b.copy() for b in first.bands]
    second = SplitBandCholesky(tangent, ws)  # overwrites the first factor's storage in place
    assert second.bands[0] is ws["band1"]
    for a, b in zip(keep, second.bands, strict=True):
        assert np.array_equal(a, b)


def test_a_short_band_is_factorised_whole():
    # n < 5 kd: no separator; an SPD tridiagonal-block matrix against the dense solve
    n = 40
    rng = np.random.default_rng(5)
    lower = sp.random(n, n, density=0.3, random_state=rng)
    lower = sp.tril(lower, -1).tocsr()
    lower.data[:] = rng.uniform(-1, 1, lower.nnz)
    a = (lower + lower.T + sp.diags(np.full(n, 30.0))).tocsr()
    f = SplitBandCholesky(a)
    assert len(f.bands) == 1
    rhs = rng.standard_normal(n)
    assert np.allclose(a @ f.solve(rhs), rhs, rtol=0, atol=1e-12 * np.linalg.norm(rhs))


@pytest.mark.parametrize("where", ["first half", "separator", "second half"])
def test_an_indefinite_matrix_is_refused_wherever_it_fails(where):
    # a 1-D Laplacian (SPD, kd = 1) made indefinite by one negative diagonal entry in each part of the split
    n = 60
    a = sp.diags([np.full(n - 1, -1.0), np.full(n, 2.5), np.full(n - 1, -1.0)], [-1, 0, 1]).tolil()
    f = SplitBandCholesky(a.tocsr())
    i = {"first half": 3, "separator": f.m, "second half": n - 4}[where]
    a[i, i] = -2.5
    with pytest.raises(np.linalg.LinAlgError, match="not positive definite"):
        SplitBandCholesky(a.tocsr())


def test_a_csr_tangent_is_split_and_solved_as_well(tangent):
    # the CSR kernel (tangents with an added spring or held DOFs) splits at single unknowns, not 6-blocks:
    # a different separator, the same solution to the conditioning (as in the BSR test above)
    csr = tangent.tocsr()
    f = SplitBandCholesky(csr)
    assert len(f.bands) == 2 and f.s == f.kd
    rhs = np.random.default_rng(6).standard_normal(csr.shape[0])
    ref = _whole_band(csr)(rhs)
    assert np.linalg.norm(f.solve(rhs) - ref) <= 1e-9 * np.linalg.norm(ref)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork")
def test_a_forked_child_factorises_on_its_own_helper_thread():
    # the parent's helper thread does not exist in a fork: the child must start its own, not wait on a dead one
    # (an alarm ends a hanging child; exit code 0 only if the child's solve is right to round-off)
    n = 600
    a = sp.diags([np.full(n - 1, -1.0), np.full(n, 2.5), np.full(n - 1, -1.0)], [-1, 0, 1]).tocsr()
    SplitBandCholesky(a, threads=2).solve(np.ones(n))  # the parent's helper thread now exists
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child
        signal.alarm(30)
        x = SplitBandCholesky(a, threads=2).solve(np.ones(n))
        os._exit(0 if np.abs(a @ x - 1.0).max() < 1e-12 else 1)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
