"""The overdamped passage of a limit point (:meth:`rebcosim.models.sph.shell.model.ShellModel._overdamped_passage`).

A bistable strip: an elastic clamped strip (9 × 2 mm, t = 50 µm, 5 mm free) with a destabilising torsional spring
(kmag = −2 × its linear torsional stiffness per cross-section) has two twisted equilibria, held apart by the
trapeze effect's stiffening, and a cell torque pattern (±F across the width) tilts them. On the twisted branch a
reversed torque passes the branch's limit point (a fold): the static solve finds no equilibrium near the last one
and fails every load cut, which is what ``angle_80_5T`` does at 595.5 s (docs/theory/sph.md §5.3). The strip is
mirror-symmetric in y, so the branch the passage lands on is the mirror image of the one reached statically under
the opposite torque: an answer known without the passage.
"""

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from rebcosim.models.common import ConvergenceError, CouplingGrid, TapeGeometry
from rebcosim.models.sph.shell.model import ShellConfig, ShellModel

GEOMETRY = TapeGeometry(length=9e-3, width=2e-3, thickness=50e-6, clip_length=2e-3)
GRID = CouplingGrid(nw=2, nl=9, length=GEOMETRY.length, width=GEOMETRY.width)
FREE_COLUMNS = np.abs((np.arange(9) + 0.5) * 1e-3 - 4.5e-3) < 2.5e-3
# the linear torsional stiffness of one free cross-section under the torque pattern, torque/θ_mid [N·m/rad]
# (measured: 1e-7 N·m per cross-section turns the mid-span 4.08e-5 rad), and the destabilising spring per cell
K_SECTION = 2.45e-3
KMAG = np.where(np.repeat(FREE_COLUMNS, 2), -2.0 * K_SECTION / 2, 0.0)
THETA_REF = np.zeros(GRID.n_cells)


def forces(F):
    """Cell forces (N, 3) [N]: −F and +F in z on the two cells of each free cross-section (a torque F·1 mm)."""
    f = np.zeros((GRID.n_cells, 3))
    f[0::2, 2] = np.where(FREE_COLUMNS, -F, 0.0)
    f[1::2, 2] = np.where(FREE_COLUMNS, F, 0.0)
    return f


def strip(**config):
    return ShellModel(GRID, geometry=GEOMETRY, config=ShellConfig(dx=0.25e-3, plasticity=False, max_load_cuts=2,
                                                                  **config))  # fmt: skip


def step(model, F, t=0.0):
    return model.step(t, 1.0, forces(F), kmag=KMAG, theta_ref=THETA_REF)


def mid_theta(model):
    """Mid-span θ [rad] (the mean of the middle cross-section's two cells)."""
    return float(model.theta().reshape(9, 2)[4].mean())


def static_balance(model, F):
    """(‖R‖, the solver's tolerance there [N], total potential Π [J], lowest eigenvalue of the Jacobi-scaled total
    tangent [-]) at the model's state under the load F."""
    disc, newton = model.disc, model.newton
    u, w = model.displacements, model._w
    r, energy, status, _, k = disc.tangent(u, w, model._ep)
    assert status == 0
    spring = model._spring(KMAG, THETA_REF)
    r_s, k_s, e_s = spring(u, w, True)
    f_ext = model.angles.cells.spread(forces(F))
    fx = np.zeros((disc.n, 6))
    fx[:, :3] = f_ext
    free = disc.free_ids
    res = (r + r_s - fx)[free].ravel()
    tol = newton.rtol * max(newton._norm(fx[free].ravel()), newton._norm(r[free].ravel())) + newton.atol
    potential = energy + e_s - float(np.sum(f_ext * u))
    kt = (k.tocsr() + k_s).tocsc()
    scale = sp.diags(1.0 / np.sqrt(np.abs(kt.diagonal())))
    lowest = sla.eigsh(scale @ kt @ scale, k=1, sigma=-1e-3, which="LM", return_eigenvectors=False)[0]
    return newton._norm(res), tol, potential, float(lowest)


@pytest.fixture(scope="module")
def twisted():
    """The strip on its positively twisted branch at zero torque (passage or not on the way there)."""
    model = strip()
    step(model, 0.2)
    step(model, 0.0, 1.0)
    return model.get_state()


def test_a_reversed_torque_passes_the_limit_point_to_the_mirror_equilibrium(twisted):
    # on the twisted branch at F = 0 the strip is stable and turned positively
    model = strip()
    model.set_state(twisted)
    norm, tol, _, lowest = static_balance(model, 0.0)
    assert norm <= tol and lowest > 0 and mid_theta(model) > 0.1
    # the reversed torque has no equilibrium near this branch: every load cut fails without the passage
    bare = strip(passage="none")
    bare.set_state(twisted)
    with pytest.raises(ConvergenceError):
        step(bare, -0.1, 2.0)
    start = static_balance(model, -0.1)[2]  # Π of the start state under the new load
    report = step(model, -0.1, 2.0)
    assert report["passage_steps"] > 0
    norm, tol, end, lowest = static_balance(model, -0.1)
    # an equilibrium within the solver's own tolerance (the passage ends with a static solve), and a stable one
    assert norm <= tol
    assert lowest > 0
    # backward Euler's step minimises Π + ½ μ |p − p_k|²_M from p_k, so Π falls by at least half the viscous work
    # Σ μ |Δp|²_M it reports (no tolerance: an inequality of the scheme; the work is positive)
    assert report["passage_dissipation"] > 0
    assert start - end >= 0.5 * report["passage_dissipation"]
    # the mirror image of the equilibrium the static solver reaches under +0.1 from the positive branch. Both are
    # equilibria to rtol = 1e-8 of ‖f_int‖; the Jacobi-scaled tangent's lowest eigenvalue there is 1.3e-4, so
    # each lies within 1e-8/1.3e-4 ≈ 8e-5 (relative) of the exact one: 2 × 8e-5 × 0.163 rad ≈ 2.5e-5 rad bounds
    # the difference (measured: 2.5e-11 rad)
    mirror = strip()
    mirror.set_state(twisted)
    step(mirror, 0.1, 2.0)
    assert mid_theta(model) == pytest.approx(-mid_theta(mirror), abs=3e-5)
    assert np.allclose(model.theta().reshape(9, 2), -mirror.theta().reshape(9, 2)[:, ::-1], rtol=0, atol=3e-5)


@pytest.mark.parametrize(
    "setting, value",
    [("passage", "dynamic"), ("passage_start", 0.0), ("passage_start", 2.0), ("passage_max_steps", -1)],
)
def test_passage_settings_are_checked_by_name(setting, value):
    with pytest.raises(ValueError, match=setting):
        ShellConfig(**{setting: value})


def test_a_passage_that_does_not_arrive_raises_and_leaves_the_state_unchanged(twisted):
    # one linear solve per step and three steps cannot pass the fold: the error names the static failure and the
    # passage, and the step is rolled back bit for bit
    model = strip(max_iter=1, passage_max_steps=3)
    model.set_state(twisted)
    before = model.get_state()
    with pytest.raises(ConvergenceError, match=r"did not converge.*overdamped passage did not reach an equilibrium"):
        step(model, -0.1, 2.0)
    for key, value in before.items():
        assert np.array_equal(model.get_state()[key], value), key
