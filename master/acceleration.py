"""Coupling acceleration of the fixed-point iteration u ← G(u), behind one small interface (preCICE style).

The scheme calls, per macro-step: :meth:`start_step`, then :meth:`accelerate` once per non-converged
iteration (with the input u and the output G(u) of that evaluation), then :meth:`end_step` when the step is
accepted. An acceleration never sees a unit. :meth:`state`/:meth:`restore` make it checkpointable.

- :class:`NoAcceleration` — u ← G(u).
- :class:`ConstantRelaxation` — u ← u + ω r, r = G(u) − u.
- :class:`Aitken` — dynamic ω (Küttler & Wall 2008, eq. 44): ω_k = −ω_{k−1} r_{k−1}ᵀ(r_k − r_{k−1}) / ‖r_k − r_{k−1}‖².
- :class:`IQNILS` — interface quasi-Newton with an inverse Jacobian from least squares (Degroote, Bathe &
  Vierendeels 2009): u ← G(u) + W α, α = argmin ‖V α + r‖, with V the residual differences and W the
  output differences of this step and of the last ``reuse`` steps; QR2 filter (Haelterman et al. 2016).
  For a linear G, Anderson/IQN-ILS is equivalent to GMRES (Walker & Ni 2011): ≤ m + 1 updates for m unknowns.

>>> import numpy as np
>>> acc = Aitken(initial_relaxation=0.5)          # G(u) = 3 − 2u: plain iteration diverges (|a| = 2)
>>> acc.initialize(1); acc.start_step()
>>> u = np.array([0.0])
>>> for _ in range(2):
...     u = acc.accelerate(u, 3 - 2 * u)
>>> float(u[0])                                  # the fixed point u* = 1 after two updates
1.0
"""

from __future__ import annotations

import numpy as np

from .config import AccelerationConfig


class Acceleration:
    """Interface; the base class is plain fixed-point iteration."""

    relaxation: float | None = None
    #: whether its updates depend on what earlier evaluations taught it (a restart only changes those)
    learns: bool = False

    def initialize(self, size: int) -> None:
        """Size of the accelerated vector (number of coupling scalars)."""
        self.size = size

    def start_step(self) -> None:
        """A new macro-step begins (iteration index back to 0)."""

    def accelerate(self, u: np.ndarray, g: np.ndarray) -> np.ndarray:
        """Next iterate from the last input ``u`` and its output ``g`` = G(u)."""
        self.relaxation = 1.0
        return g.copy()

    def end_step(self) -> None:
        """The step was accepted (IQN-ILS keeps its columns for reuse)."""

    def forget(self) -> bool:
        """Drop what was learnt in earlier macro-steps (after a failed step, before it is cut); True if anything
        was dropped, so that retrying the same step starts from a different iteration."""
        return False

    def restart(self, u: np.ndarray, g: np.ndarray) -> np.ndarray:
        """The iteration stagnates: start it again from the input ``u`` and output ``g`` = G(u) of its best
        evaluation, without what it has learnt (the master's stagnation rule, :mod:`.cosim`); the next iterate."""
        self.start_step()
        return self.accelerate(u, g)

    def state(self) -> dict:
        return {"relaxation": self.relaxation}

    def restore(self, state: dict) -> None:
        self.relaxation = state["relaxation"]

    def log_columns(self) -> dict:
        """Extra per-step log entries (preCICE iterations.log columns)."""
        return {}


NoAcceleration = Acceleration


class ConstantRelaxation(Acceleration):
    """u ← u + ω (G(u) − u)."""

    def __init__(self, relaxation: float):
        self.omega = relaxation

    def accelerate(self, u, g):
        self.relaxation = self.omega
        return u + self.omega * (g - u)


class Aitken(Acceleration):
    """Aitken's Δ² dynamic relaxation (Küttler & Wall 2008); ω restarts at ``initial_relaxation`` per step,
    bounded by the last step's |ω| (preCICE's choice)."""

    learns = True

    def __init__(self, initial_relaxation: float):
        self.initial = initial_relaxation
        self.last_step_omega = initial_relaxation
        self._r_prev = None

    def start_step(self):
        self._r_prev = None
        self.relaxation = None

    def accelerate(self, u, g):
        r = g - u
        if self._r_prev is None:
            omega = np.sign(self.last_step_omega) * min(abs(self.last_step_omega), self.initial)
        else:
            dr = r - self._r_prev
            denom = float(dr @ dr)
            omega = self.relaxation if denom == 0 else -self.relaxation * float(self._r_prev @ dr) / denom
        self._r_prev = r
        self.relaxation = float(omega)
        return u + omega * r

    def end_step(self):
        if self.relaxation is not None:
            self.last_step_omega = self.relaxation

    def forget(self):
        dropped = self.last_step_omega != self.initial
        self.last_step_omega = self.initial
        return dropped

    def state(self):
        return {"relaxation": self.relaxation, "last_step_omega": self.last_step_omega}

    def restore(self, state):
        self.relaxation = state["relaxation"]
        self.last_step_omega = state["last_step_omega"]
        self._r_prev = None


class IQNILS(Acceleration):
    """Interface quasi-Newton, inverse least-squares (Degroote et al. 2009), with reuse and a QR2 filter."""

    learns = True

    def __init__(self, initial_relaxation: float, reuse: int = 0, filter_tol: float = 1e-10, max_columns: int = 100):
        self.initial = initial_relaxation
        self.reuse = reuse
        self.filter_tol = filter_tol
        self.max_columns = max_columns
        self.past: list[tuple[np.ndarray, np.ndarray]] = []  # (V, W) of accepted past steps, newest last
        self.columns = 0
        self.restarts = 0  # restarts in the current step

    def start_step(self):
        self._r_prev = None
        self._g_prev = None
        self._V: list[np.ndarray] = []
        self._W: list[np.ndarray] = []
        self.relaxation = None
        self.restarts = 0

    def restart(self, u, g):
        """Drop every column (this step's and the reused ones) and go on from (u, G(u)) with the initial
        relaxation; the next columns are differences to this point."""
        self._V, self._W, self.past = [], [], []
        self._r_prev, self._g_prev = g - u, g.copy()
        self.restarts += 1
        self.columns = 0
        self.relaxation = self.initial
        return u + self.initial * (g - u)

    def accelerate(self, u, g):
        r = g - u
        if self._r_prev is not None:
            self._V.insert(0, r - self._r_prev)  # newest first
            self._W.insert(0, g - self._g_prev)
        self._r_prev, self._g_prev = r, g.copy()
        V_cols = list(self._V)
        W_cols = list(self._W)
        for V_past, W_past in reversed(self.past):
            V_cols.extend(V_past.T)
            W_cols.extend(W_past.T)
        V_cols, W_cols = V_cols[: self.max_columns], W_cols[: self.max_columns]
        V, W = _qr2_filter(V_cols, W_cols, self.filter_tol)
        self.columns = 0 if V is None else V.shape[1]
        if V is None:
            self.relaxation = self.initial
            return u + self.initial * r
        Q, R = np.linalg.qr(V)
        alpha = np.linalg.solve(R, -(Q.T @ r))
        self.relaxation = None
        return g + W @ alpha

    def end_step(self):
        if self.reuse > 0 and self._V:
            self.past.append((np.array(self._V).T, np.array(self._W).T))
            del self.past[: -self.reuse]

    def forget(self):
        """The reused columns describe the coupled map of earlier steps; across a field reversal or a change of the
        plastic state they can point the first updates the wrong way: drop them."""
        dropped = bool(self.past)
        self.past = []
        return dropped

    def state(self):
        return {"past": [(V.copy(), W.copy()) for V, W in self.past]}

    def restore(self, state):
        self.past = [(V.copy(), W.copy()) for V, W in state["past"]]

    def log_columns(self):
        return {"qn_columns": self.columns, "qn_restarts": self.restarts}


def _qr2_filter(V_cols, W_cols, tol):
    """Drop columns (newest kept first) whose part orthogonal to the kept ones is below tol·‖column‖."""
    kept_V, kept_W, basis = [], [], []
    for v, w in zip(V_cols, W_cols, strict=True):
        norm = float(np.linalg.norm(v))
        if norm == 0:
            continue
        q = v.copy()
        for b in basis:  # modified Gram–Schmidt
            q -= (b @ q) * b
        rest = float(np.linalg.norm(q))
        if rest < tol * norm:
            continue
        basis.append(q / rest)
        kept_V.append(v)
        kept_W.append(w)
    if not kept_V:
        return None, None
    return np.array(kept_V).T, np.array(kept_W).T


def make_acceleration(config: AccelerationConfig) -> Acceleration:
    """The acceleration an :class:`AccelerationConfig` describes."""
    if config.kind == "constant":
        return ConstantRelaxation(config.relaxation)
    if config.kind == "aitken":
        return Aitken(config.initial_relaxation)
    if config.kind == "iqn_ils":
        return IQNILS(config.initial_relaxation, config.reuse, config.filter_tol, config.max_columns)
    return Acceleration()
