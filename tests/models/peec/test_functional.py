"""Power law and the MEMEP step functional (docs/theory/peec.md §3.1): derivatives and the Newton minimiser."""

import numpy as np
import pytest

from rebcosim.models.common import CouplingGrid
from rebcosim.models.peec.functional import StepFunctional, power_law
from rebcosim.models.peec.loops import loop_system


@pytest.fixture(scope="module")
def functional():
    grid = CouplingGrid(nw=4, nl=6, length=6e-3, width=4e-3)
    system = loop_system(grid)
    bars = system.bars
    rng = np.random.default_rng(1)
    kc = np.full(bars.n_bars, 2e5)
    previous = rng.normal(0, 50, grid.n_cells)
    dflux = system.areas * 5e-3
    return StepFunctional(
        system.inductance, bars.loops, bars.signs, bars.width, bars.length, kc, 1e-4, 25.0, 0.5, previous, dflux
    ), rng


def test_power_law_values():
    v, g, u = power_law(
        np.array([-1.0, 0.5]), np.array([1e-3, 1e-3]), np.array([2e-3, 2e-3]), np.array([1e3, 1e3]), 1e-4, 25.0
    )
    # K = −Kc and Kc/2: V = l Ec (K/Kc)^n sign, G = n l Ec/(w Kc)(K/Kc)^(n−1) (docs/theory/peec.md §2, §3.1)
    assert v == pytest.approx([-2e-7, 2e-7 * 0.5**25], rel=1e-14)
    assert g == pytest.approx([25 * 2e-3 * 1e-4 / 1.0, 25 * 2e-3 * 1e-4 * 0.5**24], rel=1e-14)
    assert u == pytest.approx(2e-3 * 1e-3 * 1e3 * 1e-4 / 26 * (1 + 0.5**26), rel=1e-14)


def test_gradient_is_derivative_of_value(functional):
    f, rng = functional
    current = f.previous + rng.normal(0, 30, f.previous.size)
    direction = rng.normal(0, 1, current.size)
    eps = 1e-3
    fd = (f.value(current + eps * direction) - f.value(current - eps * direction)) / (2 * eps)
    # central difference: error O(eps²·Π''') ≪ 1e-6 relative at these scales
    assert f.gradient(current) @ direction == pytest.approx(fd, rel=1e-6)


def test_hessian_is_derivative_of_gradient(functional):
    f, rng = functional
    current = f.previous + rng.normal(0, 30, f.previous.size)
    direction = rng.normal(0, 1, current.size)
    eps = 1e-3
    fd = (f.gradient(current + eps * direction) - f.gradient(current - eps * direction)) / (2 * eps)
    assert f.hessian(current) @ direction == pytest.approx(fd, rel=1e-6, abs=1e-9 * np.abs(fd).max())
    assert np.all(np.linalg.eigvalsh(f.hessian(current)) > 0)  # SPD (docs/theory/peec.md §3.1)


def test_newton_reaches_stationary_point_from_far_start(functional):
    f, _ = functional
    result = f.minimise(np.full(f.previous.size, 1e4), tol=1e-9)  # a start far outside the power-law range
    assert result.converged
    grad = f.gradient(result.current)
    # gradient is Δt × EMF [Wb]; relative to the driving flux it vanishes to Newton's tolerance
    assert np.max(np.abs(grad)) < 1e-9 * np.max(np.abs(f.dflux))
