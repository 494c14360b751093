"""Forces, torque and the magnetic stiffness kmag against finite differences of the model (docs/theory/peec.md §7)."""

import numpy as np
import pytest
from peec_helpers import tape_grid

from rebcosim.models.peec import ConstantCriticalCurrent, FieldHistory, PeecConfig, PeecModel
from rebcosim.models.peec.forces import frame, section_split


def _meissner_state(self_field=False):
    # constant 0.5 T after a ramp, Kc = 1e9 A/m: |K|/Kc ≪ 1, so a θ change is answered purely inductively
    field = FieldHistory.table([0.0, 10.0], [0.0, 0.5], angle=np.deg2rad(18))
    config = PeecConfig(field=field, critical_current=ConstantCriticalCurrent(1e9), self_field=self_field)
    model = PeecModel(tape_grid(4, 6), config)
    theta = 0.02 * np.sin(np.arange(model.grid.n_cells))
    model.step(0.0, 10.0, theta)
    model.step(10.0, 5.0, theta)
    return model, theta


def _fd_torque_derivative(model, theta, direction, delta=1e-4):
    """−(τ(θ + δ d) − τ(θ − δ d))/(2δ) after an inductive (zoh, 1 µs) step: central difference, error O(δ²)."""
    saved = model.get_state()
    out = []
    for sign in (1.0, -1.0):
        model.set_state(saved)
        new = theta + sign * delta * direction
        model.step(model.t, 1e-6, new)
        out.append(model.cell_torques(new))
    model.set_state(saved)
    return -(out[0] - out[1]) / (2 * delta)


@pytest.mark.parametrize("self_field", [False, True])
def test_kmag_cell_matches_finite_difference(self_field):
    model, theta = _meissner_state(self_field)
    kmag = model.kmag(theta)
    for k in (0, 3, 9, 13, 23):
        d = np.zeros(model.grid.n_cells)
        d[k] = 1.0
        fd = _fd_torque_derivative(model, theta, d)[k]
        # without self-field kmag is the exact derivative (FD error ~δ² and Newton tolerance: 1e-5 of the scale);
        # with it, kmag freezes B_self's own dependence on I: 2 % of the scale
        tol = 1e-5 if not self_field else 2e-2
        assert kmag[k] == pytest.approx(fd, abs=tol * np.abs(kmag).max())


def test_kmag_section_matches_finite_difference():
    model, theta = _meissner_state()
    kmag = model.kmag(theta, mode="section")
    grid = model.grid
    j = 2
    d = np.zeros(grid.n_cells)
    d[j * grid.nw : (j + 1) * grid.nw] = 1.0
    fd = _fd_torque_derivative(model, theta, d)
    cells = slice(j * grid.nw, (j + 1) * grid.nw)
    assert kmag[cells] == pytest.approx(fd[cells], abs=1e-5 * np.abs(kmag).max())
    assert kmag[cells].sum() > 0  # turning a section away from its Meissner state costs torque: a spring


def test_kmag_dominant_is_the_absolute_row_sum_of_the_finite_difference_matrix():
    model, theta = _meissner_state()
    n = model.grid.n_cells
    columns = []
    for j in range(n):
        d = np.zeros(n)
        d[j] = 1.0
        columns.append(_fd_torque_derivative(model, theta, d))
    matrix = np.array(columns).T  # K_kj = −∂τ_k/∂θ_j by central differences
    dominant = model.kmag(theta, mode="dominant")
    # Σ_j |K_kj| (forces.kmag docstring); the FD matrix carries ~1e-5 of the scale per entry (the test above), so the
    # row sums of n entries agree to n·1e-5 of the largest entry
    assert dominant == pytest.approx(np.abs(matrix).sum(axis=1), abs=n * 1e-5 * np.abs(matrix).max())
    assert np.all(dominant >= np.abs(model.kmag(theta)) * (1 - 1e-12))  # ≥ |diagonal| by construction


def _fd_stiffness_matrix(model, theta):
    n = model.grid.n_cells
    return np.array([_fd_torque_derivative(model, theta, np.eye(n)[j]) for j in range(n)]).T  # K_kj = −∂τ_k/∂θ_j


def test_stiffness_matrix_matches_finite_differences():
    model, theta = _meissner_state()
    matrix = model.stiffness_matrix(theta)
    # entrywise against central differences: 1e-5 of the scale, as the kmag tests above (FD error ~δ², Newton tol)
    assert matrix == pytest.approx(_fd_stiffness_matrix(model, theta), abs=1e-5 * np.abs(matrix).max())
    # its diagonal is the cell kmag, and its section row sums the section kmag (the same terms, summed differently)
    scale = np.abs(matrix).max()
    assert np.diag(matrix) == pytest.approx(model.kmag(theta, mode="cell"), abs=1e-12 * scale)
    nw, nl = model.grid.nw, model.grid.nl
    sections = matrix.reshape(nl * nw, nl, nw).sum(axis=2)[np.arange(nl * nw), np.arange(nl * nw) // nw]
    assert sections == pytest.approx(model.kmag(theta, mode="section"), abs=1e-12 * scale)


def test_section_split_is_a_psd_block_spring_and_a_diagonally_dominant_rest():
    model, theta = _meissner_state()
    matrix = model.stiffness_matrix(theta)
    nw, nl = model.grid.nw, model.grid.nl
    blocks, rest = section_split(matrix, nw)
    assert blocks.shape == (nl, nw, nw) and rest.shape == (nl * nw,)
    scale = np.abs(matrix).max()
    spring = np.zeros_like(matrix)
    for j, block in enumerate(blocks):
        cells = slice(j * nw, (j + 1) * nw)
        assert block == pytest.approx(block.T, abs=1e-14 * scale)  # symmetric: a spring with an energy
        assert np.linalg.eigvalsh(block).min() >= -1e-12 * scale  # positive semi-definite (eigenvalues clipped at 0)
        spring[cells, cells] = block
    # the rest R = K − P is bounded by its absolute row sums, so diag(rest) − R is diagonally dominant: its
    # symmetric part has no eigenvalue below 0 (Gershgorin), which is what keeps the iteration contracting
    remainder = matrix - spring
    assert rest == pytest.approx(np.abs(remainder).sum(axis=1), rel=1e-12)
    dominant = np.diag(rest) - remainder
    assert np.linalg.eigvalsh(0.5 * (dominant + dominant.T)).min() >= -1e-12 * scale
    # P reproduces the symmetric, positive part of each block: for a block that is already SPD it is the block
    spd = np.diag([3.0, 2.0]) + 0.5
    assert section_split(spd, 2)[0][0] == pytest.approx(spd, rel=1e-14)
    assert section_split(spd, 2)[1] == pytest.approx([0.0, 0.0], abs=1e-14)
    with pytest.raises(ValueError, match="cross-sections"):
        section_split(matrix, nw + 1)


def test_forces_are_lorentz_forces_on_edge_currents():
    model, theta = _meissner_state()
    f = model.bar_forces(theta)
    bars = model.system.bars
    ib = model.bar_currents()
    theta_bar = model.system.bar_average @ theta
    w, n = frame(theta_bar)
    b = 0.5 * np.array([0.0, np.cos(np.deg2rad(18)), np.sin(np.deg2rad(18))])
    # x-bar: F = I l x̂ × B, y-bar: F = I l ŵ × B (applied field, no self-field in this model)
    d = np.where((bars.direction == 0)[:, None], np.array([1.0, 0.0, 0.0]), w)
    expected = (ib * bars.length)[:, None] * np.cross(d, b)
    assert np.allclose(f, expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())
    assert np.allclose(model.cell_forces(theta).sum(axis=0), f.sum(axis=0), atol=1e-12 * np.abs(f).sum())
