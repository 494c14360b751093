"""Equilibrium solvers of the SPH shell (DESIGN.md §4): `static` (Newton) and `relax` (kinetic damping).

Both find (x, d) of the free particles with R(x, d) = f_int(x, d; ε_p,n) + f_spring − f_ext = 0, the plastic state
ε_p,n held at its committed value (backward-Euler return mapping: the trial state is a pure function of x, d).

- :class:`NewtonSolver` (`static`): full Newton on the consistent tangent of :mod:`.shell` (plus a term's own
  tangent, e.g. the magnetic torsional spring), solved by a sparse direct LU (SuperLU, ``scipy.sparse.linalg.splu``)
  that is kept and reused as the preconditioner of GMRES on later iterations and steps while GMRES converges in
  a few iterations; it is refactorised otherwise. Backtracking line search on the residual norm.
- :func:`kinetic_relaxation` (`relax`): explicit pseudo-time integration with fictitious masses from the
  Gershgorin bound of the tangent (so Δt = 1 is stable), velocities zeroed at each kinetic-energy peak
  [Cundall1976; Barnes1999; sph_solid.md §2.2]. A cross-check of the Newton solver.

Convergence: ‖R‖ ≤ rtol · max(‖f_ext‖, ‖f_int‖) + atol in the norm that divides the director rows (moments
[N·m]) by the thickness, so both parts are forces [N].

References
----------
[Cundall1976] P. A. Cundall, "Explicit finite difference methods in geomechanics", Proc. 2nd Int. Conf. Numer.
    Methods Geomech. (1976).
[Barnes1999] M. R. Barnes, "Form finding and analysis of tension structures by dynamic relaxation", IJSS 14 (1999).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from ..common.errors import ConvergenceError


@dataclasses.dataclass
class SolveStats:
    """What one equilibrium solve did: iterations, factorisations, GMRES iterations, times [s]."""

    iterations: int = 0
    factorisations: int = 0
    krylov_iterations: int = 0
    residual: float = 0.0
    time_assemble: float = 0.0
    time_factorise: float = 0.0
    time_solve: float = 0.0
    time_residual: float = 0.0
    history: list = dataclasses.field(default_factory=list)
    residual_vector: np.ndarray = None


class NewtonSolver:
    """Newton–Raphson with a reused sparse LU (see module docstring).

    Parameters
    ----------
    disc : :class:`.shell.ShellDiscretisation`
    rtol : float — relative residual tolerance [-]
    atol : float — absolute residual tolerance [N]
    max_iter : int — Newton iterations per solve
    krylov_rtol : float — relative tolerance of the preconditioned GMRES correction [-]
    krylov_maxiter : int — GMRES iterations before the LU is refreshed
    """

    def __init__(self, disc, rtol=1e-8, atol=None, max_iter=40, krylov_rtol=1e-6, krylov_maxiter=25):
        self.disc = disc
        self.rtol = float(rtol)
        mat = disc.mat
        # default absolute floor: a force of 1e-12 of E·t·dx (round-off level of the internal forces)
        self.atol = float(atol) if atol is not None else 1e-12 * mat[0] * disc.thickness * np.sqrt(disc.area.max())
        self.max_iter = int(max_iter)
        self.krylov_rtol = float(krylov_rtol)
        self.krylov_maxiter = int(krylov_maxiter)
        self._lu = None
        free = disc.free_ids
        self._dof_scale = np.tile(np.r_[np.ones(3), np.full(3, 1.0 / disc.thickness)], free.size)

    def reset(self):
        """Forget the stored factorisation."""
        self._lu = None

    def _norm(self, vec):
        return float(np.linalg.norm(vec * self._dof_scale))

    def _norm_sub(self, vec, unk):
        return float(np.linalg.norm(vec * self._dof_scale[unk]))

    def _linear_solve(self, k, rhs, stats, fresh):
        t0 = time.perf_counter()
        if self._lu is not None and not fresh and self._lu.shape == k.shape:
            sol, its, ok = _gmres_right(k, rhs, self._lu.solve, self.krylov_rtol, self.krylov_maxiter)
            stats.krylov_iterations += its
            if ok:
                stats.time_solve += time.perf_counter() - t0
                return sol
        t1 = time.perf_counter()
        self._lu = None
        self._lu = _Factor(k)
        stats.factorisations += 1
        stats.time_factorise += time.perf_counter() - t1
        t2 = time.perf_counter()
        sol = self._lu.solve(rhs)
        stats.time_solve += time.perf_counter() - t2
        return sol

    def solve(self, x, d, ep_old, f_ext, extra=None, held=None, refactorise=True, predictor=None, t=None, dt=None):
        """Equilibrium from the start (x, d) (n, 3) under f_ext (n, 3) [N]; returns (x, d, point_state, stats).

        held : optional bool mask over the free DOFs (6 per free particle: x, y, z, d_x, d_y, d_z) whose values
        stay as given in (x, d) — prescribed displacements or rotations; their reactions are
        ``stats.residual_vector[held]`` [N, N·m].

        extra : optional callable (x, d, want_tangent) → (r (n, 6), K over the free DOFs or None, energy [J]): an
        added conservative term (e.g. the torsional spring), in the residual, the tangent and the line search.
        predictor : optional (du, dw) (n, 3) each, a guess of the increment (e.g. the previous one, scaled); used
        when it lowers the starting residual
        refactorise : factorise the tangent at the start (the result is then a function of the inputs alone, which
        makes a repeated step bit-identical); False reuses the factorisation of an earlier solve as GMRES
        preconditioner (faster on a smooth load history).
        Raises ConvergenceError (inputs untouched) when Newton fails.
        """
        disc = self.disc
        if refactorise:
            self._lu = None
        free = disc.free_ids
        x = x.copy()
        d = d.copy()
        stats = SolveStats()
        fx = np.zeros((disc.n, 6))
        fx[:, :3] = f_ext
        fnorm = self._norm(fx[free].ravel())

        def residual(xc, dc, want_tangent):
            t0 = time.perf_counter()
            if want_tangent:
                r, energy, status, pts, k = disc.tangent(xc, dc, ep_old)
                stats.time_assemble += time.perf_counter() - t0
            else:
                r, energy, status, pts = disc.forces(xc, dc, ep_old)
                k = None
                stats.time_residual += time.perf_counter() - t0
            fint = self._norm(r[free].ravel())
            r = r - fx
            merit = energy - float(np.sum(fx[:, :3] * xc))
            if extra is not None:
                re, ke, ee = extra(xc, dc, want_tangent)
                r = r + re
                merit += ee
                if want_tangent and ke is not None:
                    k = (k.tocsr() + ke).tocsr()
            return r[free].ravel(), status, pts, k, fint, merit

        unk = np.ones(6 * free.size, dtype=bool) if held is None else ~np.asarray(held, dtype=bool)
        if unk.shape != (6 * free.size,):
            raise ValueError(f"held must be a mask of the {6 * free.size} free DOFs, got shape {unk.shape}")
        sliced = not np.all(unk)
        if predictor is not None:
            # start from the predicted state if its residual is smaller than that of the given one
            xp, dp = x + predictor[0], d + predictor[1]
            r0, st0, *_ = residual(x, d, False)
            rp, stp, *_ = residual(xp, dp, False)
            if stp == 0 and self._norm_sub(rp[unk], unk) < self._norm_sub(r0[unk], unk):
                x, d = xp, dp
                stats.history.append(("predictor", 1.0))
        res, status, pts, k, fint, merit = residual(x, d, True)
        fresh = False
        free_passes = 2
        for it in range(self.max_iter + 1):
            stats.residual_vector = res
            res_u = res[unk] if sliced else res
            k_u = k.tocsr()[unk][:, unk] if sliced else k
            rnorm = self._norm_sub(res_u, unk)
            tol = self.rtol * max(fnorm, fint) + self.atol
            stats.residual = rnorm
            stats.history.append((rnorm, tol))
            if status != 0 or not np.isfinite(rnorm):
                break
            if rnorm <= tol:
                return x, d, pts, stats
            if it == self.max_iter:
                break
            stats.iterations += 1
            du = np.zeros(unk.size)
            du[unk] = -self._linear_solve(k_u, res_u, stats, fresh)
            slope = float(np.dot(res_u, du[unk]))
            du = du.reshape(-1, 6)
            alpha = 1.0
            for _ in range(10):
                xt = x.copy()
                xt[free] += alpha * du[:, :3]
                dt_ = _update_directors(d, free, alpha * du[:, 3:])
                if sliced:
                    keep = ~unk.reshape(-1, 6)[:, 3:]
                    dt_[free] = np.where(keep, d[free], dt_[free])
                res_t, status_t, _, _, _, merit_t = residual(xt, dt_, False)
                rn_t = self._norm_sub(res_t[unk], unk)
                ok = status_t == 0 and np.isfinite(rn_t)
                # accept on a decrease of the residual, or an Armijo decrease of the potential along a descent step;
                # a full step that raises both is still taken twice per solve (non-monotone "watchdog": a linear
                # step of a rotating shell stretches it at second order, which the next iteration removes)
                if ok and (rn_t < rnorm or (slope < 0 and merit_t <= merit + 1e-4 * alpha * slope)):
                    break
                if ok and alpha == 1.0 and free_passes > 0 and rn_t < 1e4 * rnorm:
                    free_passes -= 1
                    break
                alpha *= 0.5
            else:
                if fresh:
                    break
                fresh = True  # the reused LU may have given a poor direction: refactorise and retry
                continue
            fresh = False
            stats.history.append(("alpha", alpha))
            x, d = xt, dt_
            res, status, pts, k, fint, merit = residual(x, d, True)
        raise ConvergenceError(
            f"shell static solve did not converge: |R| = {stats.residual:.3e} after {stats.iterations} Newton "
            f"iterations (tolerance {self.rtol:g} relative)",
            t=t,
            dt=dt,
        )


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


def _gmres_right(k, b, precond, rtol, maxiter):
    """Right-preconditioned GMRES from 0 (Saad, *Iterative Methods for Sparse Linear Systems* §9.3.2): the
    true residual ‖b − K x‖ ≤ rtol ‖b‖ is what is tested. Returns (x, iterations, converged)."""
    bnorm = float(np.linalg.norm(b))
    if bnorm == 0.0:
        return np.zeros_like(b), 0, True
    basis = [b / bnorm]
    zs = []
    hess = np.zeros((maxiter + 1, maxiter))
    rhs = np.zeros(maxiter + 1)
    rhs[0] = bnorm
    y = np.zeros(0)
    for j in range(maxiter):
        z = precond(basis[j])
        w = k @ z
        for i in range(j + 1):
            hess[i, j] = float(np.dot(w, basis[i]))
            w = w - hess[i, j] * basis[i]
        hess[j + 1, j] = float(np.linalg.norm(w))
        zs.append(z)
        y, *_ = np.linalg.lstsq(hess[: j + 2, : j + 1], rhs[: j + 2], rcond=None)
        res = float(np.linalg.norm(hess[: j + 2, : j + 1] @ y - rhs[: j + 2]))
        if res <= rtol * bnorm or hess[j + 1, j] <= 1e-300:
            x = np.column_stack(zs) @ y
            return x, j + 1, bool(np.all(np.isfinite(x)))
        basis.append(w / hess[j + 1, j])
    return np.column_stack(zs) @ y, maxiter, False


class _Factor:
    """Sparse LU of the symmetrically scaled tangent S K S, S = diag(|K_ii|^-½).

    The particles are numbered along the tape (p = i·ny + j), so the natural order is a narrow band; symmetric
    mode with diagonal pivots keeps the fill inside it. A tangent that is not positive definite enough for that
    falls back to threshold partial pivoting with a fill-reducing order. The scaling brings the position and
    director rows (stiffnesses 1e7 N/m against 1e-6 N·m) to one level, which keeps the solve accurate.
    """

    def __init__(self, k):
        diag = np.abs(k.diagonal())
        diag[diag == 0] = 1.0
        self.scale = 1.0 / np.sqrt(diag)
        self.shape = k.shape
        sm = sp.diags(self.scale)
        ks = (sm @ k @ sm).tocsc()
        try:
            self.lu = sla.splu(ks, permc_spec="NATURAL", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
        except RuntimeError:
            self.lu = sla.splu(ks, permc_spec="MMD_AT_PLUS_A")

    def solve(self, rhs):
        return self.scale * self.lu.solve(self.scale * rhs)


def kinetic_relaxation(disc, x, d, ep_old, f_ext, extra=None, rtol=1e-6, max_steps=200_000, t=None, dt=None):
    """Kinetic-damping dynamic relaxation to ‖R‖ ≤ rtol·max(‖f_ext‖, ‖f_int‖); returns (x, d, pts, stats).

    Fictitious masses m_i = ½ Σ_j |K_ij| (Gershgorin: the undamped central-difference scheme is then stable with
    Δt = 1), from the tangent at the start; at each peak of the kinetic energy the velocities are zeroed and the
    positions moved back by ½ v (the peak lies half a step behind) [Barnes1999].
    """
    free = disc.free_ids
    x = x.copy()
    d = d.copy()
    stats = SolveStats()
    fx = np.zeros((disc.n, 6))
    fx[:, :3] = f_ext
    scale = np.tile(np.r_[np.ones(3), np.full(3, 1.0 / disc.thickness)], free.size)

    def residual(xc, dc, want_tangent):
        if want_tangent:
            r, _, status, pts, k = disc.tangent(xc, dc, ep_old)
        else:
            r, _, status, pts = disc.forces(xc, dc, ep_old)
            k = None
        fint = float(np.linalg.norm(r[free].ravel() * scale))
        r = r - fx
        if extra is not None:
            re, ke, _ = extra(xc, dc, want_tangent)
            r = r + re
            if k is not None and ke is not None:
                k = k.tocsr() + ke
        return r[free].ravel(), status, pts, k, fint

    res, status, pts, k, fint = residual(x, d, True)
    mass = 0.5 * np.asarray(abs(sp.csr_matrix(k)).sum(axis=1)).ravel()
    mass = np.maximum(mass, 1e-30)
    fnorm = float(np.linalg.norm(fx[free].ravel() * scale))
    v = np.zeros_like(res)
    ke_old = 0.0
    for step in range(max_steps):
        rnorm = float(np.linalg.norm(res * scale))
        stats.residual = rnorm
        if status != 0 or not np.isfinite(rnorm):
            break
        if rnorm <= rtol * max(fnorm, fint) + 1e-300:
            stats.iterations = step
            return x, d, pts, stats
        v -= res / mass
        ke = float(0.5 * np.dot(mass, v * v))
        if ke < ke_old:
            # kinetic-energy peak passed: step back half a step and restart from rest
            back = -0.5 * v
            v[:] = 0.0
            ke = 0.0
            u = back.reshape(-1, 6)
        else:
            u = v.reshape(-1, 6)
        ke_old = ke
        x[free] += u[:, :3]
        d[free] += u[:, 3:]
        res, status, pts, _, fint = residual(x, d, False)
    raise ConvergenceError(
        f"shell relaxation did not converge: |R| = {stats.residual:.3e} after {max_steps} steps", t=t, dt=dt
    )
