"""Analytic references for the coupling-scheme tests and the stability study (docs/theory/coupling.md §1–2).

With exact subsystem integration every scheme on the two-mass oscillator is a linear map zₙ₊₁ = M(H) zₙ,
z = (x₁, v₁, x₂, v₂); it is stable iff ρ(M) < 1. M is built from Φᵢ = e^{AᵢH} and the input integrals Γᵢ
(constant input) and Rᵢ (ramp input u(s) = s/H) of each subsystem (:func:`discretize`).

Schemes (the names the tests and the stability study use):

- ``"jacobi_zoh"`` — both units from tₙ values;
- ``"gs_zoh"`` — S1 first with Fₙ, S2 holds the new x₁ (GS₁₂);
- ``"gs_interp"`` — S1 with Fₙ, S2 interpolates x₁ from tₙ to tₙ₊₁;
- ``"iter_zoh"`` — iterated to convergence, end values held;
- ``"iter_foh"`` — iterated to convergence, inputs interpolated over the step (trapezoidal-like);
- ``"jacobi_extrap"`` — Jacobi with first-order extrapolation into units that ramp (``input_hold``): each
  unit ramps from its previous end value eₙ₋₁ to eₙ = 2uₙ − uₙ₋₁ (the master's ``hold = "extrapolate"``;
  not the J-FOH of docs/theory/coupling.md §2.3, which ramps from uₙ). State w = (zₙ, zₙ₋₁, eₙ₋₁), 11 × 11;
- ``"jacobi_extrap_mid"`` — the same for plain ZOH units: they hold the ramp's mean 1.5uₙ − 0.5uₙ₋₁.
  State w = (zₙ, zₙ₋₁), 8 × 8.

The extrapolating maps hold from the third communication point on (the first step has no history).

>>> round(stability_limit("jacobi_zoh", ck=10.0, d1=0.02, d2=0.02), 5)  # 4d/(3c_k) (coupling.md §2.3)
0.00267
>>> bool(abs(algebraic_det(0.3, m=1.0, c=1.0, d=0.0, k=10.0) - (1 + 10 * (1 - np.cos(0.3)))) < 1e-12)
True
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

SCHEMES = ("jacobi_zoh", "gs_zoh", "gs_interp", "iter_zoh", "iter_foh", "jacobi_extrap", "jacobi_extrap_mid")


def discretize(A: np.ndarray, B: np.ndarray, H: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Φ, Γ, R) of ż = Az + Bu over one step H [s]: z(H) = Φz₀ + Γu (constant u) or + R u (u(s) = u·s/H)."""
    n, m = A.shape[0], B.shape[1]
    big = np.zeros((n + 2 * m, n + 2 * m))
    big[:n, :n] = A
    big[:n, n : n + m] = B
    big[n : n + m, n + m :] = np.eye(m) / H
    E = expm(big * H)
    return E[:n, :n], E[:n, n : n + m], E[:n, n + m :]


def amplification(
    H: float,
    scheme: str = "jacobi_zoh",
    m1: float = 1.0,
    m2: float = 1.0,
    c1: float = 1.0,
    c2: float = 1.0,
    ck: float = 10.0,
    d1: float = 0.02,
    d2: float = 0.02,
) -> np.ndarray:
    """Amplification matrix M(H) of a coupling scheme on the two-mass oscillator (force/displacement coupling,
    d_k = 0): 4 × 4 on z, larger for the extrapolating schemes (module docstring). Masses [kg], stiffnesses
    [N/m], dampings [N·s/m], H [s]."""
    if scheme not in SCHEMES:
        raise ValueError(f"scheme = {scheme!r}: must be one of {SCHEMES}")
    A1 = np.array([[0.0, 1.0], [-c1 / m1, -d1 / m1]])
    B1 = np.array([[0.0], [1.0 / m1]])
    A2 = np.array([[0.0, 1.0], [-(c2 + ck) / m2, -d2 / m2]])
    B2 = np.array([[0.0, 0.0], [ck / m2, 0.0]])
    K = np.array([[-ck, 0.0, ck, 0.0]])  # F = K z: the force on m1
    e1 = np.eye(4)[:2]  # S2's input (x1, v1) = e1 z
    P1, G1, R1 = discretize(A1, B1, H)
    P2, G2, R2 = discretize(A2, B2, H)
    Z = np.zeros((2, 2))
    S1, S2 = np.hstack([P1, Z]), np.hstack([Z, P2])
    r1 = S1 + G1 @ K  # S1 with Fₙ held
    if scheme == "jacobi_zoh":
        return np.vstack([r1, S2 + G2 @ e1])
    if scheme == "gs_zoh":
        return np.vstack([r1, S2 + G2 @ r1])
    if scheme == "gs_interp":  # x1 ramps from x1ₙ (e1 z) to x1ₙ₊₁ (r1 z)
        return np.vstack([r1, S2 + (G2 - R2) @ e1 + R2 @ r1])
    C = np.vstack([K, e1])  # all coupling values from z
    Gb, Rb = np.zeros((4, 3)), np.zeros((4, 3))
    Gb[:2, :1], Gb[2:, 1:] = G1, G2
    Rb[:2, :1], Rb[2:, 1:] = R1, R2
    S = np.vstack([S1, S2])
    if scheme == "jacobi_extrap":  # z⁺ = S z + (Gb − Rb) eₙ₋₁ + Rb eₙ, eₙ = 2C zₙ − C zₙ₋₁
        M = np.zeros((11, 11))
        M[:4, :4] = S + 2 * Rb @ C
        M[:4, 4:8] = -Rb @ C
        M[:4, 8:] = Gb - Rb
        M[4:8, :4] = np.eye(4)
        M[8:, :4] = 2 * C
        M[8:, 4:8] = -C
        return M
    if scheme == "jacobi_extrap_mid":  # z⁺ = S z + Gb (1.5 C zₙ − 0.5 C zₙ₋₁)
        M = np.zeros((8, 8))
        M[:4, :4] = S + 1.5 * Gb @ C
        M[:4, 4:] = -0.5 * Gb @ C
        M[4:, :4] = np.eye(4)
        return M
    if scheme == "iter_zoh":  # z⁺ = S z + Gb C z⁺
        return np.linalg.solve(np.eye(4) - Gb @ C, S)
    return np.linalg.solve(np.eye(4) - Rb @ C, S + (Gb - Rb) @ C)  # ramp from C z to C z⁺


def spectral_radius(M: np.ndarray) -> float:
    """max |λ(M)|."""
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def rho(H: float, scheme: str = "jacobi_zoh", **params) -> float:
    """ρ(M(H)) of :func:`amplification`."""
    return spectral_radius(amplification(H, scheme, **params))


def stability_limit(
    scheme: str, H_low: float = 1e-7, H_high: float | None = None, rtol: float = 1e-6, **params
) -> float:
    """Smallest H [s] with ρ(M(H)) = 1, by bisection between a stable H_low and an unstable H_high (default:
    the first of H_low·2ᵏ that is unstable). Raises ValueError if none is found below 1e3·H_low·…"""
    if rho(H_low, scheme, **params) >= 1:
        raise ValueError(f"stability_limit: scheme {scheme!r} is already unstable at H_low = {H_low}")
    if H_high is None:
        H_high = H_low
        for _ in range(60):
            H_high *= 2
            if rho(H_high, scheme, **params) >= 1:
                break
        else:
            raise ValueError(f"stability_limit: no instability found below H = {H_high}")
    while H_high - H_low > rtol * H_high:
        mid = 0.5 * (H_low + H_high)
        if rho(mid, scheme, **params) < 1:
            H_low = mid
        else:
            H_high = mid
    return 0.5 * (H_low + H_high)


def algebraic_amplification(H: float, m: float = 1.0, c: float = 1.0, d: float = 0.0, k: float = 10.0) -> np.ndarray:
    """M(H) (2 × 2) of the 1-DOF mass m θ'' + dθ' + cθ = Fₙ with the algebraic force Fₙ = −k θ(tₙ) held
    (docs/theory/coupling.md §2.4; Jacobi and GS coincide)."""
    A = np.array([[0.0, 1.0], [-c / m, -d / m]])
    B = np.array([[0.0], [1.0 / m]])
    P, G, _ = discretize(A, B, H)
    return P + G @ np.array([[-k, 0.0]])


def algebraic_det(H: float, m: float = 1.0, c: float = 1.0, d: float = 0.0, k: float = 10.0) -> float:
    """det M(H) of :func:`algebraic_amplification`; for d = 0 it equals 1 + (k/c)(1 − cos ωH), ω = √(c/m)."""
    return float(np.linalg.det(algebraic_amplification(H, m, c, d, k)))


def gs_slope(H: float, m1: float = 1.0, m2: float = 1.0, c1: float = 1.0, c2: float = 1.0, ck: float = 10.0) -> float:
    """Slope a(H) of the undamped GS fixed-point iteration on Fₙ₊₁ with end-value ZOH (docs/theory/coupling.md §2.5):
    a = −(c_k/c₁)(1 − cos ω₁H)·[1 − c_k(1 − cos ω₂H)/(c₂ + c_k)], ω₁² = c₁/m₁, ω₂² = (c₂ + c_k)/m₂."""
    w1, w2 = np.sqrt(c1 / m1), np.sqrt((c2 + ck) / m2)
    return float(-(ck / c1) * (1 - np.cos(w1 * H)) * (1 - ck * (1 - np.cos(w2 * H)) / (c2 + ck)))


def scenario_model(builds: dict, parameters, scheme, step):
    """(ρ(H) function, hashable key of the model and its parameters, 1/ω of its fastest mode [s]) of a scenario made
    of these units, when its scheme has a known amplification matrix here, else None.

    - units ``oscillator.mass`` + ``oscillator.coupled`` (d_k = 0): Jacobi-ZOH, GS-ZOH (mass first),
      GS with the coupled unit interpolating, and converged iteration with ZOH or interpolation;
    - units ``oscillator.mass`` + ``oscillator.algebraic``: the 1-DOF algebraic force without iteration
      (docs/theory/coupling.md §2.4).

    Parameters
    ----------
    builds : dict[str, str | None] — each unit's ``build`` by unit name (None: an FMU file, not one of these units)
    parameters : callable — ``parameters(unit)``: the unit's Real parameters by name [SI] (start values, then the
        scenario's own)
    scheme : SchemeConfig | None, step : StepConfig | None — the scenario's (rebcosim.master.config)
    """
    by_kind = {b: n for n, b in builds.items() if b}
    s = scheme
    if s is None or step is None or step.mode != "fixed" or set(builds.values()) - set(by_kind):
        return None
    if s.read_order != "inputs_first":  # the analytic maps read feedthrough outputs after the new inputs
        return None
    if set(by_kind) == {"oscillator.mass", "oscillator.coupled"}:
        p1 = parameters(by_kind["oscillator.mass"])
        p2 = parameters(by_kind["oscillator.coupled"])
        if p2.get("dk", 0.0) != 0.0:
            return None
        mass_first = tuple(s.order) and s.order[0] == by_kind["oscillator.mass"]
        name = None
        if s.iteration == "none":
            if s.kind == "jacobi" and s.hold == "zoh":
                name = "jacobi_zoh"
            elif s.kind == "gauss_seidel" and mass_first and s.hold in ("zoh", "interpolate"):
                name = "gs_zoh" if s.hold == "zoh" else "gs_interp"
        elif s.iteration == "tolerance" and s.hold in ("zoh", "interpolate"):
            name = "iter_zoh" if s.hold == "zoh" else "iter_foh"
        if name is None:
            return None
        params = dict(m1=p1["m"], c1=p1["c"], d1=p1["d"], m2=p2["m"], c2=p2["c"], d2=p2["d"], ck=p2["ck"])
        K = np.array([[params["c1"] + params["ck"], -params["ck"]], [-params["ck"], params["c2"] + params["ck"]]])
        omega = math.sqrt(max(np.linalg.eigvals(K / np.array([[params["m1"]], [params["m2"]]])).real))
        return (lambda H: rho(H, name, **params)), (name, tuple(sorted(params.items()))), 1 / omega
    if set(by_kind) == {"oscillator.mass", "oscillator.algebraic"} and s.iteration == "none" and s.hold == "zoh":
        p1 = parameters(by_kind["oscillator.mass"])
        k = parameters(by_kind["oscillator.algebraic"])["k"]

        def rho_algebraic(H):
            return spectral_radius(algebraic_amplification(H, p1["m"], p1["c"], p1["d"], k))

        return rho_algebraic, ("algebraic", p1["m"], p1["c"], p1["d"], k), math.sqrt(p1["m"] / (p1["c"] + k))
    return None
