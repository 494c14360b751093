"""PeecModel: the screening currents of the REBCO sheet, integrated by implicit Euler + Newton (docs/design.md §5).

The state is the loop-current vector I (N,) on the coupling grid, the flux Φ_k = S_k B(t) sin(α − θ_k) seen at
the state time, and the θ it was seen with. ``step(t, dt, theta)`` advances t → t + dt in substeps; each substep
minimises the convex functional of :mod:`.functional` with the flux *difference* between substep ends, so a jump
of θ between calls induces exactly the flux change it should (docs/design.md §3.3).

Step control: a substep never crosses a breakpoint of the field history; after a breakpoint where the ramp rate
changes (start, reversal) the first substep obeys ΔB⊥ ≤ ``flux_step``·B_d with B_d = μ0 K̄c/π (docs/theory/peec.md §3.3);
afterwards the substep grows or shrinks so that the largest change of |K|/Kc per substep stays near
``current_change`` (a substep that exceeds it three-fold is redone shorter). In a steady ramp the currents stop
changing and the substep grows to ``dt_max`` — implicit Euler is exact for the steady state.
Kc is taken per substep at its end-time applied field, with the self-field of the substep's start (lagged one
substep, docs/theory/peec.md §3.1).

>>> import numpy as np
>>> from rebcosim.models.common import CouplingGrid
>>> grid = CouplingGrid(nw=2, nl=3, length=3e-3, width=2e-3)
>>> field = FieldHistory.ramp(0.01, 10.0, angle=np.pi / 2)
>>> model = PeecModel(grid, PeecConfig(field=field, critical_current=ConstantCriticalCurrent(2e5)))
>>> report = model.step(0.0, 1.0, np.zeros(6))
>>> model.t, report.substeps >= 1, bool(model.outputs(np.zeros(6))["magnetisation"][2] < 0)  # diamagnetic
(1.0, True, True)
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..common.errors import ConvergenceError, ModelInputError
from ..common.grid import CouplingGrid
from ..common.materials import MU0, PowerLaw
from ..common.threads import blas_limit
from . import forces as _forces
from .critical_current import ConstantCriticalCurrent, KimCriticalCurrent, evaluate
from .field import FieldHistory
from .functional import PRECISIONS, FactorCache, NearFieldPreconditioner, StepFunctional, _bar_currents, power_law
from .loops import LoopSystem, loop_system

HOLDS = ("zoh", "interpolate")
SOLVERS = ("auto", "cholesky", "pcg")
# near-field PCG above: its directions are 3.1× cheaper than dense Cholesky at 1800 cells (BENCHMARKS.md, "PEEC")
AUTO_PCG_CELLS = 200


def _limited(method):
    """Run a PeecModel method under the config's BLAS thread limit."""

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        if self.config.blas_threads is None:
            return method(self, *args, **kwargs)
        with blas_limit(self.config.blas_threads):
            return method(self, *args, **kwargs)

    return wrapper


@dataclass(frozen=True)
class PeecConfig:
    """Everything a PeecModel needs besides the grid (SI units).

    field : FieldHistory — applied field B(t) and its angle α
    critical_current : callable (b_par [T], b_perp [T]) → Kc [A/m]; default the 4.2 K Kim set (docs/theory/peec.md §4)
    power_law : PowerLaw — Ec [V/m], n [-]
    dt_max : float — longest substep [s]
    dt_min : float — shortest substep before a ConvergenceError [s]
    current_change : float — target max change of |K|/Kc per substep [-]
    flux_step : float — first substep after a rate change: ΔB⊥ ≤ flux_step·B_d [-]
    self_field : bool — include the normal self-field in Kc(B⊥) and in the forces
    newton_tol : float — Newton stops when max |step| ≤ newton_tol × current scale [-]
    max_newton : int — Newton iterations per substep before the substep is cut
    t0 : float — initial time [s] (currents zero, the field at t0 is taken as applied before cooling)
    cache_dir : str or None — folder for the on-disk cache of L
    predictor : bool — start Newton from I + h·dI/dt of the last substep (else from I)
    factor_precision : "double" or "single" — dtype of the Newton Hessian's Cholesky factor; "single" halves the
        factorisation time and two refinement steps restore double-precision Newton directions
    max_cg : int — Newton directions are first sought by CG preconditioned with the last Cholesky factor of the
        same ``step`` call, for at most this many iterations, before refactorising (0: a factorisation per Newton
        iteration); the cache starts empty in every ``step`` call, so results depend only on state and inputs
    linear_solver : "auto", "cholesky" or "pcg" — Newton directions by dense Cholesky, or by CG with the banded
        near-field Hessian as preconditioner (dense matvec, O(N²) per iteration); auto: PCG beyond 200 cells
    near_field_radius : int — cross-sections kept in the banded near-field preconditioner
    blas_threads : int or None — BLAS threads during a step (threadpoolctl); 1 by default because a multi-threaded
        BLAS on a loaded machine (or beside another co-simulation unit) spins and runs ~20× slower; None: leave as is
    """

    field: FieldHistory
    critical_current: Callable = field(default_factory=lambda: KimCriticalCurrent.preset("4.2K"))
    power_law: PowerLaw = field(default_factory=PowerLaw)
    dt_max: float = 5.0
    dt_min: float = 1e-6
    current_change: float = 0.1
    flux_step: float = 0.05
    self_field: bool = True
    newton_tol: float = 1e-6
    max_newton: int = 50
    t0: float = 0.0
    cache_dir: str | None = None
    predictor: bool = True
    factor_precision: str = "single"
    max_cg: int = 0
    linear_solver: str = "auto"
    near_field_radius: int = 2
    blas_threads: int | None = 1

    def __post_init__(self):
        if not isinstance(self.field, FieldHistory):
            raise ModelInputError(f"PeecConfig.field must be a FieldHistory, got {type(self.field).__name__}")
        if not callable(self.critical_current):
            raise ModelInputError("PeecConfig.critical_current must be callable (b_par [T], b_perp [T]) -> Kc [A/m]")
        if not isinstance(self.power_law, PowerLaw):
            raise ModelInputError(f"PeecConfig.power_law must be a PowerLaw, got {type(self.power_law).__name__}")
        for name in ("dt_max", "dt_min", "current_change", "flux_step", "newton_tol"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and np.isfinite(value) and value > 0):
                raise ModelInputError(f"PeecConfig.{name} must be a positive finite number, got {value!r}")
        if self.dt_min > self.dt_max:
            raise ModelInputError(f"PeecConfig.dt_min = {self.dt_min!r} s exceeds dt_max = {self.dt_max!r} s")
        if self.current_change >= 1:
            raise ModelInputError(f"PeecConfig.current_change must be in (0, 1), got {self.current_change!r}")
        if self.linear_solver not in SOLVERS:
            raise ModelInputError(f"PeecConfig.linear_solver must be one of {SOLVERS}, got {self.linear_solver!r}")
        if int(self.near_field_radius) != self.near_field_radius or self.near_field_radius < 1:
            raise ModelInputError(
                f"PeecConfig.near_field_radius must be an integer ≥ 1, got {self.near_field_radius!r}"
            )
        if int(self.max_cg) != self.max_cg or self.max_cg < 0:
            raise ModelInputError(f"PeecConfig.max_cg must be a non-negative integer, got {self.max_cg!r}")
        if int(self.max_newton) != self.max_newton or self.max_newton < 1:
            raise ModelInputError(f"PeecConfig.max_newton must be a positive integer, got {self.max_newton!r}")
        if self.blas_threads is not None and (int(self.blas_threads) != self.blas_threads or self.blas_threads < 1):
            raise ModelInputError(
                f"PeecConfig.blas_threads must be None or a positive integer, got {self.blas_threads!r}"
            )
        if self.factor_precision not in PRECISIONS:
            raise ModelInputError(
                f"PeecConfig.factor_precision must be one of {tuple(PRECISIONS)}, got {self.factor_precision!r}"
            )
        if not np.isfinite(self.t0):
            raise ModelInputError(f"PeecConfig.t0 must be finite [s], got {self.t0!r}")


@dataclass
class StepReport:
    """What one :meth:`PeecModel.step` did."""

    substeps: int = 0
    rejected: int = 0
    newton_iterations: int = 0
    max_k_over_kc: float = 0.0
    last_substep: float = 0.0
    time_assembly: float = 0.0
    time_factor: float = 0.0
    time_residual: float = 0.0
    time_total: float = 0.0
    factorisations: int = 0
    cg_iterations: int = 0
    substep_sizes: list = field(default_factory=list)


def memory_estimate(nw: int, nl: int, factor_precision: str = "single") -> int:
    """Peak bytes of a :class:`PeecModel` on an nw × nl grid: its dense N × N arrays, N = nw·nl.

    In units of one N × N float64 matrix (8N² bytes), as measured with tracemalloc on 10 × 45 and 20 × 45 grids
    (tests/models/peec/test_memory.py):

    - kept: the inductance L and the self-field matrix (2, :class:`.loops.LoopSystem`), L⁻¹ once the kmag output
      computes it (1), and the Newton work array of the Hessian's factor (½ in single precision, 1 in double);
    - at the peak, on top of them: 4 transient matrices, either building L (the partial inductances Mx and My of
      the x- and y-bars and the products Cᵀ M C) or the stiffness matrix of ``kmag_mode = "block"`` (the step's
      Hessian, its Cholesky factor, the identity it solves and the response (L + Δt Cᵀ G C)⁻¹, then K and its
      copy in :func:`.forces.section_split`).

    The O(N) arrays and the sparse incidence are left out (under 1 % from N = 450 on).

    >>> round(memory_estimate(10, 45) / 2**20, 1)  # MiB
    11.6
    """
    if factor_precision not in PRECISIONS:
        raise ModelInputError(f"factor_precision must be one of {tuple(PRECISIONS)}, got {factor_precision!r}")
    n = int(nw) * int(nl)
    work = np.dtype(PRECISIONS[factor_precision]).itemsize / 8
    return int(8 * n * n * (2 + 1 + work + 4))


_STATE_KEYS = ("t", "current", "flux", "theta", "h", "rate", "kc_bar", "dissipated", "source_work", "numerical")


class PeecModel:
    """Loop-current (PEEC) model of the tape's REBCO sheet on a coupling grid.

    grid : CouplingGrid — cells = loops (docs/design.md §3.1)
    config : PeecConfig
    """

    def __init__(self, grid: CouplingGrid, config: PeecConfig):
        if not isinstance(grid, CouplingGrid):
            raise ModelInputError(f"grid must be a CouplingGrid, got {type(grid).__name__}")
        if not isinstance(config, PeecConfig):
            raise ModelInputError(f"config must be a PeecConfig, got {type(config).__name__}")
        self.grid, self.config = grid, config
        self.system: LoopSystem = loop_system(grid, config.cache_dir)
        bars = self.system.bars
        self._loops, self._signs = bars.loops, bars.signs
        self._width, self._length = bars.width, bars.length
        self._work = np.empty(self.system.inductance.shape, dtype=PRECISIONS[config.factor_precision], order="F")
        self._factor_cache = FactorCache(max_cg=config.max_cg)
        solver = config.linear_solver
        if solver == "auto":
            solver = "pcg" if grid.n_cells > AUTO_PCG_CELLS else "cholesky"
        self._near_field = None
        if solver == "pcg":
            self._near_field = NearFieldPreconditioner(
                self.system.inductance, grid.nw, self._loops, self._signs, radius=config.near_field_radius
            )
        n = grid.n_cells
        theta = np.zeros(n)
        self._state = {
            "t": np.array(float(config.t0)),
            "current": np.zeros(n),
            "flux": self._flux(config.t0, theta),
            "theta": theta,
            "h": np.array(float(config.dt_max)),
            "rate": np.zeros(n),
            "kc_bar": self._kc_bar(config.t0, theta, np.zeros(n)),
            "dissipated": np.array(0.0),
            "source_work": np.array(0.0),
            "numerical": np.array(0.0),
        }

    # ------------------------------------------------------------------ state
    @property
    def t(self) -> float:
        """Time of the present state [s]."""
        return float(self._state["t"])

    @property
    def current(self) -> np.ndarray:
        """Loop currents I (N,) [A] (a copy)."""
        return self._state["current"].copy()

    def get_state(self) -> dict[str, np.ndarray]:
        """Copies of every array that defines the future (for rollback; restore with :meth:`set_state`)."""
        return {key: np.array(value, copy=True) for key, value in self._state.items()}

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore a state from :meth:`get_state` (copied; bit-identical continuation)."""
        missing = [key for key in _STATE_KEYS if key not in state]
        if missing:
            raise ModelInputError(f"set_state: missing key(s) {missing}")
        for key in _STATE_KEYS:
            ref = self._state[key]
            value = np.array(state[key], dtype=float, copy=True)
            if value.shape != ref.shape:
                raise ModelInputError(f"set_state: {key!r} has shape {value.shape}, expected {ref.shape}")
            self._state[key] = value

    # ------------------------------------------------------------------ physics helpers
    def _flux(self, t: float, theta: np.ndarray) -> np.ndarray:
        """Φ_k = S_k B(t) sin(α − θ_k) [Wb]."""
        _, b_perp = self.config.field.components(t, theta)
        return self.system.areas * b_perp

    def _self_field_bar(self, current: np.ndarray) -> np.ndarray:
        """Normal self-field at the bars [T]: cell-centre Biot–Savart, averaged over the bar's loops."""
        if not self.config.self_field:
            return np.zeros(self.system.bars.n_bars)
        return self.system.bar_average @ (self.system.self_field @ current)

    def _kc_bar(self, t: float, theta: np.ndarray, current: np.ndarray) -> np.ndarray:
        theta_bar = self.system.bar_average @ theta
        b_par, b_perp = self.config.field.components(t, theta_bar)
        b_perp = b_perp + self._self_field_bar(current)
        return evaluate(self.config.critical_current, np.asarray(b_par, float), np.asarray(b_perp, float))

    def _check_theta(self, theta, name: str = "theta") -> np.ndarray:
        if theta is None:
            return self._state["theta"].copy()
        arr = np.asarray(theta, dtype=float)
        if arr.shape != (self.grid.n_cells,):
            raise ModelInputError(f"{name} must have shape ({self.grid.n_cells},) [rad], got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ModelInputError(f"{name} contains {int((~np.isfinite(arr)).sum())} non-finite value(s)")
        return arr

    def _restart_step(self, t: float, kc_bar: np.ndarray, theta: np.ndarray) -> float:
        """First substep after a rate change: |ΔB⊥| ≤ flux_step·μ0 K̄c/π [s]."""
        rate = abs(self.config.field.rate(t, "right")) * float(np.max(np.abs(np.sin(self.config.field.angle - theta))))
        if rate == 0.0:
            return self.config.dt_max
        b_d = MU0 * float(np.mean(kc_bar)) / np.pi
        return self.config.flux_step * b_d / rate

    # ------------------------------------------------------------------ stepping
    @_limited
    def step(self, t: float, dt: float, theta=None, hold: str = "zoh") -> StepReport:
        """Advance the state from t to t + dt [s].

        theta : (N,) float or None — θ at t + dt [rad] (None: keep the present θ)
        hold : "zoh" — θ held over the step; its jump from the previous θ enters as a flux difference in the first
            substep. "interpolate" — θ linear from the previous θ (at t) to ``theta`` (at t + dt).

        Raises ModelInputError for bad arguments and ConvergenceError (state unchanged) if a substep fails even at
        ``dt_min``.
        """
        wall = time.perf_counter()
        cfg = self.config
        if hold not in HOLDS:
            raise ModelInputError(f"hold must be one of {HOLDS}, got {hold!r}")
        if not (isinstance(t, int | float | np.floating) and np.isfinite(t)):
            raise ModelInputError(f"t must be a finite time [s], got {t!r}")
        if not (isinstance(dt, int | float | np.floating) and np.isfinite(dt) and dt > 0):
            raise ModelInputError(f"dt must be a positive finite step [s], got {dt!r}")
        tol_t = 1e-9 * max(1.0, abs(self.t), dt)
        if abs(t - self.t) > tol_t:
            raise ModelInputError(f"step starts at t = {t!r} s but the model is at t = {self.t!r} s")
        theta_end = self._check_theta(theta)
        st = {key: np.array(value, copy=True) for key, value in self._state.items()}
        theta_start = st["theta"]
        self._factor_cache = FactorCache(max_cg=cfg.max_cg)
        t_cur, t_end = float(self.t), float(self.t) + float(dt)
        report = StepReport()
        fieldh = cfg.field
        h_ctrl = float(st["h"])
        eta = cfg.current_change
        # a zoh θ jump enters the first substep whatever its length: shortening it cannot shrink the change
        jump = hold == "zoh" and not np.array_equal(theta_end, theta_start)
        while t_end - t_cur > tol_t:
            at_break = abs(fieldh.rate(t_cur, "left") - fieldh.rate(t_cur, "right")) > 0 and np.any(
                np.abs(fieldh.breakpoints - t_cur) <= tol_t
            )
            if at_break:
                h_ctrl = min(h_ctrl, self._restart_step(t_cur, st["kc_bar"], st["theta"]))
                st["rate"][:] = 0.0
            h_ctrl = min(max(h_ctrl, cfg.dt_min), cfg.dt_max)
            limit = min(t_end, fieldh.next_breakpoint(t_cur + tol_t))
            h = min(h_ctrl, limit - t_cur)
            truncated = h < h_ctrl
            t_new = t_cur + h
            if limit - t_new <= tol_t:
                h, t_new = limit - t_cur, limit
            if hold == "zoh":
                theta_new = theta_end
            else:
                theta_new = theta_start + (theta_end - theta_start) * ((t_new - self.t) / dt)
            outcome = self._substep(st, t_new, h, theta_new, report)
            if outcome is None:  # Newton failed: cut the substep
                if h <= cfg.dt_min * (1 + 1e-12):
                    raise ConvergenceError(
                        f"PEEC substep at t = {t_cur:.6g} s failed at the minimum substep dt_min = {cfg.dt_min} s",
                        t=t,
                        dt=dt,
                    )
                h_ctrl = max(0.25 * h, cfg.dt_min)
                report.rejected += 1
                continue
            new_current, kc_bar, change = outcome
            if change > 3.0 * eta and h > cfg.dt_min * (1 + 1e-12) and not jump:
                h_ctrl = max(h * max(0.1, 0.9 * eta / change), cfg.dt_min)
                report.rejected += 1
                continue
            self._accept(st, t_new, h, theta_new, new_current, kc_bar)
            t_cur, jump = t_new, False
            report.substeps += 1
            report.substep_sizes.append(h)
            report.last_substep = h
            factor = 2.0 if change <= 0 else min(2.0, max(0.2, 0.9 * eta / change))
            h_ctrl = max(h_ctrl, h * factor) if (truncated and factor >= 1) else h * factor
        st["t"] = np.array(t_end)
        st["theta"] = theta_end.copy()
        st["h"] = np.array(h_ctrl)
        self._state = st
        report.max_k_over_kc = self.max_k_over_kc()
        report.factorisations = self._factor_cache.factorisations
        report.cg_iterations = self._factor_cache.cg_iterations
        report.time_total = time.perf_counter() - wall
        return report

    def _substep(self, st, t_new, h, theta_new, report):
        """One implicit-Euler substep from st; returns (I_new, Kc_bar, max Δ|K|/Kc) or None if Newton failed."""
        cfg = self.config
        current = st["current"]
        kc_bar = self._kc_bar(t_new, theta_new, current)
        flux_new = self._flux(t_new, theta_new)
        dflux = flux_new - st["flux"]
        functional = StepFunctional(
            self.system.inductance,
            self._loops,
            self._signs,
            self._width,
            self._length,
            kc_bar,
            cfg.power_law.ec,
            cfg.power_law.n,
            h,
            current,
            dflux,
            work=self._work,
            precision=cfg.factor_precision,
            cache=self._factor_cache,
            near_field=self._near_field,
        )
        start = current + h * st["rate"] if cfg.predictor else current
        scale = max(float(np.max(np.abs(current))), float(np.mean(kc_bar)) * min(self.grid.hx, self.grid.hy))
        result = functional.minimise(start, cfg.newton_tol * scale, max_iter=cfg.max_newton)
        report.newton_iterations += result.iterations
        report.time_assembly += result.time_assembly
        report.time_factor += result.time_factor
        report.time_residual += result.time_residual
        if not result.converged:
            return None
        dib = np.empty(self._loops.shape[0])
        _bar_currents(result.current - current, self._loops, self._signs, dib)
        change = float(np.max(np.abs(dib) / (self._width * kc_bar)))
        return result.current, kc_bar, change

    def _accept(self, st, t_new, h, theta_new, new_current, kc_bar):
        """Commit a converged substep into st and account the energies."""
        cfg = self.config
        flux_new = self._flux(t_new, theta_new)
        ib = np.empty(self._loops.shape[0])
        _bar_currents(new_current, self._loops, self._signs, ib)
        volt, _, _ = power_law(ib, self._width, self._length, kc_bar, cfg.power_law.ec, cfg.power_law.n)
        d_current = new_current - st["current"]
        st["dissipated"] = st["dissipated"] + h * float(volt @ ib)
        st["source_work"] = st["source_work"] - float(new_current @ (flux_new - st["flux"]))
        st["numerical"] = st["numerical"] + 0.5 * float(d_current @ (self.system.inductance @ d_current))
        st["rate"] = d_current / h
        st["current"] = new_current
        st["flux"] = flux_new
        st["kc_bar"] = kc_bar
        st["theta"] = np.array(theta_new, copy=True)
        st["t"] = np.array(t_new)

    # ------------------------------------------------------------------ outputs
    def snapshot(self) -> dict:
        """{"t", "loop_currents", "kc_bar"}: what :mod:`.plot` needs to draw the present current distribution."""
        return {"t": self.t, "loop_currents": self.current, "kc_bar": self._state["kc_bar"].copy()}

    def bar_currents(self) -> np.ndarray:
        """(nb,) bar currents C I [A]."""
        return self.system.incidence @ self._state["current"]

    def max_k_over_kc(self) -> float:
        """max_b |K_b|/Kc_b of the present state [-]."""
        return float(np.max(np.abs(self.bar_currents()) / (self._width * self._state["kc_bar"])))

    def bar_forces(self, theta=None) -> np.ndarray:
        """(nb, 3) Lorentz force on each bar at the present currents and field, at orientation θ [N]."""
        theta = self._check_theta(theta)
        theta_bar = self.system.bar_average @ theta
        b_par, b_perp = self.config.field.components(self.t, theta_bar)
        b_perp = b_perp + self._self_field_bar(self._state["current"])
        per_amp = _forces.bar_force_per_current(self.system, theta_bar, np.asarray(b_par, float), b_perp)
        return per_amp * self.bar_currents()[:, None]

    def cell_forces(self, theta=None) -> np.ndarray:
        """(N, 3) total Lorentz force per cell in the global frame [N] (docs/design.md §3.2: Fx, Fy, Fz)."""
        return np.asarray(_forces.spread_matrix(self.system) @ self.bar_forces(theta))

    def cell_torques(self, theta=None) -> np.ndarray:
        """(N,) torque of each cell's force about the tape axis x [N·m]."""
        theta = self._check_theta(theta)
        return _forces.torques(_forces.cell_positions(self.system, theta), self.cell_forces(theta))

    @_limited
    def kmag(self, theta=None, mode: str = "cell") -> np.ndarray:
        """(N,) magnetic torsional stiffness −∂τ_k/∂θ_k [N·m/rad] (see :func:`.forces.kmag`); ``mode="section"``
        gives the stiffness against turning each cell's whole cross-section, ``mode="dominant"`` the absolute row
        sum Σ_j |∂τ_k/∂θ_j| (the spring that keeps the coupled iteration contracting)."""
        theta = self._check_theta(theta)
        b_self = self._self_field_bar(self._state["current"]) if self.config.self_field else None
        b = float(self.config.field.b(self.t))
        return _forces.kmag(self.system, self._state["current"], theta, b, self.config.field.angle, b_self, mode)

    @_limited
    def stiffness_matrix(self, theta=None, dt: float | None = None) -> np.ndarray:
        """(N, N) magnetic stiffness matrix −∂τ_k/∂θ_j [N·m/rad] (see :func:`.forces.stiffness_matrix`).

        dt None: the inductive response of the currents (an instantaneous turn; its diagonal is ``kmag(theta,
        "cell")``); dt [s] > 0: the response over one implicit-Euler step of dt from the present state, with the
        power law's conductance at the present currents (:func:`.forces.step_response`), the stiffness a turn
        meets over a macro-step of that length.
        """
        theta = self._check_theta(theta)
        current = self._state["current"]
        b_self = self._self_field_bar(current) if self.config.self_field else None
        b = float(self.config.field.b(self.t))
        response = None
        if dt is not None:
            if not (np.isfinite(dt) and dt > 0):
                raise ModelInputError(f"dt must be a positive step [s], got {dt!r}")
            pl = self.config.power_law
            _, conductance, _ = power_law(
                self.system.incidence @ current, self._width, self._length, self._state["kc_bar"], pl.ec, pl.n
            )
            response = _forces.step_response(self.system, conductance, dt)
        return _forces.stiffness_matrix(
            self.system, current, theta, b, self.config.field.angle, b_self, response=response
        )

    def magnetisation(self, theta=None) -> np.ndarray:
        """(3,) magnetic moment Σ I_k S_k n̂_k [A·m²]."""
        return _forces.magnetisation(self.system, self._state["current"], self._check_theta(theta))

    def loss_power(self) -> float:
        """Σ_b V_b I_b of the present currents [W]."""
        ib = self.bar_currents()
        pl = self.config.power_law
        volt, _, _ = power_law(ib, self._width, self._length, self._state["kc_bar"], pl.ec, pl.n)
        return float(volt @ ib)

    def magnetic_energy(self) -> float:
        """½ Iᵀ L I [J] (self-inductive energy of the screening currents)."""
        current = self._state["current"]
        return 0.5 * float(current @ (self.system.inductance @ current))

    @_limited
    def outputs(self, theta=None) -> dict:
        """The model's outputs at orientation θ (default: the state's θ).

        torque [N·m] (about x), magnetisation (3,) [A·m²], loss_power [W], magnetic_energy [J],
        dissipated_energy [J], source_work [J] (−Σ I·ΔΦ: work of the field and of rotations on the currents),
        numerical_dissipation [J] (½ΔIᵀLΔI of implicit Euler), max_k_over_kc [-], loop_currents (N,) [A].
        """
        theta = self._check_theta(theta)
        return {
            "torque": float(self.cell_torques(theta).sum()),
            "magnetisation": self.magnetisation(theta),
            "loss_power": self.loss_power(),
            "magnetic_energy": self.magnetic_energy(),
            "dissipated_energy": float(self._state["dissipated"]),
            "source_work": float(self._state["source_work"]),
            "numerical_dissipation": float(self._state["numerical"]),
            "max_k_over_kc": self.max_k_over_kc(),
            "loop_currents": self._state["current"].copy(),
        }


__all__ = ["PeecModel", "PeecConfig", "StepReport", "ConstantCriticalCurrent"]
