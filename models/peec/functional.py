"""Power law on the bars and the convex MEMEP functional of one implicit-Euler step (docs/theory/peec.md §3.1).

Bar b (length l_b along its current, width w_b across it) with current I_b and sheet current K_b = I_b/w_b has
the voltage V_b = l_b Ec (|K_b|/Kc_b)^n sign(I_b) and the dissipation potential
U_b = l_b w_b Kc_b Ec/(n+1) (|K_b|/Kc_b)^{n+1}, so ∂U_b/∂I_b = V_b and G_b = ∂V_b/∂I_b = n l_b Ec/(w_b Kc_b)
(|K_b|/Kc_b)^{n−1}.

The step I^k → I from t to t + Δt, with flux change ΔΦ of the loops, minimises (scaled by Δt) [Pardo2015]

.. math::

    \\Pi(I) = \\tfrac12 (I - I^k)^T L (I - I^k) + \\Delta t \\sum_b U_b(C I) + \\Delta\\Phi^T I,

whose gradient L(I − I^k) + Δt Cᵀ V(CI) + ΔΦ is Δt × the implicit-Euler loop equation and whose Hessian
L + Δt Cᵀ diag(G) C is SPD: Newton with Armijo backtracking converges from any start.

References
----------
[Pardo2015] E. Pardo, J. Šouc, L. Frolek, SuST 28, 044003 (2015) (MEMEP).

>>> v, g, u = power_law(np.array([2.0]), np.array([1e-3]), np.array([1e-3]), np.array([2e3]), 1e-4, 25.0)
>>> # K = Kc: V = l·Ec, G = n l Ec/(w Kc), U = l w Kc Ec/(n+1)
>>> [round(float(x) / ref, 12) for x, ref in ((v[0], 1e-7), (g[0], 1.25e-6), (u, 2e-7 / 26))]
[1.0, 1.0, 1.0]
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.linalg import LinAlgError, cho_factor, cho_solve, cho_solve_banded, cholesky_banded

OK, NOT_FINITE = 0, 1
PRECISIONS = {"double": np.float64, "single": np.float32}  # dtype of the Cholesky factor of the Hessian


@njit(cache=True)
def _bar_currents(loop_current, loops, signs, out):
    """out[b] = Σ signs[b]·I[loops[b]] (I_b = C I) [A]."""
    for b in range(loops.shape[0]):
        value = 0.0
        for s in range(2):
            k = loops[b, s]
            if k >= 0:
                value += signs[b, s] * loop_current[k]
        out[b] = value


@njit(cache=True)
def _power_law(current, width, length, kc, ec, n, volt, cond):
    """Bar voltages V [V], conductances G = dV/dI [V/A] and Σ U [W]; returns (Σ U, status)."""
    total = 0.0
    for b in range(current.shape[0]):
        ratio = abs(current[b]) / (width[b] * kc[b])
        p = ratio ** (n - 1.0)
        volt[b] = length[b] * ec * p * ratio * (1.0 if current[b] >= 0.0 else -1.0)
        cond[b] = n * length[b] * ec / (width[b] * kc[b]) * p
        total += length[b] * width[b] * kc[b] * ec / (n + 1.0) * p * ratio * ratio
    if not np.isfinite(total):
        return total, NOT_FINITE
    return total, OK


@njit(cache=True)
def _potential(current, width, length, kc, ec, n):
    """Σ_b U_b [W] only (line search)."""
    total = 0.0
    for b in range(current.shape[0]):
        ratio = abs(current[b]) / (width[b] * kc[b])
        total += length[b] * width[b] * kc[b] * ec / (n + 1.0) * ratio ** (n + 1.0)
    return total


@njit(cache=True)
def _loop_sum(bar_values, loops, signs, out):
    """out = Cᵀ bar_values (accumulated into zeros)."""
    out[:] = 0.0
    for b in range(loops.shape[0]):
        for s in range(2):
            k = loops[b, s]
            if k >= 0:
                out[k] += signs[b, s] * bar_values[b]


@njit(cache=True)
def _add_bar_hessian(jac, loops, signs, cond, scale):
    """jac += scale · Cᵀ diag(cond) C (lower and upper triangles)."""
    for b in range(loops.shape[0]):
        g = scale * cond[b]
        for s in range(2):
            k = loops[b, s]
            if k < 0:
                continue
            for r in range(2):
                m = loops[b, r]
                if m >= 0:
                    jac[k, m] += signs[b, s] * signs[b, r] * g


def power_law(current, width, length, kc, ec: float, n: float):
    """Bar voltages [V], conductances dV/dI [V/A] and the total dissipation potential Σ U [W].

    current : (nb,) float — bar currents [A]
    width, length : (nb,) float — bar width across / length along the current [m]
    kc : (nb,) float — sheet critical current [A/m]
    ec : float — criterion Ec [V/m]; n : float — exponent [-]
    """
    current = np.ascontiguousarray(current, float)
    volt, cond = np.empty_like(current), np.empty_like(current)
    total, _ = _power_law(
        current,
        np.asarray(width, float),
        np.asarray(length, float),
        np.asarray(kc, float),
        float(ec),
        float(n),
        volt,
        cond,
    )
    return volt, cond, total


@dataclass
class NewtonResult:
    """Outcome of :meth:`StepFunctional.minimise`."""

    current: np.ndarray
    iterations: int
    converged: bool
    message: str
    time_assembly: float
    time_factor: float
    time_residual: float
    factorisations: int = 0
    cg_iterations: int = 0


class FactorCache:
    """A Cholesky factor of a recent Hessian, reused as the preconditioner of CG on later Hessians.

    max_cg : int — CG iterations allowed before the Hessian is refactorised (0: always factorise)
    """

    def __init__(self, max_cg: int = 8):
        self.factor = None
        self.max_cg = int(max_cg)
        self.factorisations = 0
        self.cg_iterations = 0


class NearFieldPreconditioner:
    """Banded near-field Hessian P = band(L) + Δt Cᵀ diag(G) C, factorised by banded Cholesky, as CG preconditioner.

    Cells are numbered across the width first (k = j·nw + i), so the near field of a cell — the cells at most
    ``radius`` cross-sections away — lies within the bandwidth b = radius·nw + radius; P keeps every entry of L in
    that band (docs/theory/peec.md §3.2: a near-field radius of 2 needs ~10 CG iterations at N = 1800). The bar
    term couples a cell with its neighbours (offsets 1 and nw) only, so it lies inside the band. Factorising P costs
    O(N b²) and applying it O(N b): negligible beside the dense matvec of each CG iteration.

    inductance : (N, N) L [H]; nw : cells across the width; loops, signs : bar incidence (see :class:`.loops.Bars`)
    radius : int ≥ 1 — cross-sections in the near field; max_iter : CG iterations before falling back to Cholesky
    """

    def __init__(self, inductance, nw: int, loops, signs, radius: int = 2, max_iter: int = 200):
        if int(radius) != radius or radius < 1:
            raise ValueError(f"near-field radius must be an integer ≥ 1, got {radius!r}")
        n = inductance.shape[0]
        self.band = min(int(radius) * nw + int(radius), n - 1)
        self.ab_l = np.zeros((self.band + 1, n))  # lower banded storage: ab[d, m] = L[m + d, m]
        for d in range(self.band + 1):
            self.ab_l[d, : n - d] = np.diagonal(inductance, offset=-d)
        rows, cols, which = [], [], []
        for a in range(2):
            for b in range(2):
                k, m = loops[:, a], loops[:, b]
                ok = (k >= 0) & (m >= 0) & (k >= m)
                rows.append(k[ok] - m[ok])
                cols.append(m[ok])
                which.append(np.column_stack([np.nonzero(ok)[0], np.full(ok.sum(), a), np.full(ok.sum(), b)]))
        self._d, self._m = np.concatenate(rows), np.concatenate(cols)
        w = np.concatenate(which)
        self._bar = w[:, 0]
        self._sign = signs[w[:, 0], w[:, 1]] * signs[w[:, 0], w[:, 2]]
        self.max_iter = int(max_iter)

    def preconditioner(self, cond, dt):
        """M⁻¹ as a function for the bar conductances ``cond`` [V/A] and step dt [s]; None if P is not SPD."""
        ab = self.ab_l.copy()
        np.add.at(ab, (self._d, self._m), dt * self._sign * cond[self._bar])
        try:
            factor = cholesky_banded(ab, lower=True, overwrite_ab=True, check_finite=False)
        except LinAlgError:
            return None
        return lambda r: cho_solve_banded((factor, True), r, check_finite=False)


class StepFunctional:
    """Π of one implicit step (module docstring), with value, gradient, Hessian and a Newton minimiser.

    inductance : (N, N) float — L [H]
    loops, signs : bar incidence arrays (see :class:`.loops.Bars`)
    width, length : (nb,) float — bar sizes [m]
    kc : (nb,) float — Kc per bar, frozen over the step [A/m]
    ec, n : power law (Ec [V/m], n [-])
    dt : float — step Δt [s]
    previous : (N,) float — I^k [A]
    dflux : (N,) float — ΔΦ over the step [Wb]
    work : (N, N) array or None — Fortran-ordered scratch for the Hessian (reused between steps)
    precision : "double" or "single" — dtype of the Hessian's Cholesky factor (single: refined to double accuracy)
    cache : FactorCache or None — a factor to try first as CG preconditioner (shared between substeps); it lives in
        ``work``, so a cache and its work array go together
    near_field : NearFieldPreconditioner or None — if given, Newton directions come from CG preconditioned with the
        sparse near-field Hessian (docs/theory/peec.md §3.2); dense Cholesky is the fallback
    """

    def __init__(
        self,
        inductance,
        loops,
        signs,
        width,
        length,
        kc,
        ec,
        n,
        dt,
        previous,
        dflux,
        work=None,
        precision="double",
        cache=None,
        near_field=None,
    ):
        self.inductance = inductance
        self.loops, self.signs = loops, signs
        self.width, self.length, self.kc = width, length, kc
        self.ec, self.n, self.dt = float(ec), float(n), float(dt)
        self.previous, self.dflux = previous, dflux
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {tuple(PRECISIONS)}, got {precision!r}")
        dtype = PRECISIONS[precision]
        if work is None or work.dtype != dtype or work.shape != inductance.shape:
            work = np.empty(inductance.shape, dtype=dtype, order="F")
        self.work = work
        self.refinements = 2
        self.cache = cache if cache is not None else FactorCache(max_cg=0)
        self.near_field = near_field
        nb = loops.shape[0]
        self._ib, self._volt, self._cond = np.empty(nb), np.empty(nb), np.empty(nb)

    def bar_currents(self, current):
        out = np.empty(self.loops.shape[0])
        _bar_currents(current, self.loops, self.signs, out)
        return out

    def value(self, current) -> float:
        """Π(I) [J] (Δt-scaled functional)."""
        e = current - self.previous
        ib = self.bar_currents(current)
        pot = _potential(ib, self.width, self.length, self.kc, self.ec, self.n)
        return float(0.5 * e @ (self.inductance @ e) + self.dt * pot + self.dflux @ current)

    def gradient(self, current) -> np.ndarray:
        """∇Π = L(I − I^k) + Δt Cᵀ V(CI) + ΔΦ [Wb]."""
        ib = self.bar_currents(current)
        volt, cond = np.empty_like(ib), np.empty_like(ib)
        _power_law(ib, self.width, self.length, self.kc, self.ec, self.n, volt, cond)
        out = np.empty_like(current)
        _loop_sum(volt, self.loops, self.signs, out)
        return self.inductance @ (current - self.previous) + self.dt * out + self.dflux

    def hessian(self, current) -> np.ndarray:
        """∇²Π = L + Δt Cᵀ diag(G) C [H] (dense SPD)."""
        ib = self.bar_currents(current)
        volt, cond = np.empty_like(ib), np.empty_like(ib)
        _power_law(ib, self.width, self.length, self.kc, self.ec, self.n, volt, cond)
        jac = np.array(self.inductance, order="F")
        _add_bar_hessian(jac, self.loops, self.signs, cond, self.dt)
        return jac

    def minimise(self, start, tol: float, max_iter: int = 50) -> NewtonResult:
        """Newton with Armijo backtracking (and step expansion); converged when max |Newton step| ≤ tol [A]."""
        timing = np.zeros(3)  # assembly, factorisation + solve, residual + line search [s]
        current = np.array(start, dtype=float)
        t0 = time.perf_counter()
        e = current - self.previous
        le = self.inductance @ e
        timing[2] += time.perf_counter() - t0
        previous_size = 0.0
        counts0 = (self.cache.factorisations, self.cache.cg_iterations)
        for iteration in range(1, max_iter + 1):
            t0 = time.perf_counter()
            value, grad, status = self._value_and_gradient(current, e, le)
            timing[2] += time.perf_counter() - t0
            if status != OK:
                return self._result(current, iteration, False, "non-finite power-law potential", timing, counts0)
            step = self._newton_direction(grad, timing)
            if step is None:
                return self._result(current, iteration, False, "Hessian not positive definite", timing, counts0)
            t0 = time.perf_counter()
            lstep = self.inductance @ step
            s = self._line_search(current, step, grad @ step, value, e @ le, step @ le, step @ lstep)
            timing[2] += time.perf_counter() - t0
            if s == 0.0:
                return self._result(current, iteration, False, "line search failed", timing, counts0)
            current = current + s * step
            e += s * step
            le += s * lstep
            if not np.all(np.isfinite(current)):
                return self._result(current, iteration, False, "non-finite iterate", timing, counts0)
            size = s * np.max(np.abs(step))
            # converged if this step is below tol, or if the observed contraction ρ = |δ_k|/|δ_{k−1}| predicts the
            # remaining error ρ/(1−ρ)·|δ_k| below tol (the SUNDIALS-style Newton test; saves the confirming step)
            rho = size / previous_size if previous_size > 0 else 1.0
            if size <= tol or (rho < 0.5 and s == 1.0 and rho / (1.0 - rho) * size <= tol):
                return self._result(current, iteration, True, "converged", timing, counts0)
            previous_size = size
        return self._result(
            current, max_iter, False, f"no convergence in {max_iter} Newton iterations", timing, counts0
        )

    def _result(self, current, iterations, converged, message, timing, counts0) -> NewtonResult:
        factorisations = self.cache.factorisations - counts0[0]
        cg_iterations = self.cache.cg_iterations - counts0[1]
        return NewtonResult(current, iterations, converged, message, *timing, factorisations, cg_iterations)

    def _value_and_gradient(self, current, e, le):
        """Π and ∇Π at ``current`` given e = I − I^k and L e; leaves G of the bars in ``self._cond``."""
        ib, volt, cond = self._ib, self._volt, self._cond
        _bar_currents(current, self.loops, self.signs, ib)
        pot, status = _power_law(ib, self.width, self.length, self.kc, self.ec, self.n, volt, cond)
        cvolt = np.empty_like(current)
        _loop_sum(volt, self.loops, self.signs, cvolt)
        grad = le + self.dt * cvolt + self.dflux
        value = 0.5 * (e @ le) + self.dt * pot + self.dflux @ current
        return value, grad, status

    def _newton_direction(self, grad, timing):
        """Solve (L + Δt CᵀGC) δ = −∇Π; None if the Hessian is not positive definite.

        First, if the cache holds a factor of an earlier Hessian, preconditioned CG with it (at most
        ``cache.max_cg`` iterations to a relative residual of 1e-10); otherwise, or if CG is slow, a fresh dense
        Cholesky (LAPACK). With ``precision="single"`` the factor is float32 (half the time of float64) and the
        direction is brought to double accuracy by refinement (two steps, or the CG iterations).
        """
        rhs = -grad
        cache = self.cache
        if self.near_field is not None:
            t0 = time.perf_counter()
            precond = self.near_field.preconditioner(self._cond, self.dt)
            t1 = time.perf_counter()
            timing[0] += t1 - t0
            step = None if precond is None else self._pcg(rhs, precond, tol=1e-10, max_iter=self.near_field.max_iter)
            timing[1] += time.perf_counter() - t1
            if step is not None:
                return step
        if cache.factor is not None and cache.max_cg > 0:
            t0 = time.perf_counter()
            factor = cache.factor
            dtype = factor[0].dtype
            precond = lambda r: cho_solve(factor, r.astype(dtype), check_finite=False).astype(float)
            step = self._pcg(rhs, precond, tol=1e-10, max_iter=cache.max_cg)
            timing[1] += time.perf_counter() - t0
            if step is not None:
                return step
        t0 = time.perf_counter()
        work = self.work
        np.copyto(work, self.inductance, casting="same_kind")
        _add_bar_hessian(work, self.loops, self.signs, self._cond, self.dt)
        t1 = time.perf_counter()
        timing[0] += t1 - t0
        try:
            factor = cho_factor(work, lower=True, overwrite_a=True, check_finite=False)
        except LinAlgError:
            cache.factor = None
            return None
        cache.factor = factor
        cache.factorisations += 1
        step = cho_solve(factor, rhs.astype(work.dtype), check_finite=False).astype(float)
        if work.dtype != np.float64:
            for _ in range(self.refinements):
                residual = rhs - self.hessian_product(step)
                step += cho_solve(factor, residual.astype(work.dtype), check_finite=False)
        timing[1] += time.perf_counter() - t1
        return step

    def _pcg(self, rhs, precond, tol: float, max_iter: int):
        """Preconditioned CG on the Hessian; ``precond(r)`` applies M⁻¹. Returns δ, or None if not converged."""
        x = precond(rhs)
        r = rhs - self.hessian_product(x)
        norm0 = np.linalg.norm(rhs)
        if np.linalg.norm(r) <= tol * norm0:
            self.cache.cg_iterations += 1
            return x
        z = precond(r)
        p = z.copy()
        rz = r @ z
        for k in range(1, max_iter + 1):
            hp = self.hessian_product(p)
            php = p @ hp
            if not php > 0:
                return None
            a = rz / php
            x += a * p
            r -= a * hp
            self.cache.cg_iterations += 1
            if np.linalg.norm(r) <= tol * norm0:
                return x
            if k == max_iter:
                break
            z = precond(r)
            rz_new = r @ z
            p = z + (rz_new / rz) * p
            rz = rz_new
        return None

    def hessian_product(self, vector) -> np.ndarray:
        """(L + Δt Cᵀ diag(G) C) v with G of the last gradient evaluation [Wb]."""
        ib = np.empty(self.loops.shape[0])
        _bar_currents(vector, self.loops, self.signs, ib)
        out = np.empty_like(vector)
        _loop_sum(self._cond * ib, self.loops, self.signs, out)
        return self.inductance @ vector + self.dt * out

    def _merit(self, current, step, s, quad_coeffs, out):
        """Π(I + sδ) from the quadratic part's coefficients (eᵀLe, δᵀLe, δᵀLδ) and the bar potential."""
        np.add(current, s * step, out=out)
        _bar_currents(out, self.loops, self.signs, self._ib)
        pot = _potential(self._ib, self.width, self.length, self.kc, self.ec, self.n)
        ele, sle, sls = quad_coeffs
        return 0.5 * ele + s * sle + 0.5 * s * s * sls + self.dt * pot + self.dflux @ out

    def _line_search(self, current, step, slope, value, ele, sle, sls, armijo: float = 1e-4) -> float:
        """Armijo backtracking from s = 1; if s = 1 is accepted, double s while Π keeps falling (far from the
        solution Newton on |I|^(n+1) shortens the excess only by 1/n per step). Returns s (0 if it failed)."""
        coeffs = (ele, sle, sls)
        trial = np.empty_like(current)
        s = 1.0
        for _ in range(40):
            value_t = self._merit(current, step, s, coeffs, trial)
            if np.isfinite(value_t) and value_t <= value + armijo * s * slope:
                break
            s *= 0.5
        else:
            return 0.0
        if s == 1.0:
            while s < 1e3:
                value_e = self._merit(current, step, 2.0 * s, coeffs, trial)
                if not (np.isfinite(value_e) and value_e < value_t):
                    break
                s, value_t = 2.0 * s, value_e
        return s
