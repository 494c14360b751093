"""The `static` equilibrium solver of the SPH shell (docs/theory/sph.md §5.3): Newton on the consistent tangent.

It finds (x, d) of the free particles with R(x, d) = f_int(x, d; ε_p,n) + f_spring − f_ext = 0, the plastic state
ε_p,n held at its committed value (backward-Euler return mapping: the trial state is a pure function of x, d);
:mod:`.shell_relax` finds the same equilibrium by kinetic damping (`relax`).

- :class:`NewtonSolver` (`static`): Newton on the consistent tangent of :mod:`..shell.discretisation` (plus a term's own
  tangent, e.g. the magnetic torsional spring), factorised by a banded Cholesky (the particles are numbered along
  the tape, so the tangent is a narrow band; two halves at once on two threads, :mod:`..shell.band`, each by LAPACK
  dpbtrf, whose band Cholesky does not parallelise by itself) and reused for chord steps while they cost less than
  a new one; the chord steps are corotated (each particle's residual turned into the frame of the factorised
  tangent, :func:`_corotation`). An increment starts from the lowest potential found along its predictor,
  with the membrane stretch of that state relaxed on the flat tape's membrane stiffness
  (:meth:`NewtonSolver._predicted_start`), and each Newton step follows a path whose membrane stretch is relaxed
  the same way (:class:`MembraneRelaxation`). A banded LU with partial pivoting (dgbtrf) where the tangent is
  not positive definite. Line search: to the stationary point of the incremental potential along the
  rotation-consistent path [Crisfield1991], or backtracking on the residual norm and the potential.
  There is no fill-reducing sparse Cholesky: on the tape's lattice (40 particles across at 100 µm, 6 DOFs each,
  2-ring tangent) METIS and AMD orderings give as many non-zeros in L as the band (2.8e7 and 2.7e7 against
  3.0e7, CHOLMOD 5.12), and CHOLMOD's supernodal factorisation took 5× longer than dpbtrf (BENCHMARKS.md).

The parts with alternatives are strategy objects that :class:`NewtonSolver` composes: the line search, the chord
policy and the predictor of :mod:`.newton_strategies`, and the shell's own :class:`PlainChords` /
:class:`CorotatedChords` and :class:`MembraneRelaxation` / :class:`NoMembraneRelaxation`. The solve sees the
discretisation through the :class:`.problem.ShellProblem` (the protocol of kinetic relaxation too), adapted to
:func:`.newton.newton` by :class:`_Problem`, whose evaluations are :class:`.newton_strategies.Evaluation` tuples.

Convergence: ‖R‖ ≤ rtol · max(‖f_ext‖, ‖f_int‖) + atol in the norm that divides the director rows (moments
[N·m]) by the thickness, so both parts are forces [N].

References
----------
[Crisfield1991] M. A. Crisfield, "Non-linear Finite Element Analysis of Solids and Structures", vol. 1, Wiley
    (1991): line searches on the energy along the Newton direction.
"""

from __future__ import annotations

import dataclasses
import time

import numba
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla
from numba import njit
from scipy.linalg import lapack

from ...common.errors import ConvergenceError
from ...common.threads import blas_limit
from ..shell.band import SplitBandCholesky, bandwidth
from .newton import newton
from .newton_strategies import (
    CostRule,
    EnergySearch,
    Evaluation,
    PlainPredictor,
    RateRule,
    ResidualBacktracking,
    SearchedPredictor,
)
from .problem import ShellProblem

LINE_SEARCHES = {"residual": ResidualBacktracking, "energy": EnergySearch}
CHORD_POLICIES = {"rate": RateRule, "cost": CostRule}
PREDICTORS = {"searched": SearchedPredictor, "plain": PlainPredictor}


@dataclasses.dataclass
class SolveStats:
    """What one equilibrium solve did: linear solves (Newton + chord), factorisations, chord steps, tangent and
    residual evaluations, times [s]."""

    iterations: int = 0
    factorisations: int = 0
    chord_iterations: int = 0
    tangents: int = 0
    residuals: int = 0
    residual: float = 0.0
    time_assemble: float = 0.0
    time_factorise: float = 0.0
    time_solve: float = 0.0
    time_residual: float = 0.0
    history: list = dataclasses.field(default_factory=list)
    residual_vector: np.ndarray = None
    internal_forces: np.ndarray = None  # (n, 6) internal forces at the solution [N, N·m]
    energy: float = 0.0  # incremental potential Π_n of the internal forces at the solution [J]


class PlainChords:
    """Chord steps solve with the factorised tangent as it is."""

    def frame(self, d_free):
        """What a new factorisation keeps of the state (unit directors d_free (n_free, 3)) for its chord steps."""
        return None

    def solve(self, factor, res, d_free):
        """K₀⁻¹ res for a chord step at the directors d_free (n_free, 3) on the factorisation K₀."""
        return factor.solve(res)


class CorotatedChords(PlainChords):
    """Chord steps on a corotated factorisation: Qᵀ K₀⁻¹ Q res, each particle's residual turned into the frame of
    the factorised tangent and the update back (Q: :func:`_corotation`; fewer factorisations on a twisting tape)."""

    def frame(self, d_free):
        return _unit_directors(d_free)

    def solve(self, factor, res, d_free):
        frame = getattr(factor, "frame", None)
        if frame is None:
            return factor.solve(res)
        axis, angle = _corotation(_unit_directors(d_free), frame)
        back = _rotate_blocks(np.ascontiguousarray(res).reshape(-1, 6), axis, angle)
        return _rotate_blocks(factor.solve(back.ravel()).reshape(-1, 6), axis, -angle).ravel()


class NoMembraneRelaxation:
    """The predicted start and the Newton steps' paths as they are."""

    def relax_start(self, problem, x, d, out, merit):
        """Displacements (n, 3) [m] of the predicted start (x, d), whose evaluation is ``out`` and potential
        ``merit`` [J]."""
        return x

    def relax_path(self, problem, path):
        """Add to a Newton step's path a second-order term (nothing here)."""


class MembraneRelaxation(NoMembraneRelaxation):
    """Relax the in-plane stretch of the predicted start and along each Newton step's path with the flat tape's
    membrane stiffness (:class:`_MembraneRelaxation`, built on first use: one tangent and one factorisation).

    The start: its in-plane residual is relaxed by one step, kept where that lowers the incremental potential.
    The path: a Newton step of the flat or lightly twisted tape is a twist without the in-plane displacements that
    relieve the edges' axial stretch ½ y² θ′² (the trapeze effect), so the incremental potential along it rises as
    θ′⁴ and the line search stops early: the first step of the seed tape stopped at θ = 0.026 rad against 0.094 at
    equilibrium. That stretch is quadratic in the step length α, and so is its linear membrane response: the path
    becomes x(α) = x + α Δx + α² (c_rot + c_m), c_m = −K_mm⁻¹ R_xy(x(1)) the relaxation of the full step's in-plane
    residual (one residual and one membrane solve per Newton step). On the membrane-relaxed path the same first
    step reaches θ = 0.073 rad; the seed's first increment takes 3 factorisations instead of 5 (BENCHMARKS.md
    "Tape shell").
    """

    def __init__(self, disc):
        self.disc = disc
        self._step = None

    @property
    def step(self):
        """The flat tape's membrane relaxation (:class:`_MembraneRelaxation`)."""
        if self._step is None:
            self._step = _MembraneRelaxation(self.disc)
        return self._step

    def relax_start(self, problem, x, d, out, merit):
        xt = self.step.relax(x, out.res)
        out = problem.evaluate((xt, d))
        if out.status == 0 and out.merit < merit:
            problem.stats.history.append(("membrane", 1.0))
            return xt
        return x

    def relax_path(self, problem, path):
        xt, dt_ = path.at(1.0)
        out = problem.evaluate((xt, dt_))
        if out.status != 0 or not np.isfinite(out.merit):
            return
        extra = self.step.relax(xt, out.res) - xt
        path.corr = extra if path.corr is None else path.corr + extra


class _Problem:
    """One equilibrium solve of the shell as a :class:`.newton.NewtonProblem` over the :class:`.problem.ShellProblem`
    ``problem`` (the discretisation at the committed plastic state, the loads, the added term ``extra``), with the
    unknown DOFs ``unk`` (the others held); the state is (x, d); counts into ``stats``."""

    def __init__(self, solver, problem, unk, stats):
        self.solver, self.problem, self.disc = solver, problem, problem.disc
        self.fx, self.extra, self.free = problem.fx, problem.extra, problem.particles
        self.unk, self.sliced, self.stats = unk, not np.all(unk), stats

    def evaluate(self, state, want_tangent=False):
        """The :class:`.newton_strategies.Evaluation` at the state (displacements xc, director changes dc), (n, 3)
        each: R = −``Forces.force`` over the free DOFs, the tangent sliced to the unknown DOFs."""
        stats, problem = self.stats, self.problem
        t0 = time.perf_counter()
        if want_tangent:
            ev, k = problem.tangent(state)
            stats.time_assemble += time.perf_counter() - t0
            stats.tangents += 1
        else:
            ev, k = problem.forces(state), None
            stats.time_residual += time.perf_counter() - t0
            stats.residuals += 1
        if k is not None and self.sliced:
            k = k.tocsr()[self.unk][:, self.unk]
        trial = ev.detail
        merit = problem.potential(state, ev)
        return Evaluation(-ev.force, ev.status, trial.points, k, trial.fint, merit, (trial.internal, trial.energy), ev)

    def norm(self, res):
        """‖res‖ over the unknown DOFs, moment rows divided by the thickness [N] (res: (6 n_free,))."""
        return self.solver._norm_sub(res[self.unk], self.unk)

    def tolerance(self, ev):
        return self.solver.rtol * self.problem.reference(ev.forces) + self.solver.atol

    def record(self, ev, rnorm, tol, renew):
        self.stats.residual_vector = ev.res
        self.stats.residual = rnorm
        self.stats.history.append((rnorm, tol))

    def valid(self, ev, rnorm):
        return ev.status == 0 and np.isfinite(rnorm)

    def factorise(self, state, ev):
        if ev.k is None:
            ev = self.evaluate(state, True)
        factor = self.solver._factorise(ev.k, state[1], self.sliced, self.stats)
        return factor, ev._replace(k=None)

    def direction(self, factor, ev, state, fresh, rnorm, tol):
        unk, sliced = self.unk, self.sliced
        t2 = time.perf_counter()
        res_u = ev.res[unk] if sliced else ev.res
        du = np.zeros(unk.size)
        if fresh or sliced:
            du[unk] = -factor.solve(res_u)
        else:
            du[unk] = -self.solver.chords.solve(factor, res_u, state[1][self.free])
        self.stats.time_solve += time.perf_counter() - t2
        return du.reshape(-1, 6), float(np.sum(res_u * du[unk]))

    def path(self, state, direction, fresh):
        path = self.solver._path(state[0], state[1], direction, self.unk, self.sliced)
        if fresh and not self.sliced:
            self.solver.membrane.relax_path(self, path)
        return path

    def accepted(self, alpha, fresh, rate):
        if fresh:
            self.stats.history.append(("alpha", alpha))
        else:
            self.stats.chord_iterations += 1
            self.stats.history.append(("chord", rate))


class _ChordTrial:
    """The full chord step, accepted where it lowers ‖R‖ (no line search: a poor chord direction gets a new
    tangent instead)."""

    def search(self, problem, path, slope, merit, rnorm):
        state = path.at(1.0)
        trial = problem.evaluate(state)
        rn_t = problem.norm(trial.res)
        if trial.status == 0 and np.isfinite(rn_t) and rn_t < rnorm:
            return 1.0, state, trial, rn_t
        return None


class NewtonSolver:
    """Newton–Raphson with chord steps on a banded Cholesky factorisation (see module docstring).

    Each factorisation of the tangent K(x) is used for a full Newton step and then for chord steps
    x ← x − K(x_0)⁻¹ R(x) while the chord policy keeps it (:class:`.newton_strategies.RateRule`: while they contract
    the residual by at least its rate per step); a chord step the policy rejects triggers a new tangent at the
    current iterate, one that does not decrease the residual is discarded and replaced by a fresh Newton step. A
    chord step costs a residual and two triangular solves, about a sixth of a tangent assembly and factorisation,
    and it removes what a full step of a rotating shell leaves behind: the second-order membrane stretch of a
    linearised rotation, which the (nearly linear) membrane part of any nearby tangent resolves in one step.

    The parts with alternatives are strategy objects, chosen here (:mod:`.newton_strategies`; ``LINE_SEARCHES``,
    ``CHORD_POLICIES`` and ``PREDICTORS`` map :class:`..shell.model.ShellConfig`'s names to them).

    Parameters
    ----------
    disc : :class:`..shell.discretisation.ShellDiscretisation`
    rtol : float — relative residual tolerance [-]
    atol : float — absolute residual tolerance [N]
    max_iter : int — linear solves (Newton and chord steps) per equilibrium solve
    line_search : the line search of a Newton step (default :class:`.newton_strategies.ResidualBacktracking`;
        :class:`.newton_strategies.EnergySearch`)
    chord_policy : when a chord iteration gets a new tangent (default :class:`.newton_strategies.RateRule` at 0.25;
        :class:`.newton_strategies.CostRule`)
    chords : how a chord step solves (default :class:`PlainChords`; :class:`CorotatedChords`)
    predictor : how a solve given a predictor starts (default :class:`.newton_strategies.SearchedPredictor`;
        :class:`.newton_strategies.PlainPredictor`)
    membrane : relaxation of the predicted start and of each Newton step's path (default
        :class:`MembraneRelaxation`; :class:`NoMembraneRelaxation`)
    """

    def __init__(
        self,
        disc,
        rtol=1e-8,
        atol=None,
        max_iter=40,
        line_search=None,
        chord_policy=None,
        chords=None,
        predictor=None,
        membrane=None,
    ):
        self.disc = disc
        self.line_search = ResidualBacktracking() if line_search is None else line_search
        self.chord_policy = RateRule() if chord_policy is None else chord_policy
        self.chords = PlainChords() if chords is None else chords
        self.predictor = SearchedPredictor() if predictor is None else predictor
        self.membrane = MembraneRelaxation(disc) if membrane is None else membrane
        self.rtol = float(rtol)
        mat = disc.mat
        # default absolute floor: a force of 1e-12 of E·t·dx (round-off level of the internal forces)
        self.atol = float(atol) if atol is not None else 1e-12 * mat[0] * disc.thickness * np.sqrt(disc.area.max())
        self.max_iter = int(max_iter)
        self._factor = None
        self._workspace = {}
        self._rotation = None
        free = disc.free_ids
        self._dof_scale = np.tile(np.r_[np.ones(3), np.full(3, 1.0 / disc.thickness)], free.size)

    @property
    def rotation(self):
        """The second-order rotation correction of this discretisation (:class:`_RotationCorrection`, built once)."""
        if self._rotation is None:
            self._rotation = _RotationCorrection(self.disc)
        return self._rotation

    def reset(self):
        """Forget the stored factorisation."""
        self._factor = None

    def _norm(self, vec):
        return _norm2(vec * self._dof_scale)

    def _norm_sub(self, vec, unk):
        return _norm2(vec * self._dof_scale[unk])

    def solve(
        self, x, d, ep_old, f_ext, extra=None, held=None, refactorise=True, predictor=None, t=None, dt=None, start=None
    ):
        """Equilibrium from the start (x, d) (n, 3) under f_ext (n, 3) [N]; returns (x, d, point_state, stats).

        held : optional bool mask over the free DOFs (6 per free particle: x, y, z, d_x, d_y, d_z) whose values
        stay as given in (x, d) — prescribed displacements or rotations; their reactions are
        ``stats.residual_vector[held]`` [N, N·m].

        extra : optional callable (x, d, want_tangent) → (r (n, 6), K over the free DOFs or None, energy [J]): an
        added conservative term (e.g. the torsional spring), in the residual, the tangent and the line search.
        predictor : optional guess of the increment: a callable σ → (du, dw) (n, 3) each, the guess scaled by σ
        along its path (e.g. the previous increment continued as a rotation), or the pair (du, dw) (scaled
        linearly); the start is chosen on it by the predictor strategy (:meth:`_predicted_start`)
        start : optional (internal forces (n, 6), energy [J]) of ``disc.forces`` at the given (x, d) (saves an
        evaluation the caller has made anyway)
        refactorise : start from a tangent at the given state (the result is then a function of the inputs alone,
        which makes a repeated step bit-identical); False starts with chord steps on the factorisation an earlier
        solve left (faster on a smooth load history).
        Raises ConvergenceError (inputs untouched) when Newton fails.
        """
        disc = self.disc
        if refactorise:
            self._factor = None
        free = disc.free_ids
        x = x.copy()
        d = d.copy()
        stats = SolveStats()
        unk = np.ones(6 * free.size, dtype=bool) if held is None else ~np.asarray(held, dtype=bool)
        if unk.shape != (6 * free.size,):
            raise ValueError(f"held must be a mask of the {6 * free.size} free DOFs, got shape {unk.shape}")
        problem = _Problem(self, ShellProblem(disc, ep_old, f_ext, extra, euclid=_norm2), unk, stats)
        self.line_search.start_solve()
        if predictor is not None:
            x, d = self._predicted_start(problem, x, d, predictor, start)
        factor = self._factor if (self._factor is not None and self._factor.shape[0] == int(unk.sum())) else None
        ev = problem.evaluate((x, d), factor is None)
        out = newton(problem, (x, d), ev, factor, self.max_iter, self.line_search, _ChordTrial(), self.chord_policy)
        stats.iterations = out.iterations
        if out.converged:
            self._factor = out.factor
            stats.internal_forces, stats.energy = out.ev.internal
            return out.state[0], out.state[1], out.ev.pts, stats
        raise ConvergenceError(
            f"shell static solve did not converge: |R| = {stats.residual:.3e} after {stats.iterations} linear "
            f"solves ({stats.factorisations} factorisations; tolerance {self.rtol:g} relative)",
            t=t,
            dt=dt,
        )

    def _factorise(self, k, d, sliced, stats):
        """The factorisation of the tangent k at the directors d (:func:`_factorise`), with its chord frame."""
        t1 = time.perf_counter()
        factor = _factorise(k, self._workspace)
        factor.frame = None if sliced else self.chords.frame(d[self.disc.free_ids])
        stats.factorisations += 1
        stats.time_factorise += time.perf_counter() - t1
        return factor

    def _predicted_start(self, problem, x, d, predictor, start):
        """The start of an increment from its predictor: the state the predictor strategy keeps on the path
        σ ↦ (x, d) + p(σ) (:class:`.newton_strategies.SearchedPredictor`), its membrane stretch then relaxed by the
        membrane strategy (:class:`MembraneRelaxation`).

        ``predictor``: a callable σ → (du, dw) (n, 3) each, or the pair (du, dw) scaled linearly.
        """
        free = self.disc.free_ids
        path = predictor if callable(predictor) else (lambda s: (s * predictor[0], s * predictor[1]))
        if start is not None and problem.extra is None:
            merit0 = start[1] - float(np.sum(problem.fx[:, :3] * x))
            res0 = (start[0] - problem.fx)[free].ravel()
        else:
            ev0 = problem.evaluate((x, d))
            res0, merit0 = ev0.res, ev0.merit
        merit, x, d, sigma, out = self.predictor.start(problem, x, d, path, res0, merit0)
        if sigma is None:
            return x, d
        problem.stats.history.append(("predictor", sigma))
        if not problem.sliced:
            x = self.membrane.relax_start(problem, x, d, out, merit)
        return x, d

    def _path(self, x, d, du, unk, sliced):
        """The update path α ↦ (x, d)(α) of the direction du (:class:`_UpdatePath`)."""
        return _UpdatePath(self, x, d, du, unk, sliced)


def _spd_factor(a):
    """A factorisation with ``solve`` of the sparse symmetric matrix ``a``: the band Cholesky where it is positive
    definite (the particles are numbered along the tape: 1 ms a solve at 100 µm against SuperLU's 6 ms, and 10 ms
    to factorise against 0.5 s), else SuperLU; None where ``a`` is singular (a strip without clamps)."""
    try:
        return SplitBandCholesky(a.tocsr(), threads=1)
    except np.linalg.LinAlgError:
        pass
    try:
        return sla.splu(a.tocsc())
    except RuntimeError:
        return None


class _MembraneRelaxation:
    """One step on the in-plane (membrane) residual with the flat tape's membrane stiffness, out of plane held.

    A predicted state of the twisting tape carries the trapeze effect's axial stretch of the edges without the
    in-plane displacements that relieve it: its residual is ~90 % axial force in the edge rows (BENCHMARKS.md
    "Tape shell"). A Newton step from there linearises about an overstressed membrane, whose geometric
    stiffness misleads the twist, and the chord steps after it contract at 0.1–0.9. The step
    Δu_xy = −K_mm⁻¹ R_xy, K_mm the elastic in-plane stiffness of the flat tape over the free particles' x, y
    (factorised once by SuperLU), relaxes that stretch at the cost of one residual; the solver keeps it where it
    lowers the incremental potential. On the seed tape it saves 3 of 20 factorisations at 250 µm and 4 of 20 at
    100 µm over the benchmark's history (the Newton step after it lowers the residual 30–100×, not 4–10×).
    """

    def __init__(self, disc):
        _, ep, _, _ = disc.new_point_arrays()
        zero = np.zeros((disc.n, 3))
        k = ShellProblem(disc, ep, zero).tangent((zero, zero))[1].tocsr()
        mask = np.zeros(k.shape[0], dtype=bool)
        mask[0::6] = True
        mask[1::6] = True
        self.mask = mask
        self.free = disc.free_ids
        self.lu = _spd_factor(k[mask][:, mask])

    def relax(self, x, res):
        """Displacements x (n, 3) [m] moved in plane by −K_mm⁻¹ R_xy for the residual res (6 n_free,) [N]."""
        if self.lu is None:
            return x
        step = -self.lu.solve(res[self.mask]).reshape(-1, 2)
        out = x.copy()
        out[self.free, :2] += step
        return out


class _UpdatePath:
    """The rotation-consistent update of a direction du as a function of the step length α.

    Positions x(α) = x + α Δx + α² c (c: the second-order rotation correction of the full step,
    :class:`_RotationCorrection`; it is quadratic in the rotation, so computed once per direction), directors
    d(α) = d + α Δd − α² q d (:func:`_update_directors`). ``slope(res, α)`` is dΠ/dα = R · dp/dα over the
    unknown DOFs, the derivative of the incremental potential along the path.
    """

    def __init__(self, solver, x, d, du, unk, sliced):
        free = solver.disc.free_ids
        self.free, self.x, self.d, self.du, self.unk, self.sliced = free, x, d, du, unk, sliced
        self.corr = None if sliced else solver.rotation(x, d, du)
        dvec = d[free].copy()
        dvec[:, 2] += 1.0
        dw = du[:, 3:]
        d2 = np.einsum("ni,ni->n", dvec, dvec)
        perp = dw - (np.einsum("ni,ni->n", dw, dvec) / d2)[:, None] * dvec
        self.q = 0.5 * np.einsum("ni,ni->n", perp, perp) / d2
        self.dvec = dvec
        self.keep = ~unk.reshape(-1, 6)[:, 3:] if sliced else None

    def at(self, alpha):
        """(x, d)(α) (n, 3) each."""
        free, du = self.free, self.du
        xt = self.x.copy()
        xt[free] += alpha * du[:, :3]
        if self.corr is not None:
            xt += self.corr if alpha == 1.0 else (alpha * alpha) * self.corr
        dt_ = self.d.copy()
        dt_[free] += alpha * du[:, 3:] - ((alpha * alpha) * self.q)[:, None] * self.dvec
        if self.sliced:
            dt_[free] = np.where(self.keep, self.d[free], dt_[free])
        return xt, dt_

    def slope(self, res, alpha):
        """dΠ/dα at α from the residual res (6 n_free,) there [J]."""
        der = self.du.copy()
        if self.corr is not None:
            der[:, :3] += 2.0 * alpha * self.corr[self.free]
        der[:, 3:] -= (2.0 * alpha * self.q)[:, None] * self.dvec
        der = der.ravel()
        if self.sliced:
            der[~self.unk] = 0.0
        return float(np.sum(res * der))


class _RotationCorrection:
    """Second-order position correction of a linearised update that rotates the particles' neighbourhoods.

    A Newton update u ← u + Δu moves the particles along the tangents of their rotations: a pair a–b whose
    neighbourhood turns by the small rotation vector ω (read from the director update, ω = d × Δd/|d|²) ends up
    with its bond x_b − x_a lengthened at second order, by ½ ω × (ω × (x_b − x_a)) short of the rotated bond.
    Against the stiff membrane that parasitic stretch raises the residual by orders of magnitude after a step of a
    twisting tape (BENCHMARKS.md, "Tape shell"). The correction c is the least-squares field that adds the missing
    second-order part to every bond,

        min Σ_ab w_ab |c_b − c_a − ½ ω̄_ab × (ω̄_ab × (x_b − x_a))|²,   ω̄_ab = ½(ω_a + ω_b),   c = 0 on clamps,

    i.e. L c = −Σ_b w_ab s_ab with the weighted graph Laplacian L of the stencil (factorised once). It changes an
    update of size ε by O(ε²), so Newton's quadratic convergence stays; a rigid rotation about any axis is
    corrected exactly to second order.
    """

    def __init__(self, disc):
        owner, idx, wab = disc.owner, disc.idx, disc.wab
        pair = owner != idx
        n = disc.n
        adj = sp.csr_matrix((wab[pair], (owner[pair], idx[pair])), shape=(n, n))
        adj = (0.5 * (adj + adj.T)).tocoo()
        self.a, self.b, self.w = adj.row, adj.col, adj.data
        lap = sp.diags(np.bincount(self.a, weights=self.w, minlength=n)) - adj.tocsr()
        self.free = disc.free_ids
        self.X = disc.X
        self.lu = _spd_factor(lap.tocsr()[self.free][:, self.free])

    def __call__(self, u, w, du):
        """Correction (n, 3) [m] for the update du (n_free, 6) from displacements u and director changes w."""
        free = self.free
        d = w[free].copy()
        d[:, 2] += 1.0
        omega = np.zeros((u.shape[0], 3))
        omega[free] = _rotation_vectors(d, np.ascontiguousarray(du[:, 3:]))
        return self.field(u, omega)

    def field(self, u, omega):
        """Correction (n, 3) [m] for the rotation vectors omega (n, 3) [rad] at displacements u (n, 3) [m]."""
        rhs = np.zeros((u.shape[0], 3))
        _rotation_rhs(self.a, self.b, self.w, self.X, np.ascontiguousarray(u), np.ascontiguousarray(omega), rhs)
        out = np.zeros_like(rhs)
        if self.lu is not None:  # None: a strip without clamps, whose Laplacian is singular (no correction)
            out[self.free] = self.lu.solve(np.ascontiguousarray(rhs[self.free]))
        return out


@njit(cache=True)
def _rotation_rhs(a, b, w, X, u, omega, rhs):
    """rhs_a −= Σ_b w_ab s_ab, s_ab = ½ ω̄ × (ω̄ × (x_b − x_a)), ω̄ = ½(ω_a + ω_b) (pairs in the given order)."""
    bond = np.empty(3)
    om = np.empty(3)
    for p in range(a.size):
        i, j = a[p], b[p]
        for k in range(3):
            bond[k] = u[j, k] - u[i, k]
            om[k] = 0.5 * (omega[i, k] + omega[j, k])
        bond[0] += X[j, 0] - X[i, 0]
        bond[1] += X[j, 1] - X[i, 1]
        # ω × (ω × v) = ω (ω·v) − v |ω|²
        ov = om[0] * bond[0] + om[1] * bond[1] + om[2] * bond[2]
        oo = om[0] * om[0] + om[1] * om[1] + om[2] * om[2]
        for k in range(3):
            rhs[i, k] -= w[p] * 0.5 * (om[k] * ov - bond[k] * oo)


def _norm2(v):
    """Euclidean norm by numpy's pairwise sum (not BLAS: its threads cost milliseconds on a loaded machine)."""
    return float(np.sqrt(np.sum(v * v)))


def _unit_directors(w):
    """Unit directors (n, 3) of the director changes w = d − ẑ (n, 3)."""
    d = w.copy()
    d[:, 2] += 1.0
    return d / np.linalg.norm(d, axis=1)[:, None]


@njit(cache=True)
def _corotation(d, d0):
    """Unit axes (n, 3) and angles (n,) [rad] of the smallest rotations Q_a taking the unit directors d to d0.

    A chord step solves with the tangent K₀ of an earlier iterate. Where the particles' neighbourhoods have turned
    since, K₀'s stiff directions (the membrane and the director stretch, ~12 (dx/t)² × the bending stiffness)
    no longer line up with the current ones, and a residual along a current stiff direction comes back amplified
    along a soft one. For a rigid rotation the tangent of the turned state is Q_aᵀ K₀ Q_a blockwise, so the chord
    step is taken as Qᵀ K₀⁻¹ Q R, each particle's six residual components (force, director moment) turned back into
    the frame of K₀, solved, and turned forward again.
    """
    n = d.shape[0]
    unit = np.zeros((n, 3))
    angle = np.empty(n)
    for a in range(n):
        x0 = d[a, 1] * d0[a, 2] - d[a, 2] * d0[a, 1]
        x1 = d[a, 2] * d0[a, 0] - d[a, 0] * d0[a, 2]
        x2 = d[a, 0] * d0[a, 1] - d[a, 1] * d0[a, 0]
        sin = np.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
        cos = d[a, 0] * d0[a, 0] + d[a, 1] * d0[a, 1] + d[a, 2] * d0[a, 2]
        if sin > 0.0:
            unit[a, 0], unit[a, 1], unit[a, 2] = x0 / sin, x1 / sin, x2 / sin
        angle[a] = np.arctan2(sin, cos)
    return unit, angle


@njit(cache=True)
def _rotate_blocks(v, axis, angle):
    """Rodrigues rotation of both 3-vectors of each row of v (n, 6) about the unit axes (n, 3) by angle (n,) [rad]:
    b cos φ + (k × b) sin φ + k (k·b)(1 − cos φ)."""
    out = np.empty_like(v)
    for a in range(v.shape[0]):
        c, sn = np.cos(angle[a]), np.sin(angle[a])
        k0, k1, k2 = axis[a, 0], axis[a, 1], axis[a, 2]
        for lo in (0, 3):
            b0, b1, b2 = v[a, lo], v[a, lo + 1], v[a, lo + 2]
            kb = (k0 * b0 + k1 * b1 + k2 * b2) * (1.0 - c)
            out[a, lo] = b0 * c + (k1 * b2 - k2 * b1) * sn + k0 * kb
            out[a, lo + 1] = b1 * c + (k2 * b0 - k0 * b2) * sn + k1 * kb
            out[a, lo + 2] = b2 * c + (k0 * b1 - k1 * b0) * sn + k2 * kb
    return out


@njit(cache=True)
def _rotation_vectors(d, dw):
    """ω = d × Δd / |d|² (n, 3) [rad]: the small rotations that turn the directors d (n, 3) by Δd (n, 3)."""
    out = np.empty_like(d)
    for a in range(d.shape[0]):
        d2 = d[a, 0] * d[a, 0] + d[a, 1] * d[a, 1] + d[a, 2] * d[a, 2]
        out[a, 0] = (d[a, 1] * dw[a, 2] - d[a, 2] * dw[a, 1]) / d2
        out[a, 1] = (d[a, 2] * dw[a, 0] - d[a, 0] * dw[a, 2]) / d2
        out[a, 2] = (d[a, 0] * dw[a, 1] - d[a, 1] * dw[a, 0]) / d2
    return out


def _update_directors(w, free, dw):
    """w + dw for the free particles, less the second-order stretch of the director, ½|dw_⊥|²/|d|² d.

    A linear update of a rotating director lengthens it by ½|dw_⊥|²; against the stiff director-stretch term
    that parasitic strain costs Newton iterations. Removing it changes the iterate only at second order, so
    Newton's quadratic convergence stays.
    """
    out = w.copy()
    d = w[free].copy()
    d[:, 2] += 1.0
    d2 = np.einsum("ni,ni->n", d, d)
    along = np.einsum("ni,ni->n", dw, d) / d2
    perp = dw - along[:, None] * d
    out[free] += dw - (0.5 * np.einsum("ni,ni->n", perp, perp) / d2)[:, None] * d
    return out


def _factorise(k, workspace=None):
    """Banded Cholesky of the scaled tangent; banded LU with partial pivoting where the tangent is not positive
    definite (a buckling or softening state); sparse LU if even that fails (a singular band).

    The band Cholesky is the two-way dissection of :class:`..shell.band.SplitBandCholesky` (its halves on two threads
    where numba has ≥ 2), each half on one BLAS thread: LAPACK's dpbtrf gains nothing from a second BLAS thread
    (measured: the same time and a bit-identical factor at 100 µm) and loses several times over on a loaded
    machine. ``workspace``: a dict in which the band
    storage is kept and reused by the next factorisation (which overwrites this one's factor: for a caller that
    keeps one factorisation alive at a time; 240 MB at 100 µm, whose fresh allocation costs page faults).
    """
    with blas_limit(1):
        try:
            return SplitBandCholesky(k, workspace, threads=numba.get_num_threads())
        except np.linalg.LinAlgError:
            pass
        try:
            return _BandLU(k)
        except np.linalg.LinAlgError:
            return _SparseLU(k)


@njit(cache=True)
def _gband_from_bsr(indptr, indices, data, scale, kd, ab):
    """General band (LAPACK dgbtrf storage with kl = ku = kd: ab[2 kd + i − j, j] = s_i K_ij s_j) of a BSR matrix."""
    bs = data.shape[1]
    for brow in range(indptr.size - 1):
        for p in range(indptr[brow], indptr[brow + 1]):
            bcol = indices[p]
            for j in range(bs):
                gj = bcol * bs + j
                sj = scale[gj]
                for i in range(bs):
                    gi = brow * bs + i
                    if abs(gi - gj) <= kd:
                        ab[2 * kd + gi - gj, gj] += scale[gi] * data[p, i, j] * sj


@njit(cache=True)
def _gband_from_csr(indptr, indices, data, scale, kd, ab):
    """As :func:`_gband_from_bsr` for a CSR matrix."""
    for i in range(indptr.size - 1):
        for p in range(indptr[i], indptr[i + 1]):
            j = indices[p]
            if abs(i - j) <= kd:
                ab[2 * kd + i - j, j] += scale[i] * data[p] * scale[j]


class _BandLU:
    """LU with partial pivoting (LAPACK dgbtrf) of the scaled tangent in general band storage: the fallback for
    tangents that are not positive definite. About twice the band Cholesky's cost and storage (kl = ku = kd
    plus kd rows of pivoting fill)."""

    def __init__(self, k):
        diag = np.abs(k.diagonal())
        diag[diag == 0] = 1.0
        self.scale = 1.0 / np.sqrt(diag)
        self.shape = k.shape
        kd = bandwidth(k)
        self.kd = kd
        ab = np.zeros((3 * kd + 1, k.shape[0]), order="F")
        if sp.isspmatrix_bsr(k) or isinstance(k, sp.bsr_array):
            _gband_from_bsr(k.indptr, k.indices, np.ascontiguousarray(k.data), self.scale, kd, ab)
        else:
            k = k.tocsr()
            _gband_from_csr(k.indptr, k.indices, k.data, self.scale, kd, ab)
        self.lu, self.piv, info = lapack.dgbtrf(ab, kd, kd, overwrite_ab=1)
        if info != 0:
            raise np.linalg.LinAlgError(f"tangent singular (dgbtrf info = {info})")

    def solve(self, rhs):
        sol, info = lapack.dgbtrs(self.lu, self.kd, self.kd, self.scale * rhs, self.piv)
        if info != 0:
            raise np.linalg.LinAlgError(f"dgbtrs info = {info}")
        return self.scale * sol


class _SparseLU:
    """Sparse LU (SuperLU) of the scaled tangent, for tangents that are not positive definite."""

    def __init__(self, k):
        diag = np.abs(k.diagonal())
        diag[diag == 0] = 1.0
        self.scale = 1.0 / np.sqrt(diag)
        self.shape = k.shape
        sm = sp.diags(self.scale)
        ks = (sm @ k @ sm).tocsc()
        self.lu = sla.splu(ks, permc_spec="MMD_AT_PLUS_A")

    def solve(self, rhs):
        return self.scale * self.lu.solve(self.scale * rhs)
