"""pythonfmu slave template of the master's linear test units, stepped exactly by matrix exponentials.

The builder (:func:`rebcosim.master.oscillator_units.build_test_fmu`) writes a copy of this file with ``KIND``,
``DEFAULTS`` and the class name filled in, under a module name unique to the build (two pythonfmu FMUs
whose scripts share a module name cannot live in one process, docs/theory/coupling.md §5.5).

Kinds (docs/theory/coupling.md §1 and §2.4; SI units, forces in N, displacements in m):

- ``mass``: m ẍ + d ẋ + c x = F. Input F; outputs x, v, energy ½mv² + ½cx², dissipation ∫ d v² dt.
  No direct feedthrough. (S1 of the two-mass oscillator; with c, d the 1-DOF mass of docs/theory/coupling.md §2.4.)
- ``coupled``: m ẍ + d ẋ + c x + c_k (x − x₁) + d_k (v − v₁) = 0, mass m₂ with the coupling element.
  Inputs x1, v1; outputs x, v, F = c_k (x − x₁) + d_k (v − v₁) (the force on mass 1, direct feedthrough),
  energy ½mv² + ½cx² + ½c_k(x − x₁)² (feedthrough), dissipation ∫ d v² + d_k (v − v₁)² dt. (S2.)
- ``algebraic``: F = −k θ, energy ½kθ², no state (the PEEC-like algebraic force of docs/theory/coupling.md §2.4).

Stepping: with w = (z, u, r), u(s) = u₀ + r s over the step, ẇ = Â w is linear, so z(t+H) = (e^{ÂH} w)_z is
exact for constant (r = 0) and ramp inputs; the dissipated energy ∫ wᵀQw ds = w₀ᵀ (F₂₂ᵀF₁₂) w₀ with
[[F₁₁, F₁₂], [0, F₂₂]] = exp([[−Âᵀ, Q], [0, Â]] H) (Van Loan 1978, Theorem 1). The exponential is this
module's own Taylor :func:`expm`, independent of scipy's Padé expm used by the analytic references.

``input_hold`` ("zoh" | "interpolate"): with "interpolate" the input set before doStep(t, H) is the value at
t + H and the unit ramps linearly from the input of its previous step (docs/design.md §3.3).

A step is discarded (fmi2Discard) when it overlaps (discard_start, discard_stop) and H > discard_max_step
[s]: the hook for the master's step-cut tests. Each doStep waits ``step_wall`` seconds of wall time first (a slow
unit, for the tests that send a signal while a unit is inside doStep).
"""

import io
import time

import numpy as np
from pythonfmu.enums import Fmi2Status
from pythonfmu.fmi2slave import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real, String

KIND = "mass"  # replaced by the builder
DEFAULTS = {}  # replaced by the builder
HAS_INPUT_HOLD = True  # replaced by the builder: False gives a plain ZOH unit, as other tools' FMUs are

COMMON = {"discard_start": 0.0, "discard_stop": 0.0, "discard_max_step": 0.0, "step_wall": 0.0}
SPECS = {
    "mass": {
        "params": {"m": 1.0, "c": 1.0, "d": 0.0, "x0": 0.0, "v0": 0.0},
        "inputs": ["F"],
        "outputs": ["x", "v", "energy", "dissipation"],
        "feedthrough": [],
    },
    "coupled": {
        "params": {"m": 1.0, "c": 1.0, "d": 0.0, "ck": 10.0, "dk": 0.0, "x0": 0.0, "v0": 0.0},
        "inputs": ["x1", "v1"],
        "outputs": ["x", "v", "F", "energy", "dissipation"],
        "feedthrough": ["F", "energy"],
    },
    "algebraic": {
        "params": {"k": 1.0},
        "inputs": ["theta"],
        "outputs": ["F", "energy", "dissipation"],
        "feedthrough": ["F", "energy"],
    },
}


def expm(M):
    """e^M by scaling and squaring with a degree-16 Taylor polynomial (truncation ≤ 0.25¹⁷/17! ≈ 5e-25 after
    scaling ‖M‖₁ ≤ 1/4; Moler & Van Loan 2003, method 3). Plain matmuls: scipy's expm stalls for ~20 ms per
    call in threaded LAPACK on a loaded 2-core machine, ~200× this."""
    norm = float(np.abs(M).sum(axis=0).max()) if M.size else 0.0
    squarings = max(0, int(np.ceil(np.log2(norm / 0.25)))) if norm > 0.25 else 0
    A = M / 2.0**squarings
    eye = np.eye(M.shape[0])
    E = eye.copy()
    for k in range(16, 0, -1):
        E = eye + (A @ E) / k
    for _ in range(squarings):
        E = E @ E
    return E


def system(kind, p):
    """(A, B, Q, P): ż = Az + Bu; dissipation rate [z;u]ᵀQ[z;u]; stored energy ½[z;u]ᵀP[z;u]."""
    if kind == "mass":
        m, c, d = p["m"], p["c"], p["d"]
        A = np.array([[0.0, 1.0], [-c / m, -d / m]])
        B = np.array([[0.0], [1.0 / m]])
        Q = np.diag([0.0, d, 0.0])
        P = np.diag([c, m, 0.0])
    elif kind == "coupled":
        m, c, d, ck, dk = p["m"], p["c"], p["d"], p["ck"], p["dk"]
        A = np.array([[0.0, 1.0], [-(c + ck) / m, -(d + dk) / m]])
        B = np.array([[0.0, 0.0], [ck / m, dk / m]])
        Q = np.zeros((4, 4))  # [x, v, x1, v1]: d v² + dk (v − v1)²
        Q[1, 1] = d + dk
        Q[3, 3] = dk
        Q[1, 3] = Q[3, 1] = -dk
        P = np.zeros((4, 4))  # c x² + m v² + ck (x − x1)²
        P[0, 0] = c + ck
        P[1, 1] = m
        P[2, 2] = ck
        P[0, 2] = P[2, 0] = -ck
    else:
        k = p["k"]
        A = np.zeros((0, 0))
        B = np.zeros((0, 1))
        Q = np.zeros((1, 1))
        P = np.array([[k]])
    return A, B, Q, P


class LinearTestUnit(Fmi2Slave):
    description = "rebcosim master test unit (exact linear stepping)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        spec = SPECS[KIND]
        self._params = {**spec["params"], **COMMON, **{k: v for k, v in DEFAULTS.items()}}
        names = list(self._params) + spec["inputs"] + spec["outputs"]
        self._index = {name: i for i, name in enumerate(names)}
        self._v = np.zeros(len(names))
        for name, value in self._params.items():
            self._v[self._index[name]] = value
        self._inputs = np.array([self._index[n] for n in spec["inputs"]])
        self._n = 0 if KIND == "algebraic" else 2
        self._z = np.zeros(self._n)
        self._u_prev = np.zeros(len(spec["inputs"]))
        self._dissipated = 0.0
        self._hold = "zoh"
        self._cache = {}
        for name in self._params:
            self.register_variable(
                Real(
                    name,
                    causality=Fmi2Causality.parameter,
                    variability=Fmi2Variability.fixed,
                    start=self._params[name],
                    getter=self._getter(name),
                    setter=self._setter(name),
                )
            )
        for name in spec["inputs"]:
            self.register_variable(
                Real(
                    name, causality=Fmi2Causality.input, start=0.0, getter=self._getter(name), setter=self._setter(name)
                )
            )
        for name in spec["outputs"]:
            self.register_variable(
                Real(
                    name,
                    causality=Fmi2Causality.output,
                    initial=Fmi2Initial.calculated,
                    getter=self._getter(name),
                )
            )
        if not HAS_INPUT_HOLD:
            return
        self.register_variable(
            String(
                "input_hold",
                causality=Fmi2Causality.parameter,
                variability=Fmi2Variability.fixed,
                start="zoh",
                getter=lambda: self._hold,
                setter=self._set_hold,
            )
        )

    # -- variables --------------------------------------------------------------------------------------
    def _getter(self, name):
        i = self._index[name]

        def get():
            self._refresh()
            return float(self._v[i])

        return get

    def _setter(self, name):
        i = self._index[name]

        def set_(value):
            self._v[i] = value

        return set_

    def _set_hold(self, value):
        if value not in ("zoh", "interpolate"):
            raise ValueError(f"input_hold = {value!r}: must be 'zoh' or 'interpolate'")
        self._hold = value

    def get_real(self, vrs):
        self._refresh()
        return self._v[list(vrs)].tolist()  # pythonfmu's C++ side needs a list (docs/theory/coupling.md §5.1)

    def set_real(self, vrs, values):
        self._v[list(vrs)] = values

    def _p(self):
        return {name: float(self._v[self._index[name]]) for name in self._params}

    def _refresh(self):
        """Outputs from the state and the *current* inputs (feedthrough outputs are never a step late)."""
        v, ix = self._v, self._index
        u = v[self._inputs]
        if KIND == "mass":
            x, vel = self._z
            v[ix["x"]], v[ix["v"]] = x, vel
            zu = np.array([x, vel, u[0]])
        elif KIND == "coupled":
            x, vel = self._z
            p = self._p()
            v[ix["x"]], v[ix["v"]] = x, vel
            v[ix["F"]] = p["ck"] * (x - u[0]) + p["dk"] * (vel - u[1])
            zu = np.array([x, vel, u[0], u[1]])
        else:
            v[ix["F"]] = -v[ix["k"]] * u[0]
            zu = u.copy()
        _, _, _, P = self._matrices()
        v[ix["energy"]] = 0.5 * zu @ P @ zu
        v[ix["dissipation"]] = self._dissipated

    def _matrices(self):
        key = tuple(self._v[: len(self._params)])
        if key not in self._cache:
            self._cache = {key: system(KIND, self._p())}
        return self._cache[key]

    # -- life cycle -------------------------------------------------------------------------------------
    def enter_initialization_mode(self):
        self._start()

    def exit_initialization_mode(self):
        self._start()

    def _start(self):
        if self._n:
            self._z[:] = [self._v[self._index["x0"]], self._v[self._index["v0"]]]
        self._u_prev = self._v[self._inputs].copy()
        self._dissipated = 0.0

    def _propagators(self, H):
        """(e^{ÂH}, ∫₀ᴴ e^{Âᵀs} Q̂ e^{Âs} ds) for w = (z, u, r), cached per H and parameter set."""
        A, B, Q, _ = self._matrices()
        key = ("prop", H)
        cached = self._cache.get(key)
        if cached is not None:
            return cached
        n, m = self._n, B.shape[1]
        size = n + 2 * m
        Ahat = np.zeros((size, size))
        Ahat[:n, :n] = A
        Ahat[:n, n : n + m] = B
        Ahat[n : n + m, n + m :] = np.eye(m)
        Qhat = np.zeros((size, size))
        Qhat[: n + m, : n + m] = Q
        big = np.zeros((2 * size, 2 * size))
        big[:size, :size] = -Ahat.T
        big[:size, size:] = Qhat
        big[size:, size:] = Ahat
        E = expm(big * H)
        F12, F22 = E[:size, size:], E[size:, size:]
        result = (F22, F22.T @ F12)
        if len(self._cache) > 64:  # grid steps t₀ + k·H differ in the last bits: bound the cache
            self._cache = {k: v for k, v in self._cache.items() if k[0] != "prop"}
        self._cache[key] = result
        return result

    def do_step(self, current_time, step_size):
        p = self._p()
        if p["step_wall"] > 0:
            time.sleep(p["step_wall"])
        if p["discard_stop"] > p["discard_start"] and step_size > p["discard_max_step"]:
            if current_time < p["discard_stop"] and current_time + step_size > p["discard_start"]:
                self.log(
                    f"step of {step_size:g} s at t = {current_time:g} s refused: at most discard_max_step = "
                    f"{p['discard_max_step']:g} s between discard_start and discard_stop",
                    Fmi2Status.discard,
                )
                return False
        u_end = self._v[self._inputs].copy()
        if self._hold == "interpolate":
            u0, r = self._u_prev, (u_end - self._u_prev) / step_size
        else:
            u0, r = u_end, np.zeros_like(u_end)
        if KIND == "algebraic":
            self._u_prev = u_end
            return True
        Phi, W = self._propagators(step_size)
        w0 = np.concatenate([self._z, u0, r])
        self._dissipated += float(w0 @ W @ w0)
        self._z = (Phi @ w0)[: self._n]
        self._u_prev = u_end
        return True

    # -- FMU state: copies (docs/theory/coupling.md §5.2 pitfall 1), serialised as npz, read without pickle ------------
    def _get_fmu_state(self):
        return {
            "v": self._v.copy(),
            "z": self._z.copy(),
            "u_prev": self._u_prev.copy(),
            "dissipated": self._dissipated,
            "hold": self._hold,
        }

    def _set_fmu_state(self, state):
        self._v = state["v"].copy()
        self._z = state["z"].copy()
        self._u_prev = state["u_prev"].copy()
        self._dissipated = state["dissipated"]
        self._hold = state["hold"]

    @staticmethod
    def _fmu_state_to_bytes(state):
        buffer = io.BytesIO()
        np.savez(buffer, **state)  # the arrays as they are, the float and the string as 0-d arrays
        return buffer.getvalue()

    @staticmethod
    def _fmu_state_from_bytes(state):
        with np.load(io.BytesIO(bytes(state)), allow_pickle=False) as archive:
            arrays = {name: archive[name] for name in archive.files}
        return {"v": arrays["v"], "z": arrays["z"], "u_prev": arrays["u_prev"],
                "dissipated": float(arrays["dissipated"]), "hold": str(arrays["hold"])}  # fmt: skip
