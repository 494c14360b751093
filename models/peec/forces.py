"""Lorentz forces of the sheet currents, the torque about the tape axis and the magnetic stiffness kmag.

Theory: docs/theory/peec.md §7.

Bar b carries I_b along d̂_b (x̂ for x-bars, the rotated width direction ŵ for y-bars). In the bar's rotated frame
the field is B∥ ŵ + B⊥ n̂ (applied field plus the normal self-field; the in-plane self-field averages out across
the sheet, docs/theory/peec.md §1), so

- x-bar: F = I l (B∥ n̂ − B⊥ ŵ)   (B∥ twists the tape, B⊥ pulls the width in-plane)
- y-bar: F = I l B⊥ x̂

with ŵ = (0, cos θ, sin θ), n̂ = (0, −sin θ, cos θ). Each bar force is applied at its grid-edge midpoint and spread
onto the two nearest cells with weights that keep the force and its first moment (so the applied-field torque of
the cells is exactly m × B for uniform θ, docs/theory/peec.md §5, T12). Cell k sits at
r_k = (x_k, y_k cos θ_k, y_k sin θ_k).

>>> import numpy as np
>>> torques(np.array([[0.0, 1e-3, 0.0]]), np.array([[0.0, 0.0, 2.0]]))   # r × F about x: y·Fz − z·Fy
array([0.002])
"""

from __future__ import annotations

import numpy as np
from scipy import sparse

from .loops import LoopSystem


def frame(theta):
    """(ŵ, n̂) as (..., 3) arrays for rotation angles θ [rad]."""
    c, s = np.cos(theta), np.sin(theta)
    z = np.zeros_like(c)
    return np.stack([z, c, s], axis=-1), np.stack([z, -s, c], axis=-1)


def cell_positions(system: LoopSystem, theta) -> np.ndarray:
    """(N, 3) cell centroids in the global frame after rotating each cross-section by θ_k [m]."""
    xy = system.grid.centroids()
    w, _ = frame(np.asarray(theta, float))
    return np.column_stack([xy[:, 0], np.zeros(len(xy)), np.zeros(len(xy))]) + xy[:, 1:2] * w


def bar_force_per_current(system: LoopSystem, theta_bar, b_par, b_perp) -> np.ndarray:
    """(nb, 3) force per ampere on each bar [N/A] for bar angles θ [rad] and field components [T]."""
    bars = system.bars
    w, n = frame(theta_bar)
    is_x = (bars.direction == 0)[:, None]
    fx = b_par[:, None] * n - b_perp[:, None] * w
    fy = np.zeros_like(fx)
    fy[:, 0] = b_perp
    return bars.length[:, None] * np.where(is_x, fx, fy)


def spread_matrix(system: LoopSystem) -> sparse.csr_matrix:
    """(N, nb) sparse: cell forces = S @ bar forces (weights of :class:`.loops.Bars`)."""
    bars = system.bars
    rows = bars.cells.ravel()
    cols = np.repeat(np.arange(bars.n_bars), 2)
    return sparse.csr_matrix((bars.cell_weights.ravel(), (rows, cols)), shape=(system.grid.n_cells, bars.n_bars))


def torques(positions, forces) -> np.ndarray:
    """(N,) x-component of r × F [N·m]: y·Fz − z·Fy."""
    positions, forces = np.asarray(positions), np.asarray(forces)
    return positions[:, 1] * forces[:, 2] - positions[:, 2] * forces[:, 1]


def magnetisation(system: LoopSystem, current, theta) -> np.ndarray:
    """(3,) magnetic moment m = Σ_k I_k S_k n̂(θ_k) [A·m²]."""
    _, n = frame(np.asarray(theta, float))
    return (np.asarray(current) * system.areas) @ n


KMAG_MODES = ("cell", "section", "dominant", "block")


def _torque_parts(system: LoopSystem, current, theta, b, angle, b_self_bar):
    """Pieces of ∂τ/∂θ shared by :func:`kmag` and :func:`stiffness_matrix` (see :func:`kmag` for the terms)."""
    theta = np.asarray(theta, float)
    current = np.asarray(current, float)
    bars, grid = system.bars, system.grid
    n_cells = grid.n_cells
    b_self = np.zeros(bars.n_bars) if b_self_bar is None else np.asarray(b_self_bar, float)
    theta_bar = system.bar_average @ theta
    per_amp = bar_force_per_current(
        system, theta_bar, b * np.cos(angle - theta_bar), b * np.sin(angle - theta_bar) + b_self
    )
    spread = spread_matrix(system).tocoo()
    rows, cols, weights = spread.row, spread.col, spread.data
    pos = cell_positions(system, theta)
    lever = pos[rows, 1] * per_amp[cols, 2] - pos[rows, 2] * per_amp[cols, 1]
    amat = sparse.csr_matrix((weights * lever, (rows, cols)), shape=(n_cells, bars.n_bars))
    ac = (amat @ system.incidence).tocsr()
    dflux_dtheta = system.areas * b * np.cos(angle - theta)  # −∂Φ_j/∂θ_j [Wb/rad]
    ib = system.incidence @ current
    cell_f = np.asarray(spread.tocsr() @ (per_amp * ib[:, None]))
    w_k, _ = frame(theta)
    y = grid.centroids()[:, 1]
    lever_turn = -y * np.einsum("ij,ij->i", w_k, cell_f)
    # x-bars: ∂F_b/∂θ_b = −I_b l_b B_self,b n̂_b; (r_k × n̂_b)_x = y_k cos(θ_k − θ_b); ∂θ_b/∂θ_k = 1/(loops of b)
    dfn = np.where(bars.direction == 0, -ib * bars.length * b_self, 0.0)
    torque_of_dfn = weights * dfn[cols] * y[rows] * np.cos(theta[rows] - theta_bar[cols])
    return ac, dflux_dtheta, lever_turn, torque_of_dfn, rows, cols, weights


def stiffness_matrix(system: LoopSystem, current, theta, b, angle, b_self_bar=None, response=None) -> np.ndarray:
    """(N, N) magnetic stiffness matrix K_kj = −∂τ_k/∂θ_j [N·m/rad].

    The terms are those of :func:`kmag` (the currents' response to the flux change, the lever arm turning with θ_k
    on the diagonal, the x-bars' normal self-field turning with their θ_b); ``kmag(..., mode="cell")`` is its
    diagonal. ``response`` (N, N) [1/H] is the current response δI = −response · δΦ: None for the inductive
    L⁻¹ (an instantaneous turn), or that of a time step (:func:`step_response`).
    """
    ac, dflux, lever_turn, torque_of_dfn, rows, cols, _ = _torque_parts(system, current, theta, b, angle, b_self_bar)
    n_cells = system.grid.n_cells
    response = system.inverse_inductance if response is None else response
    matrix = np.asarray(ac @ response) * dflux[None, :]
    torque_per_bar = sparse.csr_matrix((torque_of_dfn, (rows, cols)), shape=(n_cells, system.bars.n_bars))
    matrix += np.asarray((torque_per_bar @ system.bar_average).todense())
    matrix[np.arange(n_cells), np.arange(n_cells)] += lever_turn
    return -matrix


def step_response(system: LoopSystem, conductance, dt: float) -> np.ndarray:
    """(N, N) current response (L + Δt Cᵀ diag(G) C)⁻¹ [1/H] of one implicit-Euler step of Δt [s].

    The step L (I − Iⁿ) + Δt Cᵀ V(C I) = −ΔΦ linearised about its solution gives δI = −(L + Δt Cᵀ G C)⁻¹ δΦ, G = dV/dI
    of each bar [Ω] (:func:`.functional.power_law`): the consistent tangent of the step. Where |K| ≪ Kc (G → 0) it is
    the inductive L⁻¹; where the power law saturates a bar (|K| ≈ Kc, G large) the currents no longer answer a turn,
    which is what the critical state does over a macro-step and what L⁻¹ alone overstates.
    """
    from scipy.linalg import cho_factor, cho_solve

    c = system.incidence
    hessian = system.inductance + dt * np.asarray((c.T @ sparse.diags(np.asarray(conductance, float)) @ c).todense())
    factor = cho_factor(hessian, lower=True, check_finite=False)
    return cho_solve(factor, np.eye(system.grid.n_cells), check_finite=False)


def section_split(stiffness: np.ndarray, nw: int) -> tuple[np.ndarray, np.ndarray]:
    """Split K (N, N) into a spring the shell can carry and a diagonal bound on the rest.

    Returns ``(blocks, diagonal)``: ``blocks`` (nl, nw, nw) — per cross-section j (cells j·nw … j·nw + nw − 1) the
    positive semi-definite part P_j of the symmetrised block ½(K_jj + K_jjᵀ) (its negative eigenvalues set to 0);
    ``diagonal`` (N,) — d_k = Σ_m |R_km| over every cell m, R = K − P (P the block-diagonal of the P_j), i.e. the
    rest of K (between cross-sections, its antisymmetric and its negative part) bounded by its absolute row sums.

    Why: with the shell's spring D = P + diag(d) about the θ the EM unit used, the linearised coupled iteration is
    e ← (K_s + D)⁻¹ (D − K) e (K_s the shell's own stiffness in θ). D − K = diag(d) − R is diagonally dominant,
    hence positive semi-definite where R is symmetric, and K_s + D is positive definite, so the iteration's
    eigenvalues lie in [0, 1) whenever the coupled tangent K_s + K is positive definite (a stable equilibrium).
    The cross-section coupling that a per-cell spring gets wrong is carried exactly in P; only what couples
    different cross-sections is left to the iteration.
    """
    n = stiffness.shape[0]
    if n % nw:
        raise ValueError(f"a stiffness matrix of {n} cells is not a whole number of cross-sections of {nw}")
    nl = n // nw
    blocks = np.empty((nl, nw, nw))
    rest = stiffness.copy()
    for j in range(nl):
        s = slice(j * nw, (j + 1) * nw)
        sym = 0.5 * (stiffness[s, s] + stiffness[s, s].T)
        lam, vec = np.linalg.eigh(sym)
        blocks[j] = (vec * np.maximum(lam, 0.0)) @ vec.T
        rest[s, s] -= blocks[j]
    return blocks, np.abs(rest).sum(axis=1)


def kmag(system: LoopSystem, current, theta, b, angle, b_self_bar=None, mode: str = "cell") -> np.ndarray:
    """Magnetic torsional stiffness −∂τ_k/∂θ_k [N·m/rad], with the flux-conserving (inductive) current response.

    A rotation δθ_j changes the flux of loop j by −S_j B cos(α − θ_j) δθ_j; the currents answer inductively,
    δI = −L⁻¹ δΦ (the unloading, Meissner-like response, docs/theory/peec.md §3.4 — the stiffest one). With the
    cell torques τ_k = Σ_b A_kb I_b at frozen field (A: spread weight × (r_k × force per ampere)_x),

        ∂τ_k/∂θ_j = (A C L⁻¹)_kj S_j B cos(α − θ_j)  +  δ_kj [−y_k ŵ_k·F_k]  +  (self-field rotation of the bars),

    the second term being the lever arm r_k turning with θ_k, the third the normal self-field of the x-bars turning
    with their θ_b. The self-field's own dependence on I is frozen.

    current : (N,) loop currents [A]; theta : (N,) [rad]; b : applied field magnitude [T]; angle : α [rad]
    b_self_bar : (nb,) normal self-field at the bars [T], or None (no self-field)
    mode : "cell" — the diagonal −∂τ_k/∂θ_k (docs/design.md §3.4); "section" — −Σ_j ∂τ_k/∂θ_j over the cells j of k's
        cross-section (the stiffness against turning a whole cross-section; ~230 N·m/(rad·m) at 5 T);
        "dominant" — D_k = Σ_j |∂τ_k/∂θ_j| over all cells j, the absolute row sum of the stiffness matrix K
        (Gershgorin). D − K is then diagonally dominant, so with a spring D in the shell the linearised coupled
        iteration θ ← (K_s + D)⁻¹ (D − K) θ + … has its eigenvalues in [0, 1) for a symmetric K and K_s + K
        positive definite. "section" row sums are negative beside the edges and miss the modes that distort a
        cross-section: at 4 T the coupled Jacobian's spectral radius is 130 with "section" and 0.96 with
        "dominant" (measured, docs/seed-comparison.md, "The 4 T wall")
    """
    if mode not in KMAG_MODES:
        raise ValueError(f"kmag mode must be one of {KMAG_MODES}, got {mode!r}")
    if mode == "dominant":  # the absolute row sum of the whole matrix
        return np.abs(stiffness_matrix(system, current, theta, b, angle, b_self_bar)).sum(axis=1)
    if mode == "block":
        raise ValueError('kmag mode "block" is a matrix: use stiffness_matrix() and section_split()')
    grid = system.grid
    n_cells = grid.n_cells
    ac, dflux_dtheta, lever_turn, torque_of_dfn, rows, cols, weights = _torque_parts(
        system, current, theta, b, angle, b_self_bar
    )
    linv = system.inverse_inductance
    if mode == "cell":
        inductive = np.asarray(ac.multiply(linv).sum(axis=1)).ravel() * dflux_dtheta
        share = np.asarray(system.bar_average[cols, rows]).ravel()  # ∂θ_b/∂θ_k for the receiving cell k
    else:
        full = np.asarray(ac @ linv) * dflux_dtheta[None, :]
        per_section = full.reshape(n_cells, grid.nl, grid.nw).sum(axis=2)  # (N, nl): Σ over each section's cells
        inductive = per_section[np.arange(n_cells), np.arange(n_cells) // grid.nw]
        share = np.ones_like(weights)  # x-bars turn with their own cross-section as a whole
    self_turn = np.bincount(rows, weights=torque_of_dfn * share, minlength=n_cells)
    return -(inductive + lever_turn + self_turn)
