"""Kernel identities: normalisation ∫W dV = 1 and the first moment ∫(x − x₀) ⊗ ∇W dV = −I (docs/contributing.md §5)."""

import numpy as np
import pytest
from scipy import integrate

from rebcosim.models.common import ModelInputError
from rebcosim.models.sph.core.kernels import QUINTIC_SPLINE, WENDLAND, get_kernel

KERNELS = [WENDLAND, QUINTIC_SPLINE]
H = 0.7  # an arbitrary smoothing length [m]: the identities hold for every h


def _radial(kernel, dim, fn):
    """∫ over the support of fn(r) times the measure of a d-sphere shell (2, 2πr, 4πr²)."""
    shell = {1: lambda r: 2.0, 2: lambda r: 2 * np.pi * r, 3: lambda r: 4 * np.pi * r * r}[dim]
    breaks = [H, 2 * H]
    val, err = integrate.quad(lambda r: shell(r) * fn(r), 0.0, kernel.support(H), points=breaks, epsabs=1e-13)
    return val


@pytest.mark.parametrize("kernel", KERNELS, ids=lambda k: k.name)
@pytest.mark.parametrize("dim", [1, 2, 3])
def test_kernel_integrates_to_one(kernel, dim):
    total = _radial(kernel, dim, lambda r: kernel.w(r, H, dim))
    assert total == pytest.approx(1.0, abs=1e-10)  # quadrature tolerance (scipy quad, smooth pieces)


@pytest.mark.parametrize("kernel", KERNELS, ids=lambda k: k.name)
@pytest.mark.parametrize("dim", [1, 2, 3])
def test_first_moment_of_gradient_is_minus_identity(kernel, dim):
    # ∫ (x−x0)_i ∂_j W dV = δ_ij ∫ r dW/dr (1/d) dV  (isotropy), which is −δ_ij by integration by parts
    diag = _radial(kernel, dim, lambda r: r * kernel.dw(r, H, dim) / dim)
    assert diag == pytest.approx(-1.0, abs=1e-10)


@pytest.mark.parametrize("kernel", KERNELS, ids=lambda k: k.name)
def test_derivative_matches_finite_difference(kernel):
    r = np.linspace(0.05, kernel.support(H) - 0.05, 37)
    step = 1e-6
    fd = (kernel.w(r + step, H, 3) - kernel.w(r - step, H, 3)) / (2 * step)
    # central difference error ~ step² W''' ≈ 1e-12 relative to W
    assert np.allclose(kernel.dw(r, H, 3), fd, rtol=1e-6, atol=1e-9 * kernel.w(0.0, H, 3))


@pytest.mark.parametrize("kernel", KERNELS, ids=lambda k: k.name)
def test_compact_support_and_smooth_edge(kernel):
    edge = kernel.support(H)
    assert kernel.w(edge * (1 + 1e-12), H, 2) == 0.0 and kernel.dw(edge * (1 + 1e-12), H, 2) == 0.0
    # W and dW/dr vanish at the edge with their polynomial order (W ~ (1 − q/q_max)^4 or ^5)
    assert 0.0 <= kernel.w(edge * (1 - 1e-6), H, 2) < 1e-20 * kernel.w(0.0, H, 2)


def test_bad_arguments_name_the_parameter():
    with pytest.raises(ModelInputError, match="dim"):
        WENDLAND.w(0.1, 1.0, 4)
    with pytest.raises(ModelInputError, match="smoothing length"):
        WENDLAND.w(0.1, -1.0, 2)
    with pytest.raises(ModelInputError, match="kernel"):
        get_kernel("cubic")
