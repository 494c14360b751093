"""The tape as an SPH shell: the lattice builder and the :class:`ShellModel` driver the FMU wraps.

Builder: particles on the cell centres of an nx × ny lattice over the tape's reference mid-plane
(x ∈ [0, L], y ∈ [−b/2, b/2]), nx = round(L/dx), ny = round(b/dx), area A = (L/nx)(b/ny); the particles whose
centre lies in a clip (x < clip or x > L − clip) have fixed position and director. Particle p = i·ny + j.

Coupling (docs/design.md §3, docs/theory/sph.md §4.3): a cell force is shared over the cell's particles in proportion to
their area (:class:`.transfer.CellMap`: force conserved, acting at the cell's material centroid, so the torque is that
of the cell force at the centroid); θ_k is the least-squares rotation about x of the cell's material, measured from the
mid-surface points and the directors (:class:`.transfer.CellAngles`, linear sums S_x, S_d of (x, d)).

Torsional spring (docs/design.md §3.4, `kmag`): the step adds the energy ½ Σ_k kmag_k (θ_k − θ_ref,k)² to the shell's:
its gradient exactly, and its Gauss–Newton tangent Jθᵀ diag(kmag) Jθ (the term with ∂²θ is left out of the
tangent: it is proportional to θ − θ_ref, which vanishes at the converged coupled state).

>>> g = TapeGeometry()
>>> lattice_shape(g, 250e-6)
(180, 16)
"""

from __future__ import annotations

import dataclasses
import pathlib
import time

import numpy as np
import scipy.sparse as sp

from ...common import ConvergenceError, CouplingGrid, ModelInputError, TapeGeometry, TapeMaterial
from ...common.threads import blas_limit
from ..core.kernels import get_kernel
from ..solvers.shell_newton import (
    CHORD_POLICIES,
    LINE_SEARCHES,
    PREDICTORS,
    CorotatedChords,
    MembraneRelaxation,
    NewtonSolver,
    NoMembraneRelaxation,
    PlainChords,
)
from ..solvers.shell_relax import kinetic_relaxation
from .discretisation import ShellDiscretisation
from .transfer import CellAngles

SOLVERS = ("static", "relax", "dynamic")
HOLDS = ("zoh", "interpolate")
PASSAGES = ("overdamped", "none")


def lattice_shape(geometry: TapeGeometry, dx: float) -> tuple[int, int]:
    """(nx, ny) particles along the length and across the width for spacing dx [m]."""
    return max(1, int(round(geometry.length / dx))), max(1, int(round(geometry.width / dx)))


def memory_estimate(geometry: TapeGeometry, dx: float, n_thickness_points: int = 5) -> int:
    """Peak bytes of a :class:`ShellModel` of ``geometry`` at particle spacing dx [m] (static solver).

    With n = nx·ny particles (:func:`lattice_shape`), n_f of them outside the clips (6 unknowns each):

    - the band factor of the tangent, 8·(kd + 1)·6 n_f bytes, kd = 6 (2 ny + 2) + 5 its half-bandwidth (a
      particle's tangent reaches 2 columns and 2 rows away; :mod:`.band`), plus the separator's three kd × kd
      blocks;
    - the tangent itself: 25 blocks of 6 × 6 doubles per free particle (the 5 × 5 lattice stencil of neighbours'
      neighbours), three times at the peak (the factorised tangent's pattern, the one being assembled and its
      assembly arrays, as tracemalloc shows during the second factorisation of a step);
    - per particle, 400 bytes per thickness point: stresses, plastic strains, the neighbour lists and kernel
      gradients of its 8 neighbours (measured: 2.0 kB at 5 points).

    Within 3 % of the tracemalloc peak of one step at 250 µm and 125 µm (tests/models/sph/test_memory.py).

    >>> round(memory_estimate(TapeGeometry(), 250e-6) / 1e6)  # MB
    57
    """
    nx, ny = lattice_shape(geometry, dx)
    centres = (np.arange(nx) + 0.5) * (geometry.length / nx)
    free_columns = int(
        np.count_nonzero((centres >= geometry.clip_length) & (centres <= geometry.length - geometry.clip_length))
    )
    n, n_free = nx * ny, free_columns * ny
    kd = 6 * (2 * ny + 2) + 5
    band = 8 * (kd + 1) * 6 * n_free + 3 * 8 * kd * kd
    tangent = 3 * 25 * 36 * 8 * n_free
    return int(band + tangent + 400 * int(n_thickness_points) * n)


@dataclasses.dataclass(frozen=True)
class ShellConfig:
    """Validated settings of the tape shell (SI).

    dx : float — particle spacing [m] (250 µm CI, 100 µm production); every coupling cell must hold a particle
        centre, so dx ≤ the cell size (250 µm suits the 10 × 45 grid, 100 µm the 20 × 90 grid)
    n_thickness_points : int — Gauss–Lobatto points through the thickness (≥ 5; the ends are the surfaces)
    solver : str — "static" (Newton, default), "relax" (kinetic-damping dynamic relaxation) or "dynamic"
        (explicit velocity Verlet in time, :mod:`..solvers.shell_dynamic`: the tape's inertia with scaled rotary
        inertia)
    plasticity : bool — J2 elastic–perfectly-plastic (else linear elastic)
    h_factor : float — smoothing length h = h_factor·dx [-] (0.98: the Wendland support 1.96 dx holds the 8
        nearest lattice neighbours, so the tangent couples particles ≤ 2 columns apart; BENCHMARKS.md)
    kernel : str — "wendland_c2" (default) or "quintic"
    alpha_membrane, alpha_bending : float — hourglass coefficients [-] (:mod:`.discretisation`)
    rtol : float — relative residual tolerance of the equilibrium [-]
    max_iter : int — Newton iterations per load increment
    max_load_cuts : int — halvings of a load increment Newton may try before it gives up
    passage : str — what a `static` increment does when it still fails after ``max_load_cuts`` halvings:
        "overdamped" (pass the limit point of the equilibrium path by backward-Euler steps of the overdamped motion
        c M ṗ = f_ext − f_int, then a static solve at the load, :meth:`ShellModel._overdamped_passage`) or "none"
        (raise ConvergenceError). Only a failed increment takes it, so a history without one is unchanged.
    passage_start : float — first viscous stiffness of the passage, μ₀ = passage_start · ω_m² [-] (ω_m = 2 c_P/h,
        the highest membrane frequency, so μ₀ M is that fraction of the stiffest diagonal of the tangent)
    passage_max_steps : int — overdamped steps (tried or taken) of one passage before it gives up
    relax_rtol : float — residual tolerance of `relax` [-]
    relax_max_steps : int — pseudo-time steps of `relax` per increment
    rotary_scale : float or "auto" — `dynamic`: rotary-inertia scale s ≥ 1 of the directors
        (:mod:`..solvers.shell_dynamic`; "auto" lifts the director modes to the membrane step)
    damping : float — `dynamic`: mass-proportional damping c [1/s]
    cfl : float — `dynamic`: step as a fraction of the stability estimate [-]
    reuse_factorisation : bool — start each step with chord steps on the factorisation the previous step left
        (faster on smooth load histories; a step repeated after :meth:`ShellModel.set_state` then agrees with the
        first run to the solver tolerance, not bit for bit). False factorises at the start of every step.
    corotate : bool — chord steps turn each particle's residual into the frame of the factorised tangent and the
        update back (:class:`..solvers.shell_newton.CorotatedChords`; fewer factorisations on a twisting tape)
    chord_policy : str — when a slowly contracting chord iteration gets a new tangent: "rate" (contraction above
        0.25, :class:`..solvers.newton_strategies.RateRule`) or "cost" (when the chord steps still needed cost
        more than a new factorisation, :class:`..solvers.newton_strategies.CostRule`)
    line_search : str — Newton steps: "residual" (backtracking on the residual and the potential,
        :class:`..solvers.newton_strategies.ResidualBacktracking`) or "energy" (the stationary point of the
        incremental potential along the step, :class:`..solvers.newton_strategies.EnergySearch`)
    predictor : str — the start of an increment from the last one continued (:meth:`ShellModel._predictor`):
        "searched" (the lowest potential along it, :class:`..solvers.newton_strategies.SearchedPredictor`) or
        "plain" (the full continuation where it lowers the potential,
        :class:`..solvers.newton_strategies.PlainPredictor`)
    relax_membrane : bool — relax the in-plane stretch of the predicted start and along each Newton step with the
        flat tape's membrane stiffness (:class:`..solvers.shell_newton.MembraneRelaxation`; fewer factorisations on a
        twisting tape)
    blas_threads : int or None — BLAS threads during a step (threadpoolctl): 1 by default, because the idle workers
        of a multi-threaded OpenBLAS call spin and take a core from the parallel forces and tangent (on 2 cores
        the tangent took 35 ms inside a step against 20 ms; BENCHMARKS.md "Tape shell"); None leaves
        the BLAS threads as they are
    """

    dx: float = 250e-6
    n_thickness_points: int = 5
    solver: str = "static"
    plasticity: bool = True
    h_factor: float = 0.98
    kernel: str = "wendland_c2"
    alpha_membrane: float = 0.1
    alpha_bending: float = 0.1
    rtol: float = 1e-8
    max_iter: int = 40
    max_load_cuts: int = 4
    passage: str = "overdamped"
    passage_start: float = 1e-4
    passage_max_steps: int = 60
    relax_rtol: float = 1e-6
    relax_max_steps: int = 200_000
    reuse_factorisation: bool = False
    corotate: bool = True
    chord_policy: str = "cost"
    line_search: str = "energy"
    predictor: str = "searched"
    relax_membrane: bool = True
    blas_threads: int | None = 1
    rotary_scale: object = "auto"
    damping: float = 0.0
    cfl: float = 0.8

    def __post_init__(self):
        problems = []
        if not (np.isfinite(self.dx) and 1e-6 <= self.dx <= 5e-3):
            problems.append(f"dx = {self.dx!r} m: expected a spacing in [1e-6, 5e-3] m")
        if int(self.n_thickness_points) != self.n_thickness_points or not 5 <= self.n_thickness_points <= 41:
            problems.append(f"n_thickness_points = {self.n_thickness_points!r}: expected an integer in [5, 41]")
        if self.passage not in PASSAGES:
            problems.append(f"passage = {self.passage!r}: expected one of {PASSAGES}")
        if not (np.isfinite(self.passage_start) and 0.0 < self.passage_start <= 1.0):
            problems.append(f"passage_start = {self.passage_start!r}: expected a fraction in (0, 1]")
        if self.solver not in SOLVERS:
            problems.append(f"solver = {self.solver!r}: expected one of {SOLVERS}")
        if not 0.9 <= self.h_factor <= 2.0:
            problems.append(f"h_factor = {self.h_factor!r}: expected h/dx in [0.9, 2]")
        for name in ("alpha_membrane", "alpha_bending"):
            if not 0.0 <= getattr(self, name) <= 10.0:
                problems.append(f"{name} = {getattr(self, name)!r}: expected a value in [0, 10]")
        if not 0.0 < self.rtol < 1e-2:
            problems.append(f"rtol = {self.rtol!r}: expected a value in (0, 1e-2)")
        if not 0.0 < self.relax_rtol < 1e-1:
            problems.append(f"relax_rtol = {self.relax_rtol!r}: expected a value in (0, 0.1)")
        for name in ("max_iter", "max_load_cuts", "relax_max_steps", "passage_max_steps"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 0:
                problems.append(f"{name} = {getattr(self, name)!r}: expected a non-negative integer")
        if not (
            self.rotary_scale == "auto" or (isinstance(self.rotary_scale, (int, float)) and self.rotary_scale >= 1)
        ):
            problems.append(f"rotary_scale = {self.rotary_scale!r}: expected 'auto' or a number ≥ 1")
        if not (np.isfinite(self.damping) and self.damping >= 0):
            problems.append(f"damping = {self.damping!r} 1/s: expected a value ≥ 0")
        if not 0.0 < self.cfl <= 1.0:
            problems.append(f"cfl = {self.cfl!r}: expected a value in (0, 1]")
        if self.chord_policy not in CHORD_POLICIES:
            problems.append(f"chord_policy = {self.chord_policy!r}: expected one of {tuple(CHORD_POLICIES)}")
        if self.line_search not in LINE_SEARCHES:
            problems.append(f"line_search = {self.line_search!r}: expected one of {tuple(LINE_SEARCHES)}")
        if self.predictor not in PREDICTORS:
            problems.append(f"predictor = {self.predictor!r}: expected one of {tuple(PREDICTORS)}")
        if self.blas_threads is not None and (
            isinstance(self.blas_threads, bool) or int(self.blas_threads) != self.blas_threads or self.blas_threads < 1
        ):
            problems.append(f"blas_threads = {self.blas_threads!r}: expected None or a positive integer")
        get_kernel(self.kernel)
        if problems:
            raise ModelInputError("ShellConfig: " + "; ".join(problems))


def strip_lattice(length: float, width: float, dx: float):
    """Cell-centred lattice over [0, length] × [−width/2, width/2]: positions (n, 2) [m], areas (n,) [m²] and
    (nx, ny, hx, hy); particle p = i·ny + j."""
    nx, ny = max(1, int(round(length / dx))), max(1, int(round(width / dx)))
    if ny < 3 or nx < 3:
        raise ModelInputError(f"dx = {dx!r} m leaves a {nx} × {ny} lattice on {length} m × {width} m; need ≥ 3 × 3")
    hx, hy = length / nx, width / ny
    xc = (np.arange(nx) + 0.5) * hx
    yc = (np.arange(ny) + 0.5) * hy - 0.5 * width
    xx, yy = np.meshgrid(xc, yc, indexing="ij")
    X = np.column_stack([xx.ravel(), yy.ravel()])
    return X, np.full(X.shape[0], hx * hy), (nx, ny, hx, hy)


def build_lattice(geometry: TapeGeometry, dx: float):
    """Reference positions (n, 2) [m], areas (n,) [m²], clip mask (n,) and (nx, ny, hx, hy) of the tape."""
    X, area, shape = strip_lattice(geometry.length, geometry.width, dx)
    fixed = (X[:, 0] < geometry.clip_length) | (X[:, 0] > geometry.length - geometry.clip_length)
    return X, area, fixed, shape


def strip_shell(length, width, thickness, material: TapeMaterial, config: ShellConfig, fixed=None):
    """A :class:`.discretisation.ShellDiscretisation` of a flat strip (tests, benchmarks, other geometries).

    fixed : callable (X (n, 2)) → bool mask of the clamped particles (default: none). Returns (disc, shape).
    """
    X, area, shape = strip_lattice(length, width, config.dx)
    mask = np.zeros(X.shape[0], dtype=bool) if fixed is None else np.asarray(fixed(X), dtype=bool)
    disc = ShellDiscretisation(
        X, area, mask, thickness, material.youngs_modulus, material.poisson_ratio, material.yield_stress,
        config.h_factor * max(shape[2], shape[3]), get_kernel(config.kernel), config.n_thickness_points,
        config.alpha_membrane, config.alpha_bending, config.plasticity,
    )  # fmt: skip
    return disc, shape


def _director_rotation(d0, d1):
    """Unit axes (n, 3) and angles (n,) [rad] of the smallest rotations taking the directions of d0 to d1 (n, 3)."""
    axis = np.cross(d0, d1)
    sin = np.linalg.norm(axis, axis=1) / (np.linalg.norm(d0, axis=1) * np.linalg.norm(d1, axis=1))
    cos = np.einsum("ni,ni->n", d0, d1) / (np.linalg.norm(d0, axis=1) * np.linalg.norm(d1, axis=1))
    norm = np.linalg.norm(axis, axis=1)
    unit = np.where(norm[:, None] > 0, axis / np.where(norm > 0, norm, 1.0)[:, None], 0.0)
    return unit, np.arctan2(sin, cos)


def _rotate(axis, angle, v):
    """Rodrigues rotation of the vectors v (n, 3) about the unit axes (n, 3) by the angles (n,) [rad]."""
    c, sn = np.cos(angle)[:, None], np.sin(angle)[:, None]
    return v * c + np.cross(axis, v) * sn + axis * np.einsum("ni,ni->n", axis, v)[:, None] * (1.0 - c)


def _viscous_term(mass, anchor, mu, free):
    """The backward-Euler viscous term of an overdamped step as a solver ``extra``: (x, d, want_tangent) →
    (r = μ M (p − p_k) (n, 6) [N, N·m], μ M over the free DOFs (diagonal) or None, ½ μ |p − p_k|²_M [J]).

    mass (n, 6) [kg, kg·m²]; anchor p_k = (u, w) (n, 6) [m, -] at the step's start; mu [1/s²]; free: the free
    particles (the DOFs of the tangent, 6 each in order)."""
    weight = mu * mass
    k = sp.diags(weight[free].ravel()).tocsr()

    def term(x, d, want_tangent):
        r = weight * (np.column_stack([x, d]) - anchor)
        energy = 0.5 * float(np.sum(r * (np.column_stack([x, d]) - anchor)))
        return r, (k if want_tangent else None), energy

    return term


def _sum_terms(a, b):
    """The sum of two solver ``extra`` terms (residuals, tangents and energies added)."""

    def term(x, d, want_tangent):
        ra, ka, ea = a(x, d, want_tangent)
        rb, kb, eb = b(x, d, want_tangent)
        k = None
        if want_tangent:
            parts = [m for m in (ka, kb) if m is not None]
            k = (parts[0] + parts[1]).tocsr() if len(parts) == 2 else (parts[0] if parts else None)
        return ra + rb, k, ea + eb

    return term


def _screw_path(last, d_old, d, s):
    """σ ↦ (du, dw) (n, 3) each: the increment ``last`` (n, 3) [m] that turned the directors from ``d_old`` to ``d``
    (n, 3), continued as a screw motion scaled by τ = σ s (:meth:`ShellModel._predictor`)."""
    unit, angle = _director_rotation(d_old, d)
    along = np.einsum("ni,ni->n", unit, last)[:, None] * unit
    across = last - along
    half = 0.5 * angle
    sin_half = np.sin(half)
    small = np.abs(sin_half) < 1e-12

    def path(sigma):
        tau = sigma * s
        ratio = np.where(small, tau, np.sin(tau * half) / np.where(small, 1.0, sin_half))
        du = _rotate(unit, (1.0 + tau) * half, ratio[:, None] * across) + tau * along
        dw = _rotate(unit, tau * angle, d) - d
        return du, dw

    return path


class ShellModel:
    """The tape's mechanics as an SPH shell (docs/design.md §4); one equilibrium per :meth:`step`.

    Parameters
    ----------
    grid : CouplingGrid — the coupling grid (forces in, θ out)
    geometry : TapeGeometry — tape dimensions and clips [m]
    material : TapeMaterial — E, G, σ_y [Pa], ρ [kg/m³]
    config : ShellConfig — discretisation and solver settings
    """

    def __init__(self, grid: CouplingGrid, geometry: TapeGeometry = None, material: TapeMaterial = None, config=None):
        self.grid = grid
        self.geometry = geometry if geometry is not None else TapeGeometry()
        self.material = material if material is not None else TapeMaterial()
        self.config = config if config is not None else ShellConfig()
        g, m, c = self.geometry, self.material, self.config
        if abs(grid.length - g.length) > 1e-9 * g.length or abs(grid.width - g.width) > 1e-9 * g.width:
            raise ModelInputError(
                f"grid {grid.length} m × {grid.width} m does not match the tape {g.length} m × {g.width} m"
            )
        X, area, fixed, (nx, ny, hx, hy) = build_lattice(g, c.dx)
        self.shape = (nx, ny)
        self.spacing = (hx, hy)
        kernel = get_kernel(c.kernel)
        self.disc = ShellDiscretisation(
            X, area, fixed, g.thickness, m.youngs_modulus, m.poisson_ratio, m.yield_stress,
            c.h_factor * max(hx, hy), kernel, c.n_thickness_points, c.alpha_membrane, c.alpha_bending,
            c.plasticity,
        )  # fmt: skip
        self.angles = CellAngles(grid, X, area, hy)
        self.newton = NewtonSolver(
            self.disc, rtol=c.rtol, max_iter=c.max_iter, line_search=LINE_SEARCHES[c.line_search](),
            chord_policy=CHORD_POLICIES[c.chord_policy](), chords=CorotatedChords() if c.corotate else PlainChords(),
            predictor=PREDICTORS[c.predictor](),
            membrane=MembraneRelaxation(self.disc) if c.relax_membrane else NoMembraneRelaxation(),
        )  # fmt: skip
        self.dynamics = None
        if c.solver == "dynamic":
            from ..solvers.shell_dynamic import ShellDynamics

            self.dynamics = ShellDynamics(self.disc, m.density, c.rotary_scale, c.damping, c.cfl)
        self.X = X
        n, ng = X.shape[0], c.n_thickness_points
        self._u = np.zeros((n, 3))  # displacements u = x − X [m]
        self._w = np.zeros((n, 3))  # director changes w = d − ẑ [-]
        self._ep = np.zeros((n, ng, 3))
        self._epbar = np.zeros((n, ng))
        self._sig = np.zeros((n, ng, 6))
        self._f = np.zeros((n, 3))
        self._scalars = np.zeros(5)  # t, external work, plastic dissipation, strain energy, kinetic energy [J]
        self._v = np.zeros((n, 6))  # velocities of the `dynamic` solver (ẋ [m/s], ḋ [1/s])
        self._prev = np.zeros((3, n, 3))  # last increment: Δu, Δw, Δf (the secant predictor of the next one)
        self._passage_mass = None  # (masses, ω_m) of the overdamped passage, built on first use
        self._snapshots = []

    # ----------------------------------------------------------------------------------------------- state
    def get_state(self) -> dict:
        """Copies of everything that defines the future (positions, directors, plastic state, loads, energies)."""
        return {
            "u": self._u.copy(),
            "w": self._w.copy(),
            "ep": self._ep.copy(),
            "epbar": self._epbar.copy(),
            "sig": self._sig.copy(),
            "f": self._f.copy(),
            "scalars": self._scalars.copy(),
            "prev": self._prev.copy(),
            "v": self._v.copy(),
            # the ParaView series written so far: a rollback or a resumed run continues it instead of restarting it
            "snapshot_times": np.array([t for t, _ in self._snapshots], dtype=float),
            "snapshot_files": np.array([name for _, name in self._snapshots], dtype=str),
        }

    def set_state(self, state: dict) -> None:
        """Restore a state from :meth:`get_state` (copied in; bit-identical rollback)."""
        for key, ref in (("u", self._u), ("w", self._w), ("ep", self._ep), ("epbar", self._epbar)):
            arr = np.asarray(state[key], dtype=float)
            if arr.shape != ref.shape:
                raise ModelInputError(f"state[{key!r}] has shape {arr.shape}, expected {ref.shape}")
        self._u = np.array(state["u"], dtype=float)
        self._w = np.array(state["w"], dtype=float)
        self._ep = np.array(state["ep"], dtype=float)
        self._epbar = np.array(state["epbar"], dtype=float)
        self._sig = np.array(state["sig"], dtype=float)
        self._f = np.array(state["f"], dtype=float)
        self._scalars = np.array(state["scalars"], dtype=float)
        self._prev = np.array(state["prev"], dtype=float)
        self._v = np.array(state["v"], dtype=float) if "v" in state else np.zeros_like(self._v)
        if "snapshot_times" in state:
            times, files = np.asarray(state["snapshot_times"]), np.asarray(state["snapshot_files"])
            self._snapshots = [(float(t), str(name)) for t, name in zip(times, files, strict=True)]
        if self._scalars.shape != (5,):  # a state saved before the kinetic energy was kept
            self._scalars = np.concatenate([self._scalars, np.zeros(5 - self._scalars.size)])
        self.newton.reset()

    # ---------------------------------------------------------------------------------------------- inputs
    def _check_inputs(self, dt, forces, kmag, theta_ref, hold):
        n = self.grid.n_cells
        if not (np.isfinite(dt) and dt > 0):
            raise ModelInputError(f"dt = {dt!r} s: expected a positive step")
        if hold not in HOLDS:
            raise ModelInputError(f"hold = {hold!r}: expected one of {HOLDS}")
        forces = np.asarray(forces, dtype=float)
        if forces.shape != (n, 3):
            raise ModelInputError(f"forces must have shape ({n}, 3) [N], got {forces.shape}")
        if not np.all(np.isfinite(forces)):
            raise ModelInputError(f"forces contain {int((~np.isfinite(forces)).sum())} non-finite value(s)")
        if kmag is not None:
            kmag = np.asarray(kmag, dtype=float)
            if kmag.shape != (n,):
                raise ModelInputError(f"kmag must have shape ({n},) [N·m/rad], got {kmag.shape}")
            if not np.all(np.isfinite(kmag)):
                raise ModelInputError(f"kmag contains {int((~np.isfinite(kmag)).sum())} non-finite value(s) [N·m/rad]")
        if theta_ref is not None:
            theta_ref = np.asarray(theta_ref, dtype=float)
            if theta_ref.shape != (n,) or not np.all(np.isfinite(theta_ref)):
                raise ModelInputError(f"theta_ref must be a finite ({n},) array [rad], got shape {theta_ref.shape}")
        return forces, kmag, theta_ref

    def _check_section_spring(self, kmag_section):
        """The cross-section spring blocks as (nl, nw, nw) [N·m/rad], or None where they are absent or all zero."""
        if kmag_section is None:
            return None
        nw, nl = self.grid.nw, self.grid.nl
        blocks = np.asarray(kmag_section, dtype=float)
        if blocks.shape != (nl, nw, nw):
            raise ModelInputError(f"kmag_section must have shape ({nl}, {nw}, {nw}) [N·m/rad], got {blocks.shape}")
        if not np.all(np.isfinite(blocks)):
            raise ModelInputError(
                f"kmag_section contains {int((~np.isfinite(blocks)).sum())} non-finite value(s) [N·m/rad]"
            )
        if not np.any(blocks):
            return None
        asym = float(np.max(np.abs(blocks - blocks.transpose(0, 2, 1))))
        if asym > 1e-9 * float(np.max(np.abs(blocks))):
            raise ModelInputError(
                f"kmag_section blocks must be symmetric (a spring has an energy): largest |P − Pᵀ| = {asym:.3e} N·m/rad"
            )
        return blocks

    def _spring(self, kmag, theta_ref, kmag_section=None):
        """The spring ½ δθᵀ (diag(kmag) + P) δθ, δθ = θ − θ_ref, as the solvers' ``extra`` term (module docstring).

        kmag (N,) or None: per-cell springs; kmag_section (nl, nw, nw) or None: symmetric blocks P_j that couple the
        cells of cross-section j (cells j·nw … j·nw + nw − 1), so P is block diagonal [N·m/rad].
        """
        free = self.disc.free_ids
        cols = (6 * free[:, None] + np.arange(6)).ravel()
        n = self.grid.n_cells
        stiffness = sp.diags(np.zeros(n) if kmag is None else kmag)
        if kmag_section is not None:
            stiffness = stiffness + sp.block_diag(list(kmag_section))
        stiffness = stiffness.tocsr()

        def extra(x, d, want_tangent):
            theta, jt = self.angles.jacobian(x, d)
            dth = theta - theta_ref
            torque = stiffness @ dth
            r = (jt.T @ torque).reshape(-1, 6)
            energy = 0.5 * float(dth @ torque)
            if not want_tangent:
                return r, None, energy
            jf = jt[:, cols]
            return r, (jf.T @ stiffness @ jf).tocsr(), energy

        return extra

    # ------------------------------------------------------------------------------------------------ step
    def step(self, t, dt, forces, kmag=None, theta_ref=None, hold="zoh", kmag_section=None) -> dict:
        """Equilibrium under the cell forces (N, 3) [N] at t + dt (and the optional torsional spring).

        kmag (N,) [N·m/rad]: linearised magnetic torsional stiffness per cell; the load becomes forces plus
        −kmag_k (θ_k − θ_ref,k) about x. A negative kmag_k (a magnetic torque that grows as the cell turns, which
        PEEC reports in some cells) is a destabilising spring: accepted; where it makes the total tangent
        indefinite the factorisation falls back to a pivoting sparse LU, and where the equilibrium it was on ends
        (a limit point) the increment takes the overdamped passage (``ShellConfig.passage``) or, with
        ``passage = "none"``, ends in ConvergenceError (the master then cuts the step). kmag_section (nl, nw, nw)
        [N·m/rad]: optional symmetric blocks that couple the cells of each cross-section in the same spring,
        ½ δθᵀ P δθ (PEEC's magnetic stiffness within a cross-section, ``models.peec.forces.section_split``).
        theta_ref (N,) [rad]: the θ at which ``forces`` were evaluated (default: θ at the start of the step).
        ``hold`` only matters for a dynamic solver; the static load is the value at t + dt either way. Returns a
        report (iterations, factorisations, times [s]; after an overdamped passage also ``passage_steps`` and
        ``passage_dissipation`` [J], :meth:`_overdamped_passage`).
        Raises ConvergenceError leaving the state unchanged; ModelInputError on bad inputs.
        """
        forces, kmag, theta_ref = self._check_inputs(dt, forces, kmag, theta_ref, hold)
        kmag_section = self._check_section_spring(kmag_section)
        if self.config.blas_threads is None:
            return self._step(t, dt, forces, kmag, theta_ref, hold, kmag_section)
        with blas_limit(self.config.blas_threads):
            return self._step(t, dt, forces, kmag, theta_ref, hold, kmag_section)

    def _step(self, t, dt, forces, kmag, theta_ref, hold, kmag_section=None):
        t0 = time.perf_counter()
        f_new = self.angles.cells.spread(forces)
        theta0 = self.theta()
        if theta_ref is None:
            theta_ref = theta0
        if kmag is not None and not np.any(kmag != 0):
            kmag = None
        extra = self._spring(kmag, theta_ref, kmag_section) if kmag is not None or kmag_section is not None else None
        report = {"iterations": 0, "factorisations": 0, "chord_iterations": 0, "tangents": 0, "residuals": 0}
        report["increments"] = 0
        for key in ("time_assemble", "time_factorise", "time_solve", "time_residual"):
            report[key] = 0.0
        saved = self.get_state()
        try:
            if self.dynamics is not None:
                self._advance_dynamic(f_new, extra, t, dt, hold, report)
            else:
                self._advance(self._f, f_new, extra, kmag, theta_ref, t, dt, self.config.max_load_cuts, report)
        except ConvergenceError:
            self.set_state(saved)
            raise
        self._scalars[0] = t + dt
        report["time_total"] = time.perf_counter() - t0
        return report

    def _advance_dynamic(self, f_new, extra, t, dt, hold, report):
        """`dynamic`: integrate the tape's motion over [t, t + dt] (:class:`..solvers.shell_dynamic.ShellDynamics`)."""
        u, w, v, ep, depbar, st = self.dynamics.advance(
            self._u, self._w, self._v, self._ep, self._f, f_new, dt, hold=hold, t=t, extra=extra
        )
        self._scalars[1] += st.external_work
        self._scalars[2] += st.plastic_dissipation
        self._scalars[3] = st.strain_energy
        self._scalars[4] = st.kinetic_energy
        self._u, self._w, self._v, self._ep, self._sig = u, w, v, ep, st.sig
        self._epbar = self._epbar + depbar
        self._f = f_new.copy()
        report["increments"] += st.steps
        report["iterations"] += st.steps

    def _advance(self, f_old, f_new, extra, kmag, theta_ref, t, dt, cuts, report):
        try:
            self._solve_increment(f_new, extra, kmag, theta_ref, t, dt, report)
        except ConvergenceError as failure:
            if cuts <= 0:
                if self.config.passage == "none" or self.config.solver != "static":
                    raise
                self._overdamped_passage(f_new, extra, kmag, theta_ref, t, dt, report, failure)
                return
            f_mid = 0.5 * (f_old + f_new)
            self._advance(f_old, f_mid, extra, kmag, theta_ref, t, 0.5 * dt, cuts - 1, report)
            self._advance(f_mid, f_new, extra, kmag, theta_ref, t + 0.5 * dt, 0.5 * dt, cuts - 1, report)

    def _passage_masses(self):
        """(M (n, 6) [kg, kg·m²], ω_m [rad/s]): the lumped masses of the `dynamic` solver (rotary inertia scaled by
        ``rotary_scale``) and its highest membrane frequency 2 c_P/h (:mod:`..solvers.shell_dynamic`)."""
        if self._passage_mass is None:
            from ..solvers.shell_dynamic import ShellDynamics

            dyn = ShellDynamics(self.disc, self.material.density, self.config.rotary_scale)
            self._passage_mass = (dyn.mass, dyn.omega_membrane)
        return self._passage_mass

    def _overdamped_passage(self, f_new, extra, kmag, theta_ref, t, dt, report, failure):
        """Pass a limit point of the static path under the load f_new (n, 3) [N]: the increment that failed every
        load cut (``failure``) is replaced by the overdamped motion to the equilibrium beyond it.

        Past a limit point (a fold: the tangent's lowest eigenvalue falls to zero as the load approaches it, and
        beyond it there is no equilibrium nearby) the tape moves dynamically to a remote stable equilibrium. The
        passage integrates the high-damping limit of the `dynamic` solver's equations, c M ṗ = f_ext − f_int(p)
        (inertia dropped against mass-proportional damping c [1/s], M the lumped masses of
        :meth:`_passage_masses`), by backward Euler: step k solves

            R(p_{k+1}) + μ_k M (p_{k+1} − p_k) = 0,    μ_k = c/h_k [1/s²],

        with the static solver, the viscous term as an ``extra`` conservative term of the step (the energy
        ½ μ_k |p − p_k|²_M). Its tangent K + μ_k M is positive definite where μ_k M exceeds the tangent's negative
        curvature, so each step is a minimisation Newton can do, while the sequence of steps descends the incremental
        potential to the remote minimum [KelleyKeyes1998]. Each step commits its plastic increment (the path is
        followed, as the `dynamic` solver commits every step). μ₀ = ``passage_start`` · ω_m²; a step that converges
        divides μ by 4 (the time step grows), one that fails multiplies it by 8 and is retried; once μ ≤ 10⁻⁵ μ₀ a
        plain static solve at f_new ends the passage, so the state returned is an equilibrium within the solver's
        tolerance. The viscous work Σ μ_k |p_{k+1} − p_k|²_M [J] is the energy the snap releases: it is added to the
        external work (the loads' work is the stored energy + plastic + viscous dissipation) and reported as
        ``report["passage_dissipation"]``. Raises ConvergenceError (naming ``failure``) after ``passage_max_steps``.

        [KelleyKeyes1998] C. T. Kelley, D. E. Keyes, "Convergence analysis of pseudo-transient continuation",
        SIAM J. Numer. Anal. 35 (1998) 508–523.
        """
        c = self.config
        mass, omega = self._passage_masses()
        free = self.disc.free_ids
        mu = c.passage_start * omega**2
        mu_end, mu_max = 1e-5 * mu, omega**2
        report.setdefault("passage_steps", 0)
        report.setdefault("passage_dissipation", 0.0)
        for _ in range(c.passage_max_steps):
            if mu <= mu_end:
                try:
                    self._solve_increment(f_new, extra, kmag, theta_ref, t, dt, report)
                    return
                except ConvergenceError:
                    mu = 4.0 * mu_end  # not yet in the basin of an equilibrium: go on moving
            anchor = np.column_stack([self._u, self._w])
            term = _viscous_term(mass, anchor, mu, free)
            try:
                self._solve_increment(f_new, term if extra is None else _sum_terms(extra, term), kmag, theta_ref,
                                      t, dt, report)  # fmt: skip
            except ConvergenceError:
                mu *= 8.0
                if mu > mu_max:
                    break
                continue
            dp = np.column_stack([self._u, self._w]) - anchor
            dissipated = mu * float(np.sum(mass * dp * dp))
            self._scalars[1] += dissipated
            report["passage_dissipation"] += dissipated
            report["passage_steps"] += 1
            mu *= 0.25
        raise ConvergenceError(
            f"{failure}; the overdamped passage did not reach an equilibrium in {c.passage_max_steps} steps "
            f"(viscous stiffness μ = {mu:.3e} 1/s² at the end, from {c.passage_start * omega**2:.3e})",
            t=t,
            dt=dt,
        )

    def _solve_increment(self, f_new, extra, kmag, theta_ref, t, dt, report):
        c = self.config
        r0, e0, _, _ = self.disc.forces(self._u, self._w, self._ep)
        if c.solver == "static":
            x, d, pts, stats = self.newton.solve(
                self._u, self._w, self._ep, f_new, extra=extra, refactorise=not c.reuse_factorisation,
                predictor=self._predictor(f_new), t=t, dt=dt, start=(r0, e0),
            )  # fmt: skip
        else:
            x, d, pts, stats = kinetic_relaxation(
                self.disc, self._u, self._w, self._ep, f_new, extra=extra, rtol=c.relax_rtol,
                max_steps=c.relax_max_steps, t=t, dt=dt,
            )  # fmt: skip
        sig, ep_new, dep, _ = pts
        r1 = stats.internal_forces
        if r1 is None:
            r1, e1, _, _ = self.disc.forces(x, d, self._ep)
        else:
            e1 = stats.energy
        work = self._increment_work(x, d, r0, r1)
        report["residuals"] += 2  # r0 and the work's midpoint
        vol = self.disc.area[:, None] * 0.5 * self.geometry.thickness * self.disc.wq[None, :]
        dissipated = float(np.sum(self.material.yield_stress * dep * vol))
        self._scalars[1] += work
        self._scalars[2] += dissipated
        self._prev = np.stack([x - self._u, d - self._w, f_new - self._f])
        self._u, self._w, self._ep, self._sig = x, d, ep_new, sig
        self._epbar = self._epbar + dep
        self._f = f_new.copy()
        # stored energy: the incremental potential at the solution less the increment's dissipation σ_y Δε̄_p
        # (the elastic energy of the trial state is that of the committed one: the same strains and ε_p)
        self._scalars[3] = e1 - dissipated
        report["increments"] += 1
        report["iterations"] += stats.iterations
        report["factorisations"] += stats.factorisations
        report["chord_iterations"] += stats.chord_iterations
        report["tangents"] += stats.tangents
        report["residuals"] += stats.residuals
        for key in ("time_assemble", "time_factorise", "time_solve", "time_residual"):
            report[key] += getattr(stats, key)

    def _increment_work(self, x, d, r0=None, r1=None):
        """Work [J] of the external loads (cell forces and the kmag spring) over the increment to (x, d).

        The static increment follows the equilibrium path of its load ramp, on which the loads equal the internal
        forces f_int = ∂Π_n/∂(x, d) of the increment's incremental potential Π_n (stored energy + σ_y Δε̄_p from
        the committed plastic state). Their work is therefore path-independent, W = ∫ f_int · dp between the two
        end states along any path p(s), and is evaluated by Simpson's rule (one internal-force evaluation at the
        midpoint) on a path that turns the particles' neighbourhoods instead of cutting across the rotation:
        p(s) = p₀ + s Δp + 4 s (1 − s) C, where C moves the straight midpoint onto the rotated one (directors: the
        great-circle midpoint; positions: −¼ of the second-order rotation correction of
        :class:`..solvers.shell_newton._RotationCorrection`, shared with the solver). The straight path would
        stretch the membrane and shorten the directors at its midpoint by O(Δθ²) and cross the yield surface there.
        For an elastic increment Π_n is a quartic polynomial of the state, so Simpson's rule is exact; the
        trapezoidal rule on the applied forces, ½ (f_old + f_new)·Δx, overestimates the work of a stiffening twisted
        tape by 38 % in one increment and 6 % in four (BENCHMARKS.md "Tape shell").
        """
        disc, ep = self.disc, self._ep
        d0 = self._w.copy()
        d0[:, 2] += 1.0
        d1 = d.copy()
        d1[:, 2] += 1.0
        axis, angle = _director_rotation(d0, d1)
        mid_dir = _rotate(axis, 0.5 * angle, d0) * (0.5 * (np.linalg.norm(d0, axis=1) + np.linalg.norm(d1, axis=1))
                                                    / np.linalg.norm(d0, axis=1))[:, None]  # fmt: skip
        c_dir = mid_dir - 0.5 * (d0 + d1)
        c_pos = -0.25 * self.newton.rotation.field(self._u, axis * angle[:, None])
        c = np.column_stack([c_pos, c_dir])
        dp = np.column_stack([x - self._u, d - self._w])
        if r0 is None:
            r0 = disc.forces(self._u, self._w, ep)[0]
        r_mid = disc.forces(0.5 * (self._u + x) + c_pos, 0.5 * (self._w + d) + c_dir, ep)[0]
        if r1 is None:
            r1 = disc.forces(x, d, ep)[0]
        return float(np.sum(r0 * (dp + 4.0 * c) + 4.0 * r_mid * dp + r1 * (dp - 4.0 * c))) / 6.0

    def _predictor(self, f_new):
        """Guess of the increment: the last one continued as a screw motion, as a function of its scale σ.

        Each particle's last increment is read as a screw about the axis e_a of its director's rotation (the smallest
        rotation taking d_old to d, angle φ_a): Δu = (R(φ) − I) r + Δu_∥ with r ⊥ e_a. Continuing it by τ = σ s
        (s: the projection of the new load increment on the last, clipped to [0, 2]) turns the director by R(τφ)
        and moves the particle by

            du(τ) = R((1 + τ) φ/2) · sin(τφ/2)/sin(φ/2) · Δu_⊥ + τ Δu_∥,

        which for cross-sections turning about a common axis is the exact rotation by τφ for every τ (τ = 1: the
        last displacement increment turned by R(φ)). The plain extrapolation u + τ Δu stretches every rotating bond
        at second order, which the stiff membrane answers with a residual ~10⁴ × the load increment; so does
        scaling a rotated increment linearly, R(τφ) τ Δu, for τ ≠ 1. Returns a callable σ → (du, dw) (n, 3) each
        (the solver searches σ, :class:`..solvers.newton_strategies.SearchedPredictor`), or None without a
        previous increment.
        """
        df_prev = self._prev[2]
        norm2 = float(np.sum(df_prev * df_prev))
        if norm2 == 0.0:
            return None
        s = float(np.clip(np.sum((f_new - self._f) * df_prev) / norm2, 0.0, 2.0))
        if s == 0.0:
            return None
        d = self._w.copy()
        d[:, 2] += 1.0
        return _screw_path(self._prev[0], d - self._prev[1], d, s)

    # ---------------------------------------------------------------------------------------------- output
    @property
    def positions(self) -> np.ndarray:
        """(n, 3) current mid-surface positions [m] (copy)."""
        return self.disc.positions(self._u, self._w)[0]

    @property
    def directors(self) -> np.ndarray:
        """(n, 3) current directors [-] (copy)."""
        return self.disc.positions(self._u, self._w)[1]

    @property
    def displacements(self) -> np.ndarray:
        """(n, 3) current mid-surface displacements [m] (copy)."""
        return self._u.copy()

    def theta(self) -> np.ndarray:
        """(N,) rotation of each cell's cross-section about x [rad]."""
        return self.angles.theta(self._u, self._w)

    def cell_displacements(self) -> np.ndarray:
        """(N, 3) displacement of each cell's material centroid [m]."""
        return self.angles.cells.centroids(self._u)

    def von_mises(self) -> np.ndarray:
        """(n, ng) plane-stress von Mises stress at every point [Pa] (ξ = −1 bottom … +1 top)."""
        s = self._sig
        return np.sqrt(np.maximum(s[..., 0] ** 2 - s[..., 0] * s[..., 1] + s[..., 1] ** 2 + 3 * s[..., 2] ** 2, 0.0))

    def plastic_strain(self) -> np.ndarray:
        """(n, ng) equivalent plastic strain at every point [-]."""
        return self._epbar.copy()

    def _cell_max(self, values) -> np.ndarray:
        """(N,) max over each coupling cell's particles (and thickness points) of a (n, ng) field."""
        cells = self.angles.cells
        out = np.zeros(cells.n_cells)
        inside = cells.cell_of >= 0
        np.maximum.at(out, cells.cell_of[inside], np.asarray(values).max(axis=1)[inside])
        return out

    def cell_von_mises(self) -> np.ndarray:
        """(N,) largest von Mises stress over each cell's particles and thickness points [Pa]."""
        return self._cell_max(self.von_mises())

    def cell_plastic_strain(self) -> np.ndarray:
        """(N,) largest equivalent plastic strain over each cell's particles and thickness points [-]."""
        return self._cell_max(self._epbar)

    def outputs(self) -> dict:
        """Scalar outputs: max von Mises [Pa], plastic fraction [-], max ε̄_p [-], energies [J]."""
        free = ~self.disc.fixed
        vm = self.von_mises()
        return {
            "max_von_mises": float(vm.max()),
            "plastic_fraction": float(np.mean(self._epbar[free] > 0.0)),
            "max_plastic_strain": float(self._epbar.max()),
            "strain_energy": float(self._scalars[3]),
            "plastic_dissipation": float(self._scalars[2]),
            "kinetic_energy": float(self._scalars[4]),
            "external_work": float(self._scalars[1]),
        }

    def write_snapshot(self, directory, t) -> pathlib.Path:
        """Write the deformed tape (mid-surface ± t/2 along the directors, hexahedra) as VTK XML and update the
        ``.pvd`` series in ``directory``; point data: displacement, von Mises and ε̄_p of the nearest surface."""
        from .snapshots import write_snapshot

        return write_snapshot(self, pathlib.Path(directory), float(t), self._snapshots)
