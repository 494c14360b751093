"""The seed's Gray–Monaghan ULSPH option: Galilean invariance, momentum conservation, Hooke with 2G and the
Jaumann rate (docs/theory/sph.md §3, docs/design.md §1)."""

import numpy as np
import pytest

from rebcosim.models.common import ModelInputError, TapeMaterial
from rebcosim.models.sph.solid.gray import GraySolid

E, NU, RHO = 2e6, 0.3975, 1000.0
G = E / (2 * (1 + NU))
MAT = TapeMaterial(density=RHO, youngs_modulus=E, shear_modulus=G, yield_stress=np.inf)
DX = 0.002


@pytest.fixture
def body(lattice):
    x = lattice([12, 12], DX)
    return GraySolid(x, DX, MAT), x


def _interior(x, solid):
    c = x.mean(axis=0)
    return np.all(np.abs(x - c) < 6 * DX - solid.kernel.support(solid.h) - 1e-12, axis=1)


def _lattice_moment(solid):
    """m = Σ_b V_b (x_b − x_a)_x ∂W_ab/∂x_a on the infinite lattice: the factor by which the uncorrected SPH
    gradient of a linear field is off (1 for an exact quadrature; ≈ 0.97 for Wendland C2, h = 1.3 dx)."""
    k = np.arange(-3, 4) * DX
    dx_, dy_ = np.meshgrid(k, k, indexing="ij")
    r = np.hypot(dx_, dy_).ravel()
    keep = r > 0
    d = solid.kernel.dw(r[keep], solid.h, 2) / r[keep]
    # (x_b − x_a)_x · dW/dr (x_a − x_b)_x / r = −dx² dW/dr / r
    return -float(np.sum(DX**2 * dx_.ravel()[keep] ** 2 * d))


def test_uniform_translation_changes_nothing(body):
    solid, _ = body
    solid.v[:, :2] = [0.3, -0.7]
    dvdt, drho, dsdt, _ = solid.rates()
    # Σ m_b v_ab ∇W with v_ab = 0 exactly: every rate is exactly zero (no AV, no stress)
    assert np.abs(dvdt).max() == 0.0 and np.abs(drho).max() == 0.0 and np.abs(dsdt).max() == 0.0


def test_pair_forces_conserve_momentum(body):
    solid, x = body
    rng = np.random.default_rng(3)
    solid.v[:, :2] = rng.normal(size=(x.shape[0], 2)) * 0.1  # compressive pairs switch the viscosity on
    solid.rho[:] = RHO * (1 + 0.01 * rng.normal(size=x.shape[0]))
    s = rng.normal(size=(x.shape[0], 3, 3)) * 1e4
    solid.s_dev[:] = 0.5 * (s + s.transpose(0, 2, 1))
    dvdt, _, _, _ = solid.rates()
    force_scale = np.abs(solid.mass[:, None] * dvdt).max()
    # antisymmetric pair terms (∇_a W_ab = −∇_b W_ba): Σ m_a dv_a/dt = 0 up to round-off of the pair sums
    assert np.abs((solid.mass[:, None] * dvdt).sum(axis=0)).max() < 1e-12 * force_scale * x.shape[0]


def test_hooke_rate_uses_2g(body):
    # v = (ε̇ x, 0): interior particles see ∇v exactly (symmetric full neighbourhood), so
    # dS_xx/dt = 2G(ε̇ − ε̇/3) = (4/3) G ε̇ — the seed prints G, which would give (2/3) G ε̇ (docs/design.md §1)
    solid, x = body
    rate = 1e-2
    solid.v[:, 0] = rate * x[:, 0]
    _, _, dsdt, _ = solid.rates()
    inner = _interior(x, solid)
    m = _lattice_moment(solid)
    assert 0.9 < m < 1.0  # the uncorrected gradient (Gray's scheme has no Bonet–Lok correction)
    # on interior particles the SPH gradient of a linear field is m times the exact one, to round-off
    assert np.allclose(dsdt[inner, 0, 0], m * 4 / 3 * G * rate, rtol=1e-10)
    assert np.allclose(dsdt[inner, 2, 2], -m * 2 / 3 * G * rate, rtol=1e-10)  # plane strain: S33 follows


def test_jaumann_rate_rotates_the_stress(body):
    # rigid spin v = ω × x: ε̇ = 0 and dS/dt = S Ωᵀ + Ω S with Ω = [[0, −ω], [ω, 0]] (Gray 2001 eq. 2)
    solid, x = body
    omega = 0.5
    c = x.mean(axis=0)
    solid.v[:, 0] = -omega * (x[:, 1] - c[1])
    solid.v[:, 1] = omega * (x[:, 0] - c[0])
    s0 = np.array([[1e4, 3e3, 0.0], [3e3, -2e4, 0.0], [0.0, 0.0, 1e4]])
    solid.s_dev[:] = s0
    _, _, dsdt, _ = solid.rates()
    om = np.zeros((3, 3))
    om[0, 1], om[1, 0] = -omega, omega
    expected = _lattice_moment(solid) * (s0 @ om.T + om @ s0)  # m: the lattice's gradient factor (above)
    inner = _interior(x, solid)
    assert np.allclose(dsdt[inner], expected, rtol=0, atol=1e-10 * np.abs(expected).max())


def test_bad_parameters(lattice):
    with pytest.raises(ModelInputError, match="artificial_stress"):
        GraySolid(lattice([4, 4], DX), DX, MAT, artificial_stress=-1.0)
