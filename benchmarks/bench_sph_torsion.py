"""Cost of the 3-D TLSPH St-Venant torsion solve (tests/models/sph/test_torsion.py) and of its tangent.

For a b/t = 4 bar with n_t particles through the thickness (grips of 3 layers + 8 free layers, the test's
set-up), it reports particles, DOFs, pairs, the 2-ring block count of the tangent, and times [s] of:

- the analytic tangent assembled into a BSR matrix vs the coloured finite-difference tangent (the baseline
  it replaces; only at the smallest size, where the FD tangent still fits in a benchmark's time);
- one product J v: assembled matrix vs the matrix-free operator;
- the whole static solve: SuperLU of J_ff (the direct baseline; only where it fits) vs BiCGSTAB with block
  Jacobi on the matrix-free operator and with the two-level preconditioner (block Jacobi + aggregate rigid-body
  modes, on the assembled tangent); Krylov iterations, and the torque ratio T/(G J θ′).

``quick`` runs n_t = 4 only. Set NUMBA_NUM_THREADS before running to choose the thread count.
"""

from __future__ import annotations

import pathlib
import sys
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests" / "models" / "sph"))

from conftest import _lattice  # noqa: E402  (the test-suite's lattice builder: the same particles)
from test_torsion import ASPECT, MAT, THICKNESS, _twisted_bar, st_venant_beta  # noqa: E402

from rebcosim.models.sph.solvers.static import FDJacobian, StaticSolver  # noqa: E402

TWIST_RATE = 2.0  # θ′ [rad/m], as in the test


def _best(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _solve(n_t: int, linear_solver: str, preconditioner: str = "jacobi") -> dict:
    body, bc, layer, left, right = _twisted_bar(_lattice, n_t, 8, TWIST_RATE)
    solver = StaticSolver(body, bc, rtol=1e-6, linear_solver=linear_solver, preconditioner=preconditioner)
    t0 = time.perf_counter()
    res = solver.solve()
    wall = time.perf_counter() - t0
    r = res.reactions.reshape(-1, 3)
    x = body.positions()
    torque = np.sum(x[right, 1] * r[right, 2] - x[right, 2] * r[right, 1])
    gj = MAT.shear_modulus * st_venant_beta(ASPECT) * ASPECT * THICKNESS**4
    out = {"solve_s": wall, "newton_iterations": res.iterations, "torque_ratio": torque / (gj * TWIST_RATE)}
    if linear_solver != "direct":
        out["krylov_iterations"] = solver.krylov_iterations
    if preconditioner == "two_level":
        out["coarse_dofs"] = solver._lu._coarse.size
    return out


def _size(n_t: int, fd: bool, direct: bool) -> dict:
    body, bc, *_ = _twisted_bar(_lattice, n_t, 8, TWIST_RATE)
    q = np.zeros(body.n_dof)
    body.tangent(q)  # compile and build the pattern once
    fig = {"n_t": n_t, "particles": body.n, "dof": body.n_dof, "pairs": body.nbrs.n_pairs}
    jac = body.tangent(q)
    fig["tangent_blocks"] = int(jac.indices.size)
    fig["analytic_tangent_s"] = _best(lambda: body.tangent(q), 2)
    if fd:
        fdj = FDJacobian(body)
        fig["fd_colours"] = fdj.n_colours
        fig["fd_tangent_s"] = _best(lambda: fdj(q), 1)
    csr = jac.tocsr()
    op = body.tangent_operator(q)
    v = np.random.default_rng(0).normal(size=body.n_dof)
    op.matvec(v)
    fig["matvec_assembled_s"] = _best(lambda: csr @ v, 5)
    fig["matvec_matrix_free_s"] = _best(lambda: op.matvec(v), 5)
    del jac
    fig["bicgstab"] = _solve(n_t, "bicgstab")
    fig["bicgstab_two_level"] = _solve(n_t, "bicgstab", "two_level")
    if direct:
        fig["direct"] = _solve(n_t, "direct")
    return fig


def run(quick: bool) -> dict:
    sizes = [(4, True, True)] if quick else [(4, True, True), (8, True, True), (16, False, False)]
    return {"torsion": [_size(*s) for s in sizes]}
