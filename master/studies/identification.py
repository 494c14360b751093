"""What a study measures of a run: the one-step map identified from its samples (exact DMD), the contraction of
its iterations, its error against a reference, and the analytic ρ(H) and stability boundary where the units have
one (rebcosim.master.studies).

References: [Tu2014] Tu, Rowley, Luchtenburg, Brunton & Kutz, "On dynamic mode decomposition", J. Comput.
Dyn. 1 (2014) 391 (exact DMD).
"""

from __future__ import annotations

import math

import numpy as np


def identify_amplification(Z: np.ndarray, delays: int = 1, rank_tol: float = 1e-9) -> np.ndarray:
    """One-step map identified from samples ``Z`` (n × p, one row per step): exact DMD (Tu et al. 2014).

    The rows are delay-embedded, Yₙ = (zₙ, zₙ₋₁, …, zₙ₋delays), each component scaled by its max |·| (a
    diagonal similarity: eigenvalues unchanged), and Y₊ ≈ A Y fitted on the leading singular subspace of Y
    (singular values above ``rank_tol`` × the largest). For zₙ₊₁ = M zₙ observed through any full-rank view
    the eigenvalues of the returned r × r matrix are those of M (docs/theory/coupling.md §3, item 1).

    >>> M = np.array([[0.9, 0.2], [-0.1, 0.95]])
    >>> Z = np.array([np.linalg.matrix_power(M, n) @ [1.0, 0.5] for n in range(12)])
    >>> bool(np.allclose(np.sort(np.linalg.eigvals(identify_amplification(Z))), np.sort(np.linalg.eigvals(M))))
    True
    """
    Z = np.asarray(Z, dtype=float)
    if Z.ndim != 2:
        raise ValueError(f"identify_amplification: Z must be 2-D (steps × components), got shape {Z.shape}")
    Y = np.hstack([Z[delays - j : Z.shape[0] - j] for j in range(delays + 1)]) if delays else Z
    scale = np.max(np.abs(Y), axis=0)
    Y = Y[:, scale > 0] / scale[scale > 0]
    X0, X1 = Y[:-1].T, Y[1:].T
    if X0.shape[1] < 2 or X0.shape[0] == 0:
        raise ValueError(f"identify_amplification: too few samples ({Z.shape[0]}) for {delays} delay(s)")
    U, s, Vt = np.linalg.svd(X0, full_matrices=False)
    r = int(np.sum(s > rank_tol * s[0])) if s[0] > 0 else 0
    if r == 0:
        raise ValueError("identify_amplification: the samples are all zero")
    return U[:, :r].T @ X1 @ Vt[:r].T / s[:r]


def spectral_estimates(Z: np.ndarray, delays: int, window: int) -> tuple[float, float]:
    """(ρ̂, det M̂) from the samples after the first two steps (the start-up may not follow the map)."""
    Zw = np.asarray(Z)[2 : 2 + window + delays + 1]
    q = Zw.shape[1] * (delays + 1) if Zw.ndim == 2 else 0
    if Zw.ndim != 2 or Zw.shape[0] - delays < min(2 * q, window) + 1:
        return math.nan, math.nan
    try:
        A = identify_amplification(Zw, delays)
    except ValueError:
        return math.nan, math.nan
    if not np.all(np.isfinite(A)):
        return math.nan, math.nan
    return float(np.max(np.abs(np.linalg.eigvals(A)))), float(np.linalg.det(A))


def contraction_rate(records) -> float:
    """Median over steps of (r_last / r_first)^(1/(k−1)) of the iteration residuals (k ≥ 3 evaluations)."""
    rates = []
    for rec in records:
        r = [x for x in rec.residuals if x > 0]
        if len(r) >= 3:
            rates.append((r[-1] / r[0]) ** (1.0 / (len(r) - 1)))
    return float(np.median(rates)) if rates else math.nan


def trajectory_error(times, values, ref_times, ref_values, relative: bool = True) -> float:
    """max over t ≤ the reference's end and components of |y − y_ref(t)| / max_t |y_ref| (components whose
    reference is identically zero are skipped); y_ref interpolated linearly in t. ``relative=False``: the largest
    |y − y_ref(t)| itself, in the outputs' units."""
    times, values = np.asarray(times), np.asarray(values)
    ref_times, ref_values = np.asarray(ref_times), np.asarray(ref_values)
    if values.ndim != 2 or values.shape[1] != ref_values.shape[1]:
        return math.nan
    keep = times <= ref_times[-1] * (1 + 1e-12)
    worst = 0.0
    for j in range(ref_values.shape[1]):
        scale = np.max(np.abs(ref_values[:, j])) if relative else 1.0
        if scale == 0:
            continue
        ref = np.interp(times[keep], ref_times, ref_values[:, j])
        worst = max(worst, float(np.max(np.abs(values[keep, j] - ref)) / scale))
    return worst


def _unit_parameters(prepared, unit: str) -> dict[str, float]:
    """A unit's Real parameters [SI]: the FMU's start values, then the scenario's own."""
    md = prepared.model_descriptions[unit]
    params = {v.name: float(v.start) for v in md.modelVariables if v.causality == "parameter" and v.type == "Real"}
    params.update({k: float(v) for k, v in prepared.parameters.get(unit, {}).items() if not isinstance(v, str)})
    return params


def analytic_model(prepared):
    """(ρ(H) function, hashable key of the model and its parameters, 1/ω of its fastest mode [s]) when the
    scenario's units have a known amplification matrix under its scheme, else None.

    The units that have one say so (:func:`rebcosim.master.oscillator_units.analytic.scenario_model`: the two-mass
    oscillator and the 1-DOF algebraic force of the master's test units); this function hands them the units'
    builds and Real parameters (the FMU's start values with the scenario's own), and the scheme.
    """
    from ..oscillator_units.analytic import scenario_model  # the units that have an analytic model

    builds = {name: spec.build for name, spec in prepared.model.units.items()}
    return scenario_model(builds, lambda unit: _unit_parameters(prepared, unit), prepared.scheme, prepared.step)


_BOUNDARIES: dict = {}
_SCAN_PER_DECADE = 48  # geometric scan of ρ(H): ratio 10^(1/48) ≈ 1.049 between points


def cached_boundary(analytic) -> float:
    """:func:`analytic_boundary` once per analytic model and parameter set in this process."""
    rho, key, timescale = analytic
    if key not in _BOUNDARIES:
        _BOUNDARIES[key] = analytic_boundary(rho, timescale)
    return _BOUNDARIES[key]


def analytic_boundary(rho, timescale: float, rtol: float = 1e-9) -> float:
    """Smallest H [s] with ρ(H) = 1: a geometric scan of H from 1e-4 to 1e2 × ``timescale`` (1/ω of the
    fastest mode), ratio 10^(1/48), then bisection between the last stable and the first unstable point.

    ρ(H) need not be monotone (iterated FOH on the oscillator has an unstable window 0.73–0.94 s and a stable
    one above it), so the scan, not a doubling, finds the first crossing; windows narrower than the scan ratio
    may be missed. NaN when ρ ≥ 1 at the start (undamped, docs/theory/coupling.md §2.2) or no instability shows in the
    range.

    >>> round(analytic_boundary(lambda H: 0.5 + H, 1.0), 6)  # ρ = 1 at H = 0.5
    0.5
    """
    grid = timescale * 10.0 ** (np.arange(-4 * _SCAN_PER_DECADE, 2 * _SCAN_PER_DECADE + 1) / _SCAN_PER_DECADE)
    if not rho(grid[0]) < 1:
        return math.nan
    low = grid[0]
    for high in grid[1:]:
        if rho(high) >= 1:
            break
        low = high
    else:
        return math.nan
    while high - low > rtol * high:
        mid = 0.5 * (low + high)
        low, high = (mid, high) if rho(mid) < 1 else (low, mid)
    return float(0.5 * (low + high))
