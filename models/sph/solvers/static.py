"""Static equilibrium by Newton's method with a sparse tangent and a reused factorisation.

Solves R(q) = f_int(q) + λ f_ext = 0 on the free DOFs, the constrained ones set to λ·value
(:class:`..core.boundary.Boundary`). The tangent J = ∂f_int/∂q (``tangent=``) is

- ``"analytic"``: the model's consistent tangent ``model.tangent(q)`` (for the TLSPH solid
  :mod:`..solid.tangent`: material, geometric and hourglass parts, consistent return-map tangent);
- ``"fd"``: finite differences with graph colouring [CurtisPowellReid1974]: particles whose 2-rings of the
  neighbour graph do not overlap share a colour, so one residual evaluation per colour and DOF component
  gives every column of that colour (exact for a linear residual up to round-off);
- ``"auto"`` (default): analytic when the model has one, else finite differences.

The linear solver (``linear_solver=``) is ``"direct"`` (SuperLU of J_ff, default) or a Krylov method on
−J_ff with a block-Jacobi preconditioner (the inverse of each particle's k×k diagonal block):
``"bicgstab"`` [vanderVorst1992] (J is not exactly symmetric: the hourglass term) or ``"cg"`` (valid when
J is symmetric positive definite up to the small hourglass asymmetry; one product per iteration instead of
two). The Krylov solvers multiply with the model's matrix-free tangent (``model.tangent_operator(q)``) when it
has one and the tangent is analytic, else with the assembled J. A 3-D body resolved through its thickness
couples ~360 particle blocks per row (the 2-ring of ~70 neighbours), so the fill of a direct factorisation
grows like a dense front: on the torsion bar of tests/models/sph/test_torsion.py (10 752 DOFs) SuperLU took
84 s, block-Jacobi BiCGSTAB 7.9 s (BENCHMARKS.md, "3-D St-Venant torsion solve"). ``preconditioner="two_level"``
adds a coarse correction on the rigid-body modes of particle aggregates (:class:`CoarseSpace`), built from the
assembled tangent: on the same bar at 43 k DOFs it holds BiCGSTAB at 51 iterations where block Jacobi takes 168,
and the solve at 40 s against 96 s (same table).
The factorisation (or the tangent behind the Krylov solve) is reused for later iterations and later load
steps as long as the residual falls fast enough (modified Newton); a slow or failed iteration rebuilds it at
the current state. Krylov solves stop at ‖J dq + R‖ ≤ η ‖R‖ with η = min(0.1, ½ tol/‖R‖) (an inexact Newton
step [EisenstatWalker1996] that cannot overshoot the Newton tolerance); the predictor's at η = rtol/20, since
its right-hand side (the forces of the lifted prescribed values) can exceed the reactions that the tolerance
is relative to (measured on the torsion bar: a factor > 2, which at η = rtol/2 cost a second solve).

The plastic state is evaluated as a trial from the committed one at every residual and committed only
when the step converges; on failure the model is restored and ``ConvergenceError`` raised. The solver evaluates,
factorises and commits the model through its :class:`.problem.ContinuumProblem` (the protocol kinetic relaxation
runs on), adapted to :func:`.newton.newton` by :class:`_ContinuumNewton`.

Stopping: ‖R_free‖₂ ≤ rtol · max(‖λ f_ext‖₂, ‖reactions‖₂) + atol (default 1e-8, tight enough for tests of
second-order convergence; docs/theory/sph.md §5.3).

References
----------
[CurtisPowellReid1974] A. R. Curtis, M. J. D. Powell, J. K. Reid, IMA J. Appl. Math. 13 (1974) 117–119.
[vanderVorst1992] H. A. van der Vorst, SIAM J. Sci. Stat. Comput. 13 (1992) 631–644.
[EisenstatWalker1996] S. C. Eisenstat, H. F. Walker, SIAM J. Sci. Comput. 17 (1996) 16–32.
[Vanek1996] P. Vaněk, J. Mandel, M. Brezina, Computing 56 (1996) 179–196 (aggregation, rigid-body modes).
[ToselliWidlund2005] A. Toselli, O. Widlund, *Domain Decomposition Methods*, Springer (2005) ch. 2–3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numba import njit

from ...common.errors import ConvergenceError, ModelInputError
from ..core.boundary import Boundary
from .newton import newton
from .newton_strategies import Evaluation, RateRule, ResidualDecrease
from .problem import ContinuumProblem


@njit(cache=True)
def _greedy_colouring(ptr, idx):
    """Greedy distance-1 colouring of the graph in CSR (ptr, idx); returns (N,) colours 0..."""
    n = ptr.shape[0] - 1
    colour = np.full(n, -1, dtype=np.int64)
    mark = np.full(n + 1, -1, dtype=np.int64)
    for a in range(n):
        for p in range(ptr[a], ptr[a + 1]):
            c = colour[idx[p]]
            if c >= 0:
                mark[c] = a
        c = 0
        while mark[c] == a:
            c += 1
        colour[a] = c
    return colour


def colour_blocks(pattern: sp.csr_matrix) -> np.ndarray:
    """Colours of the particles (columns of the block pattern) such that no row sees two of one colour."""
    pattern = sp.csr_matrix(pattern)
    conflict = (pattern.T @ pattern).tocsr()
    conflict.sort_indices()
    return _greedy_colouring(conflict.indptr.astype(np.int64), conflict.indices.astype(np.int64))


class FDJacobian:
    """Coloured finite-difference Jacobian of ``model.internal_forces`` on its block pattern."""

    def __init__(self, model, rel_step: float = 1e-7):
        self.model = model
        self.k = model.dofs_per_node
        pat = sp.csr_matrix(model.block_pattern())
        pat.sort_indices()
        self.rows = np.repeat(np.arange(pat.shape[0]), np.diff(pat.indptr))
        self.cols = pat.indices.astype(np.int64)
        self.colour = colour_blocks(pat)
        self.n_colours = int(self.colour.max()) + 1
        ecol = self.colour[self.cols]
        self._order = np.argsort(ecol, kind="stable")
        self._start = np.searchsorted(ecol[self._order], np.arange(self.n_colours + 1))
        scale = getattr(model, "dof_scale", None)
        self.step = rel_step * (np.ones(self.k) if scale is None else np.asarray(scale(), dtype=float))
        k = self.k
        ii, jj = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
        self._coo_r = (self.rows[:, None, None] * k + ii[None]).ravel()
        self._coo_c = (self.cols[:, None, None] * k + jj[None]).ravel()

    @property
    def n_evaluations(self) -> int:
        return self.n_colours * self.k

    def __call__(self, q) -> sp.csc_matrix:
        """J = ∂f_int/∂q (n_dof × n_dof, CSC) at q; leaves the model's trial state at q."""
        k = self.k
        n = self.model.n_dof
        f0 = self.model.internal_forces(q)
        vals = np.zeros((self.rows.shape[0], k, k))
        qp = q.copy()
        for c in range(self.n_colours):
            ent = self._order[self._start[c] : self._start[c + 1]]
            blocks = np.flatnonzero(self.colour == c)
            for j in range(k):
                qp[blocks * k + j] += self.step[j]
                df = (self.model.internal_forces(qp) - f0) / self.step[j]
                qp[blocks * k + j] = q[blocks * k + j]
                vals[ent, :, j] = df.reshape(-1, k)[self.rows[ent]]
        self.model.internal_forces(q)
        return sp.csc_matrix((vals.ravel(), (self._coo_r, self._coo_c)), shape=(n, n))


class AnalyticJacobian:
    """The model's consistent tangent ``model.tangent(q)`` behind the call interface of :class:`FDJacobian`."""

    n_evaluations = 1  # one residual evaluation (at q) per tangent

    def __init__(self, model):
        self.model = model

    def __call__(self, q) -> sp.spmatrix:
        """J = ∂f_int/∂q (n_dof × n_dof) at q; leaves the model's trial state at q."""
        return self.model.tangent(q)


def block_diagonal(jac, k: int) -> np.ndarray:
    """(n, k, k) diagonal k×k blocks of the square sparse matrix ``jac`` (n·k DOFs, particle-major)."""
    n = jac.shape[0] // k
    out = np.zeros((n, k, k))
    base = np.arange(n) * k
    for i in range(k):
        for j in range(k):
            d = jac.diagonal(j - i)  # offset ≥ 0: d[r] = J[r, r + o]; offset < 0: d[c] = J[c − o, c]
            out[:, i, j] = d[base + (i if j >= i else j)]
    return out


class _DirectSolve:
    """SuperLU factorisation of J_ff; ``solve(b)`` returns J_ff⁻¹ b (the tolerance argument is ignored)."""

    def __init__(self, jff):
        try:
            self._lu = spla.splu(jff.tocsc())
        except RuntimeError as exc:  # exactly singular: a mechanism (unconstrained rigid mode)
            raise ConvergenceError(f"singular tangent ({exc}): is the body constrained against rigid motion?") from exc
        self.shape = jff.shape
        self.iterations: list[int] = []

    def solve(self, b, eta: float = 0.0):
        return self._lu.solve(b)


class _Restricted:
    """Rows ``rows`` and columns ``cols`` of the operator ``apply`` (full n_dof vectors), as ``A @ v``."""

    def __init__(self, apply, n_dof: int, rows, cols, sign: float = 1.0):
        self._apply, self._rows, self._cols, self._sign = apply, rows, cols, sign
        self._full = np.zeros(n_dof)
        self.shape = (rows.size, cols.size)

    def __matmul__(self, v):
        self._full[:] = 0.0
        self._full[self._cols] = np.ravel(v)
        return self._sign * self._apply(self._full)[self._rows]


class CoarseSpace:
    """Additive coarse correction P A_c⁻¹ Pᵀ on aggregates of particles (two-level preconditioner).

    Particles are grouped into cubic aggregates of ``size`` particle spacings; each aggregate contributes its
    rigid-body modes (translations and rotations about its centroid, restricted to the free DOFs and
    orthonormalised, rank-deficient ones dropped) as coarse basis vectors, the near-null space of elasticity
    that block Jacobi cannot reach [Vanek1996 (here unsmoothed); ToselliWidlund2005]. A_c = Pᵀ A P is
    factorised with SuperLU.

    a : (n_free × n_free) assembled operator A = −J_ff; x_ref : (N, dim) reference positions [m];
    spacing : particle spacing [m]; free : free DOF indices (particle-major, dim per particle); size : int.
    """

    def __init__(self, a, x_ref, spacing: float, free, size: int):
        x_ref = np.asarray(x_ref, dtype=float)
        n, dim = x_ref.shape
        cell = np.floor((x_ref - x_ref.min(axis=0)) / (size * spacing)).astype(np.int64)
        _, agg = np.unique(cell, axis=0, return_inverse=True)
        agg = agg.ravel()
        n_agg = int(agg.max()) + 1
        centre = np.zeros((n_agg, dim))
        np.add.at(centre, agg, x_ref)
        centre /= np.bincount(agg, minlength=n_agg)[:, None]
        r = x_ref - centre[agg]
        modes = _rigid_modes(r)  # (n, dim, m)
        is_free = np.zeros(n * dim, dtype=bool)
        is_free[free] = True
        free_pos = np.full(n * dim, -1, dtype=np.int64)
        free_pos[free] = np.arange(free.size)
        order = np.argsort(agg, kind="stable")
        bounds = np.searchsorted(agg[order], np.arange(n_agg + 1))
        rows, cols, vals = [], [], []
        n_col = 0
        for g in range(n_agg):
            members = order[bounds[g] : bounds[g + 1]]
            dofs = (members[:, None] * dim + np.arange(dim)).ravel()
            keep = is_free[dofs]
            if not keep.any():
                continue
            local = modes[members].reshape(-1, modes.shape[2])[keep]
            u, sv, _ = np.linalg.svd(local, full_matrices=False)
            rank = int(np.sum(sv > 1e-8 * sv[0])) if sv.size and sv[0] > 0 else 0
            if rank == 0:
                continue
            rows.append(np.repeat(free_pos[dofs[keep]], rank))
            cols.append(np.tile(np.arange(n_col, n_col + rank), keep.sum()))
            vals.append(u[:, :rank].ravel())
            n_col += rank
        self.p = sp.csr_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(free.size, n_col)
        )
        a_c = (self.p.T @ (a @ self.p)).tocsc()
        try:
            self._lu = spla.splu(a_c)
        except RuntimeError as exc:
            raise ConvergenceError(f"coarse space: singular coarse matrix ({exc})") from exc
        self.size = n_col

    def correct(self, v):
        """P A_c⁻¹ Pᵀ v."""
        return self.p @ self._lu.solve(self.p.T @ v)


def _rigid_modes(r) -> np.ndarray:
    """(n, dim, m) rigid-body modes at offsets r (n, dim) [m]: dim translations, then rotations (3-D: 3, 2-D: 1)."""
    n, dim = r.shape
    rot = {1: [], 2: [[(0, 1, -1.0), (1, 0, 1.0)]], 3: [[(1, 2, -1.0), (2, 1, 1.0)], [(0, 2, 1.0), (2, 0, -1.0)],
                                                       [(0, 1, -1.0), (1, 0, 1.0)]]}[dim]  # fmt: skip
    out = np.zeros((n, dim, dim + len(rot)))
    for i in range(dim):
        out[:, i, i] = 1.0
    for m, terms in enumerate(rot):
        for comp, coord, sign in terms:  # u_comp = sign · r_coord: ω × r for ω along one axis
            out[:, comp, dim + m] = sign * r[:, coord]
    return out


class _KrylovSolve:
    """J_ff dq = b by preconditioned BiCGSTAB or CG on A = −J_ff (block-Jacobi preconditioner).

    apply : v ↦ J v on full n_dof vectors (an assembled matrix's product or the model's matrix-free operator);
    blocks : (n, k, k) diagonal blocks of J; free : free DOF indices.
    """

    def __init__(self, apply, blocks, free, method: str, max_iter: int, coarse=None):
        n, k = blocks.shape[0], blocks.shape[1]
        self.shape = (free.size, free.size)
        if sp.issparse(apply):  # −J_ff assembled
            self._a = apply
        else:
            a = _Restricted(apply, n * k, free, free, sign=-1.0)
            self._a = spla.LinearOperator(self.shape, matvec=a.__matmul__, dtype=float)
        self._coarse = coarse
        blocks = -blocks
        fixed = np.ones(n * k, dtype=bool)
        fixed[free] = False
        fixed = fixed.reshape(n, k)
        # constrained DOFs of a partly fixed particle: decouple them (identity) so the inverse of the block is
        # the inverse of its free sub-block on the free DOFs
        blocks[np.broadcast_to(fixed[:, :, None], blocks.shape)] = 0.0
        blocks[np.broadcast_to(fixed[:, None, :], blocks.shape)] = 0.0
        ii = np.arange(k)
        blocks[:, ii, ii] += fixed
        try:
            self._binv = np.linalg.inv(blocks)
        except np.linalg.LinAlgError as exc:
            raise ConvergenceError(f"block-Jacobi preconditioner: a singular diagonal block ({exc})") from exc
        self._free, self._n, self._k = free, n, k
        self._method = spla.bicgstab if method == "bicgstab" else spla.cg
        self.method, self.max_iter = method, int(max_iter)
        self._full = np.zeros(n * k)
        self.pre = spla.LinearOperator(self.shape, matvec=self._precondition, dtype=float)
        self.iterations: list[int] = []

    def _precondition(self, v):
        v = np.ravel(v)
        self._full[self._free] = v
        y = np.einsum("aij,aj->ai", self._binv, self._full.reshape(self._n, self._k)).reshape(-1)[self._free]
        if self._coarse is not None:
            y += self._coarse.correct(v)
        return y

    def solve(self, b, eta: float):
        """dq with ‖J_ff dq − b‖ ≤ η ‖b‖; raises ConvergenceError if the Krylov method does not get there."""
        count = [0]

        def _count(_xk):
            count[0] += 1

        x, info = self._method(self._a, -b, rtol=eta, atol=0.0, maxiter=self.max_iter, M=self.pre, callback=_count)
        self.iterations.append(count[0])
        if info != 0:
            res = np.linalg.norm(self._a @ x + b) / max(np.linalg.norm(b), 1e-300)
            raise ConvergenceError(
                f"{self.method} did not reach the relative residual {eta:.1e} in {self.max_iter} iterations "
                f"(info = {info}, reached {res:.1e}); raise krylov_max_iter or use linear_solver='direct'"
            )
        return x


TANGENTS = ("auto", "analytic", "fd")
LINEAR_SOLVERS = ("direct", "bicgstab", "cg")
PRECONDITIONERS = ("jacobi", "two_level")


@dataclass
class StaticResult:
    """Outcome of one static solve."""

    converged: bool
    iterations: int
    residual: float  # ‖R_free‖₂ [N]
    reference: float  # the force norm the tolerance is relative to [N]
    factorisations: int
    reactions: np.ndarray  # (n_dof,) internal force on constrained DOFs, sign of the support's action [N]


_NEWTON_SEARCH = ResidualDecrease(floor=0.2)  # a Newton step is kept once shorter than 0.2 (a new tangent there)
_CHORD_SEARCH = ResidualDecrease()


class _StraightPath:
    """q(α) = q + α Δq on the free DOFs."""

    def __init__(self, q, dq, free):
        self.q, self.dq, self.free = q, dq, free

    def at(self, alpha):
        qt = self.q.copy()
        qt[self.free] += alpha * self.dq
        return qt


class _ContinuumNewton:
    """One static solve of :class:`StaticSolver` as a :class:`.newton.NewtonProblem` over the
    :class:`.problem.ContinuumProblem` ``problem``: the state is the DOF vector q (n_dof,) [m]; R = f_int(q) + λ f_ext
    on the free DOFs (``Forces.force``); a state whose forces the model refuses (:class:`ModelInputError`, e.g. an
    inverted deformation gradient) has status 1."""

    def __init__(self, solver, problem):
        self.solver, self.problem, self.free = solver, problem, problem.free
        self.ref = np.nan  # the force norm the tolerance of the last iterate is relative to [N]

    def evaluate(self, q, want_tangent=False):
        ev = self.problem.forces(q)
        if ev.status != 0:
            return Evaluation(None, ev.status, None, None, 0.0, np.nan, None, ev)
        return Evaluation(ev.force, 0, None, None, 0.0, self.problem.potential(q, ev), ev.detail, ev)

    def norm(self, res):
        return self.problem.norm(res)

    def tolerance(self, ev):
        s = self.solver
        self.ref = self.problem.reference(ev.forces)
        return s.rtol * self.ref + s.atol

    def record(self, ev, rnorm, tol, renew):
        self.solver.history.append((rnorm, self.ref, renew))

    def valid(self, ev, rnorm):
        return True

    def factorise(self, q, ev):
        self.solver._factorise(self.problem, q)
        return self.solver._lu, ev

    def direction(self, factor, ev, q, fresh, rnorm, tol):
        return factor.solve(-ev.res, min(0.1, 0.5 * tol / rnorm)), 0.0

    def path(self, q, dq, fresh):
        return _StraightPath(q, dq, self.free)

    def accepted(self, alpha, fresh, rate):
        pass


def _valid(problem, ev):
    """``ev``, or the :class:`ModelInputError` with which ``problem`` refused its state raised."""
    if ev.status != 0:
        raise problem.failure
    return ev


class StaticSolver:
    """Newton solver for static equilibrium of ``model`` under ``boundary`` (module docstring).

    Parameters
    ----------
    model : a model with the solver interface of :class:`..solid.tlsph.TLSPHSolid`
    boundary : Boundary — constraints and external forces
    rtol, atol : relative tolerance [-], absolute tolerance [N]
    max_iter : Newton iterations per solve
    slow_rate : refactorise when ‖R_new‖/‖R_old‖ exceeds this with an old factorisation, in (0, 1)
        (:class:`.newton_strategies.RateRule`)
    tangent : "auto" (analytic if the model has ``tangent(q)``), "analytic" or "fd" (module docstring)
    linear_solver : "direct" (SuperLU), "bicgstab" or "cg" (block-Jacobi preconditioned Krylov)
    krylov_max_iter : iteration limit of one Krylov solve
    preconditioner : "jacobi" (block Jacobi, matrix-free if the model allows) or "two_level" (block Jacobi plus
        the rigid-body modes of particle aggregates, :class:`CoarseSpace`; needs the assembled tangent)
    aggregate_size : aggregate edge of the two-level coarse space [particle spacings]
    """

    def __init__(self, model, boundary: Boundary, *, rtol: float = 1e-8, atol: float = 0.0, max_iter: int = 40,
                 slow_rate: float = 0.25, tangent: str = "auto", linear_solver: str = "direct",
                 krylov_max_iter: int = 20_000, preconditioner: str = "jacobi", aggregate_size: int = 4):  # fmt: skip
        if boundary.n * boundary.k != model.n_dof:
            raise ModelInputError(f"boundary has {boundary.n}×{boundary.k} DOFs, model {model.n_dof}")
        if not rtol > 0:
            raise ModelInputError(f"rtol must be positive, got {rtol!r}")
        if tangent not in TANGENTS:
            raise ModelInputError(f"tangent = {tangent!r}: expected one of {list(TANGENTS)}")
        if linear_solver not in LINEAR_SOLVERS:
            raise ModelInputError(f"linear_solver = {linear_solver!r}: expected one of {list(LINEAR_SOLVERS)}")
        if not krylov_max_iter >= 1:
            raise ModelInputError(f"krylov_max_iter must be ≥ 1, got {krylov_max_iter!r}")
        if preconditioner not in PRECONDITIONERS:
            raise ModelInputError(f"preconditioner = {preconditioner!r}: expected one of {list(PRECONDITIONERS)}")
        if preconditioner == "two_level":
            if linear_solver == "direct":
                raise ModelInputError("preconditioner = 'two_level' needs linear_solver = 'bicgstab' or 'cg'")
            if getattr(model, "x_ref", None) is None or getattr(model, "spacing", None) is None:
                raise ModelInputError(f"preconditioner = 'two_level': {type(model).__name__} has no x_ref/spacing")
            if not (isinstance(aggregate_size, int) and aggregate_size >= 1):
                raise ModelInputError(f"aggregate_size must be an integer ≥ 1 (particles), got {aggregate_size!r}")
        has_tangent = callable(getattr(model, "tangent", None))
        if tangent == "analytic" and not has_tangent:
            raise ModelInputError(f"tangent = 'analytic': {type(model).__name__} has no tangent(q); use 'fd'")
        self.model = model
        self.boundary = boundary
        self.rtol, self.atol, self.max_iter, self.slow_rate = float(rtol), float(atol), int(max_iter), slow_rate
        self.chord_policy = RateRule(slow_rate)
        self.tangent = "analytic" if (tangent == "auto" and has_tangent) else ("fd" if tangent == "auto" else tangent)
        self.jacobian = AnalyticJacobian(model) if self.tangent == "analytic" else FDJacobian(model)
        self.linear_solver, self.krylov_max_iter = linear_solver, int(krylov_max_iter)
        self.preconditioner, self.aggregate_size = preconditioner, aggregate_size
        self._lu = None
        self._jfc = None
        self.total_factorisations = 0
        # (‖R‖, reference, whether a new tangent is built at the iterate) per iteration
        self.history: list[tuple[float, float, bool]] = []

    def _factorise(self, problem, q):
        """Tangent J = ∂f_int/∂q of the :class:`.problem.ContinuumProblem` at q and its factorisation (direct) or
        preconditioner (Krylov); J_fc for the Dirichlet lift."""
        model, free, fixed = self.model, problem.free, problem.prescribed
        if self.linear_solver == "direct":
            jac = problem.stiffness(q).tocsr()
            rows = jac[free]
            self._jfc = rows[:, fixed].tocsr()
            self._lu = _DirectSolve(rows[:, free])
        elif self.preconditioner == "two_level":  # needs the assembled J_ff for the coarse matrix Pᵀ A P
            jac = problem.stiffness(q).tocsr()
            rows = jac[free]
            self._jfc = rows[:, fixed].tocsr()
            a = (-rows[:, free]).tocsr()
            coarse = CoarseSpace(a, model.x_ref, model.spacing, free, self.aggregate_size)
            blocks = block_diagonal(jac, model.dofs_per_node)
            self._lu = _KrylovSolve(a, blocks, free, self.linear_solver, self.krylov_max_iter, coarse)
        else:
            op = problem.stiffness_operator(q)  # matrix-free: a product costs about one residual evaluation
            if op is not None:
                apply, blocks = op.matvec, op.block_diagonal()
            else:
                jac = problem.stiffness(q).tocsr()
                apply, blocks = jac.__matmul__, block_diagonal(jac, model.dofs_per_node)
            self._jfc = _Restricted(apply, model.n_dof, free, fixed)
            self._lu = _KrylovSolve(apply, blocks, free, self.linear_solver, self.krylov_max_iter)
        self.total_factorisations += 1

    @property
    def krylov_iterations(self) -> list[int]:
        """Iterations of each Krylov solve with the current factorisation (empty for the direct solver)."""
        return [] if self._lu is None else list(self._lu.iterations)

    def _newton(self, problem, q, start, saved):
        """Newton iterations from the predicted state q with forces ``start`` (:func:`.newton.newton`, backtracking
        to a decrease of ‖R‖, a new tangent when a chord step contracts by less than ``slow_rate``); returns (q, its
        :class:`.problem.Forces`, iterations, ‖R‖, reference)."""
        adapter = _ContinuumNewton(self, problem)
        self.history = []
        factor = self._lu if (self._lu is not None and self._lu.shape[0] == problem.free.size) else None
        ev = Evaluation(start.force, 0, None, None, 0.0, problem.potential(q, start), start.detail, start)
        out = newton(adapter, q, ev, factor, self.max_iter, _NEWTON_SEARCH, _CHORD_SEARCH, self.chord_policy)
        self._lu = out.factor
        if out.converged:
            return out.state, out.ev.forces, out.iterations, out.rnorm, adapter.ref
        self.model.set_state(saved)
        if out.reason == "no descent":
            raise ConvergenceError(f"static solve: no descent along the Newton step at ‖R‖ = {out.rnorm:.3e} N")
        raise ConvergenceError(
            f"static solve did not converge in {self.max_iter} iterations: ‖R‖ = {out.rnorm:.3e} N "
            f"> {self.rtol:g} × {adapter.ref:.3e} N"
        )

    def solve(self, load_factor: float = 1.0) -> StaticResult:
        """Equilibrium under λ = ``load_factor`` times the boundary's loads and prescribed values."""
        model = self.model
        jacobian = None if self.tangent == "analytic" else self.jacobian  # None: the model's own tangent
        problem = ContinuumProblem(model, self.boundary, load_factor, jacobian)
        saved = model.get_state()
        free, fixed = problem.free, problem.prescribed
        q = model.q.copy()
        fact0 = self.total_factorisations
        # Predictor: the linearised response to the new loads and prescribed values, with the tangent of the
        # last converged state (so a prescribed increment does not start from a locally crushed trial state)
        try:
            ev = _valid(problem, problem.forces(q))
            if self._lu is None or self._lu.shape[0] != free.size:
                self._factorise(problem, q)
            dq_fixed = problem.value[fixed] - q[fixed]
            q[free] += self._lu.solve(-(ev.force + self._jfc @ dq_fixed), 0.05 * self.rtol)
            q[fixed] += dq_fixed
            ev = _valid(problem, problem.forces(q))
        except ModelInputError as exc:
            model.set_state(saved)
            raise ConvergenceError(f"static solve: predictor state invalid: {exc}") from exc
        except ConvergenceError:
            model.set_state(saved)
            raise
        try:
            q, ev, it, res, ref = self._newton(problem, q, ev, saved)
        except ConvergenceError:
            model.set_state(saved)  # a singular tangent or a failed Krylov solve inside the iteration
            raise
        except ModelInputError as exc:  # the tangent at an iterate met an invalid state (e.g. det F ≤ 0)
            model.set_state(saved)
            raise ConvergenceError(f"static solve: tangent state invalid: {exc}") from exc
        problem.commit(q, ev)
        reactions = np.zeros(model.n_dof)
        reactions[fixed] = -(ev.detail[fixed] + problem.f_ext[fixed])
        return StaticResult(True, it, float(res), float(ref), self.total_factorisations - fact0, reactions)
