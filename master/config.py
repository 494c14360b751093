"""Validated configuration objects of the co-simulation driver (one frozen dataclass per concern).

Each dataclass checks itself in ``__post_init__`` and raises :class:`~rebcosim.master.errors.ConfigError`
naming the key, the value and the allowed range, so a bad setting fails at set-up, never mid-run.
Defaults carry their reason in a comment. They are the only declaration of them: the scenario schema
(:mod:`rebcosim.master.scenario`, and so docs/scenarios.md) reads its defaults and choices from here.

>>> SchemeConfig(kind="gauss_seidel", order=("s1", "s2")).hold
'zoh'
>>> StepConfig(H=1e-3).H_min
0.001
>>> AccelerationConfig(kind="aitken", initial_relaxation=1.5)
Traceback (most recent call last):
...
rebcosim.master.errors.ConfigError: acceleration.initial_relaxation = 1.5: must be in (0, 1]
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from .errors import ConfigError

SCHEMES = ("jacobi", "gauss_seidel")
HOLDS = ("zoh", "extrapolate", "interpolate")
READ_ORDERS = ("inputs_first", "outputs_first")
PREDICTORS = ("constant", "linear")
ITERATIONS = ("none", "fixed", "tolerance")
MEASURES = ("wrms", "absolute", "relative")
CRITERIA = ("residual", "error")  # what a converged iteration bounds (ConvergenceConfig.criterion)
ACCELERATIONS = ("none", "constant", "aitken", "iqn_ils")
STEP_MODES = ("fixed", "adaptive")
STEP_ERRORS = ("none", "hold")  # the error estimate of a fixed step (StepConfig.error)


def _choice(key: str, value, allowed) -> None:
    if value not in allowed:
        raise ConfigError(f"{key} = {value!r}: must be one of {', '.join(map(repr, allowed))}")


def _positive(key: str, value, *, allow_zero: bool = False) -> None:
    ok = isinstance(value, (int, float)) and math.isfinite(value) and (value >= 0 if allow_zero else value > 0)
    if not ok:
        raise ConfigError(f"{key} = {value!r}: must be a finite number {'≥' if allow_zero else '>'} 0")


@dataclass(frozen=True)
class Connection:
    """``source_unit.source_vars[i] → target_unit.target_vars[i]`` for every i (a vector port when len > 1)."""

    source_unit: str
    source_vars: tuple[str, ...]
    target_unit: str
    target_vars: tuple[str, ...]

    def __post_init__(self):
        object.__setattr__(self, "source_vars", tuple(self.source_vars))
        object.__setattr__(self, "target_vars", tuple(self.target_vars))
        if len(self.source_vars) != len(self.target_vars) or not self.source_vars:
            raise ConfigError(
                f"connection {self.label}: {len(self.source_vars)} source variable(s) but "
                f"{len(self.target_vars)} target variable(s); they must match and be ≥ 1"
            )
        if self.source_unit == self.target_unit:
            raise ConfigError(f"connection {self.label}: a unit cannot feed itself")

    @property
    def label(self) -> str:
        """``"s1.x → s2.x1"`` (first variable of each side; ``…`` marks a vector)."""
        more = "…" if len(self.source_vars) > 1 else ""
        return f"{self.source_unit}.{self.source_vars[0]}{more} → {self.target_unit}.{self.target_vars[0]}{more}"

    @property
    def source(self) -> str:
        """``"unit.var"`` of the first source variable: how a :class:`PowerBond` names this connection."""
        return f"{self.source_unit}.{self.source_vars[0]}"


@dataclass(frozen=True)
class PowerBond:
    """A force/displacement pair of connections whose product is power (Sadjina et al. 2017, ECCO).

    ``force`` names the connection carrying the generalised force F (``"unit.var"`` of its first source
    variable, see :attr:`Connection.source`), from unit B to unit A; ``displacement`` the connection carrying
    the conjugate displacement x from A to B. The master logs the energy residuals of both ports per step
    (docs/theory/coupling.md §3): they add up to the total energy drift of the coupled system.
    """

    force: str
    displacement: str


@dataclass(frozen=True)
class ConvergenceConfig:
    """When a coupling iteration has converged; the residual is r = G(u) − u on the accelerated data.

    - ``absolute``: ‖r‖₂ ≤ abs_tol;
    - ``relative``: ‖r‖₂ ≤ rel_tol·‖G(u)‖₂;
    - ``wrms`` (MasterSim, CVODE): sqrt(mean((rᵢ / (abs_tol + rel_tol·|G(u)ᵢ|))²)) ≤ 1.

    ``criterion`` says what must be within the tolerance for the step to be accepted:

    - ``residual``: r;
    - ``error``: r, and the acceleration's estimate of the error left in the accepted values G(u), the distance
      u⁺ − G(u) to the iterate it would try next (docs/theory/coupling.md §2.5). For a linear map of Jacobian J
      the accepted values miss the fixed point by −J(I − J)⁻¹r, which is what a secant model predicts once it has
      seen the slow modes (Aitken: (ω − 1)·r → λ/(1 − λ)·r along a mode contracting by λ). Near λ = 1 that is many
      times r, so a residual within the tolerance can leave an error that is not; ``error`` bounds it, at the cost
      of the evaluations it takes. Without a secant model (``none``, or IQN-ILS's first update relaxed by 1) the
      estimate is (ω − 1)·r and adds nothing at ω = 1.
    """

    measure: str = "wrms"
    abs_tol: float = 1e-10  # below the 1e-8 displacement scale of the tape; MasterSim's default absTol is 1e-6
    rel_tol: float = 1e-8
    criterion: str = "residual"  # preCICE's and MasterSim's test

    def __post_init__(self):
        _choice("convergence.measure", self.measure, MEASURES)
        _choice("convergence.criterion", self.criterion, CRITERIA)
        _positive("convergence.abs_tol", self.abs_tol, allow_zero=self.measure == "relative")
        _positive("convergence.rel_tol", self.rel_tol, allow_zero=self.measure == "absolute")


@dataclass(frozen=True)
class AccelerationConfig:
    """Coupling acceleration of the fixed-point iteration (preCICE's acceleration options).

    - ``none``: u ← G(u);
    - ``constant``: u ← u + ω·r with ω = ``relaxation``;
    - ``aitken``: dynamic ω (Küttler & Wall 2008), first ω of a step = ``initial_relaxation``;
    - ``iqn_ils``: interface quasi-Newton, least squares (Degroote et al. 2009) over the columns of this step
      and of the last ``reuse`` steps; columns whose QR diagonal falls below ``filter_tol``·‖column‖ are dropped
      (QR2 filter); the first iteration without columns relaxes with ``initial_relaxation``.
    """

    kind: str = "none"
    relaxation: float = 1.0
    initial_relaxation: float = 0.1  # robust start for Aitken/IQN (preCICE acceleration docs)
    reuse: int = 0  # past time windows kept for IQN-ILS (preCICE: time-windows-reused, default 0)
    filter_tol: float = 1e-10  # preCICE's QR2 filter default limit
    max_columns: int = 100

    def __post_init__(self):
        _choice("acceleration.kind", self.kind, ACCELERATIONS)
        for key in ("relaxation", "initial_relaxation"):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and 0 < value <= 1):
                raise ConfigError(f"acceleration.{key} = {value!r}: must be in (0, 1]")
        if not (isinstance(self.reuse, int) and self.reuse >= 0):
            raise ConfigError(f"acceleration.reuse = {self.reuse!r}: must be an integer ≥ 0")
        _positive("acceleration.filter_tol", self.filter_tol)
        if not (isinstance(self.max_columns, int) and self.max_columns >= 1):
            raise ConfigError(f"acceleration.max_columns = {self.max_columns!r}: must be an integer ≥ 1")


@dataclass(frozen=True)
class SchemeConfig:
    """How one macro-step couples the units.

    - ``kind``: ``jacobi`` (all units step from tₙ values) or ``gauss_seidel`` (in ``order``; later units see
      the new outputs of earlier ones). ``order`` empty: the order of the ``units`` dict.
    - ``hold``: ``zoh`` (hold the latest value), ``extrapolate`` (first-order extrapolation from tₙ₋₁, tₙ;
      non-iterative schemes), ``interpolate`` (the unit ramps linearly from its previous input to the value
      set, via its ``input_hold`` parameter; needs iteration or a Gauss–Seidel successor).
    - ``iteration``: ``none``; ``fixed`` (exactly ``max_iterations`` evaluations with rollback); ``tolerance``
      (until ``convergence`` holds, at most ``max_iterations``).
    - ``read_order``: when a unit with direct feedthrough (an output depending on an input, e.g. PEEC's F(θ)) has
      its outputs read in a non-iterated pass. ``inputs_first`` (default): after the steps, the new inputs are
      set into it and its outputs read again, so the value passed on is F(sₙ₊₁, θₙ₊₁) — no extra delay
      (docs/theory/coupling.md §2.6). ``outputs_first``: every output is read right after the steps, before any new
      input is set, so F(sₙ₊₁, θₙ) is passed on — the order of libcosim's and ecos's fixed-step algorithms, for
      comparing with them. The two differ only for units with direct feedthrough; with iteration the inputs
      are the iterate and both orders give the same pass.
    - ``predictor``: the first iterate of an iterated step: ``constant`` (the coupling values at tₙ) or ``linear``
      (extrapolated from tₙ₋₁ and tₙ to tₙ₊₁; where there is no tₙ₋₁ yet, the values at tₙ).
    - ``bonds``: power bonds whose energy residuals are logged per step.
    """

    kind: str = "jacobi"
    order: tuple[str, ...] = ()
    hold: str = "zoh"
    iteration: str = "none"
    max_iterations: int = 1
    predictor: str = "constant"
    convergence: ConvergenceConfig = field(default_factory=ConvergenceConfig)
    acceleration: AccelerationConfig = field(default_factory=AccelerationConfig)
    bonds: tuple[PowerBond, ...] = ()
    read_order: str = "inputs_first"  # F read after the new θ: no extra delay (docs/theory/coupling.md §2.6)

    def __post_init__(self):
        object.__setattr__(self, "order", tuple(self.order))
        object.__setattr__(self, "bonds", tuple(self.bonds))
        _choice("scheme.kind", self.kind, SCHEMES)
        _choice("scheme.hold", self.hold, HOLDS)
        _choice("scheme.iteration", self.iteration, ITERATIONS)
        _choice("scheme.read_order", self.read_order, READ_ORDERS)
        _choice("scheme.predictor", self.predictor, PREDICTORS)
        if self.read_order == "outputs_first" and self.bonds:
            raise ConfigError(
                "scheme.read_order = 'outputs_first' with power bonds: the energy residuals need the force read "
                "at the new displacement (read_order = 'inputs_first')"
            )
        if not (isinstance(self.max_iterations, int) and self.max_iterations >= 1):
            raise ConfigError(f"scheme.max_iterations = {self.max_iterations!r}: must be an integer ≥ 1")
        if self.iteration == "none" and self.max_iterations != 1:
            raise ConfigError(f"scheme.max_iterations = {self.max_iterations}: must be 1 with iteration = 'none'")
        if self.hold == "extrapolate" and self.iteration != "none":
            raise ConfigError("scheme.hold = 'extrapolate' is for non-iterative schemes; iterate with 'interpolate'")
        if self.hold == "interpolate" and self.kind == "jacobi" and self.iteration == "none":
            raise ConfigError(
                "scheme.hold = 'interpolate' with a non-iterative Jacobi scheme has no end value to interpolate to; "
                "use iteration = 'fixed' or 'tolerance', or kind = 'gauss_seidel'"
            )
        if self.acceleration.kind != "none" and self.iteration == "none":
            raise ConfigError(f"scheme.acceleration.kind = {self.acceleration.kind!r} needs iteration ≠ 'none'")

    @property
    def iterative(self) -> bool:
        return self.iteration != "none"


@dataclass(frozen=True)
class StepConfig:
    """The macro-step.

    - ``fixed``: H throughout; a failed step (discard, doStep error, no convergence) is cut by ``cut_factor``
      while H ≥ ``H_min``, and the step grows back by ``factor_max`` per accepted step up to H.
    - ``adaptive``: step doubling (Richardson): one step H and two of H/2 from the same state; error
      e = WRMS(y_H − y_{H/2,H/2}; abs_tol, rel_tol) / (2^p − 1); accept if e ≤ 1;
      H_new = H·clip(safety·e^{−1/(p+1)}, factor_min, factor_max), bounded by [H_min, H_max].
      ``order`` p: 0 → from the hold (1 for ZOH, 2 for extrapolation/interpolation).

    ``H_start``: the first step [s] (default H); a fixed step then grows with the time since the start (H_start,
    H_start, 2·H_start, 4·H_start, … up to H: its ends t₀ + H_start·2ᵏ are ends of a run at H_start/4 too).
    Times in s. ``H_min`` default: H (fixed: no cuts), H·1e-6 (adaptive).

    ``error = "hold"`` (fixed steps): after each step the error of the held coupled input is estimated from the last
    three communication points (:meth:`~rebcosim.master.step_control.StepController.hold_error`, WRMS with
    ``abs_tol``/``rel_tol``); above 1 the step is taken again shorter, H·clip(safety·e^{−1/2}, factor_min, 1), not
    below H_min (where it is accepted with its estimate recorded); accepted steps grow back by
    clip(safety·e^{−1/2}, 1, factor_max) up to H without crossing the grid.
    """

    mode: str = "fixed"
    H: float = 1e-3
    H_start: float | None = None
    H_min: float | None = None
    H_max: float | None = None
    abs_tol: float = 1e-6
    rel_tol: float = 1e-4
    safety: float = 0.9  # MasterSim and Hairer–Wanner's usual safety factor
    factor_min: float = 0.2  # at most a 5× cut per rejection (Hairer–Wanner II.4)
    factor_max: float = 2.0  # at most doubling per accepted step
    cut_factor: float = 0.5  # step cut after a failed step
    order: int = 0
    error: str = "none"

    def __post_init__(self):
        _choice("step.mode", self.mode, STEP_MODES)
        _choice("step.error", self.error, STEP_ERRORS)
        if self.error != "none" and self.mode != "fixed":
            raise ConfigError(f"step.error = {self.error!r} applies to fixed steps (mode = 'fixed'), not {self.mode!r}")
        _positive("step.H", self.H)
        if self.H_min is None:
            object.__setattr__(self, "H_min", self.H if self.mode == "fixed" else self.H * 1e-6)
        if self.H_max is None:
            object.__setattr__(self, "H_max", self.H if self.mode == "fixed" else self.H * 1e3)
        if self.H_start is None:
            object.__setattr__(self, "H_start", self.H)
        _positive("step.H_start", self.H_start)
        _positive("step.H_min", self.H_min)
        _positive("step.H_max", self.H_max)
        if not self.H_min <= self.H <= self.H_max:
            raise ConfigError(f"step: need H_min ≤ H ≤ H_max, got {self.H_min!r} ≤ {self.H!r} ≤ {self.H_max!r}")
        if not self.H_min <= self.H_start <= self.H_max:
            raise ConfigError(
                f"step: need H_min ≤ H_start ≤ H_max, got {self.H_min!r} ≤ {self.H_start!r} ≤ {self.H_max!r}"
            )
        _positive("step.abs_tol", self.abs_tol)
        _positive("step.rel_tol", self.rel_tol, allow_zero=True)
        for key, lo, hi in (("safety", 0, 1), ("factor_min", 0, 1), ("cut_factor", 0, 1)):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and lo < value < hi or (key == "safety" and value == 1)):
                raise ConfigError(f"step.{key} = {value!r}: must be in ({lo}, {hi})")
        if not (isinstance(self.factor_max, (int, float)) and self.factor_max >= 1):
            raise ConfigError(f"step.factor_max = {self.factor_max!r}: must be ≥ 1")
        if not (isinstance(self.order, int) and self.order >= 0):
            raise ConfigError(f"step.order = {self.order!r}: must be an integer ≥ 0 (0: from the hold)")
