"""SI constants of the seed case (docs/design.md §1), each with its source.

>>> round(SEED_TAPE.poisson_ratio, 3)
0.319
>>> round(shear_modulus(182e9, 0.319) / 1e9)
69
"""

from __future__ import annotations

from dataclasses import dataclass

MU0 = 4e-7 * 3.141592653589793  # vacuum permeability [H/m] (pre-2019 SI value; 2019 SI differs by 5e-10 rel)


def shear_modulus(youngs_modulus: float, poisson_ratio: float) -> float:
    """G = E / (2(1 + ν)) [Pa]."""
    return youngs_modulus / (2.0 * (1.0 + poisson_ratio))


@dataclass(frozen=True)
class TapeGeometry:
    """Tape dimensions [m] (docs/design.md §1). x along the length, y across the width, z through the thickness.

    length : float — tape length [m]
    width : float — tape width [m]
    thickness : float — total tape thickness [m]
    clip_length : float — length clipped (fixed) at each end [m]
    """

    length: float = 45e-3
    width: float = 4e-3
    thickness: float = 50e-6
    clip_length: float = 10e-3

    def __post_init__(self):
        for name in ("length", "width", "thickness"):
            value = getattr(self, name)
            if not value > 0:
                raise ValueError(f"TapeGeometry.{name} must be a positive length in metres, got {value!r}")
        if not 0 <= 2 * self.clip_length < self.length:
            raise ValueError(
                f"TapeGeometry.clip_length = {self.clip_length!r} m: two clips must leave a free span "
                f"inside the {self.length} m tape"
            )

    @property
    def free_span(self) -> float:
        """Unclipped length between the clips [m]."""
        return self.length - 2.0 * self.clip_length


@dataclass(frozen=True)
class TapeMaterial:
    """Homogenised Cu/Hastelloy composite, elastic–perfectly-plastic, von Mises (docs/design.md §1).

    density : float — ρ [kg/m³]
    youngs_modulus : float — E [Pa]
    shear_modulus : float — G [Pa]
    yield_stress : float — σ_y, von Mises [Pa]
    """

    density: float = 8890.0
    youngs_modulus: float = 182e9
    shear_modulus: float = 69e9
    yield_stress: float = 800e6

    def __post_init__(self):
        for name in ("density", "youngs_modulus", "shear_modulus", "yield_stress"):
            value = getattr(self, name)
            if not value > 0:
                raise ValueError(f"TapeMaterial.{name} must be positive (SI), got {value!r}")
        if not -1.0 < self.poisson_ratio < 0.5:
            raise ValueError(
                f"TapeMaterial: E = {self.youngs_modulus!r} Pa and G = {self.shear_modulus!r} Pa give "
                f"ν = E/2G − 1 = {self.poisson_ratio:.4f}, outside (−1, 0.5)"
            )

    @property
    def poisson_ratio(self) -> float:
        """ν = E/(2G) − 1 [-]."""
        return self.youngs_modulus / (2.0 * self.shear_modulus) - 1.0

    @property
    def bulk_modulus(self) -> float:
        """K = E / (3(1 − 2ν)) [Pa]."""
        return self.youngs_modulus / (3.0 * (1.0 - 2.0 * self.poisson_ratio))

    @property
    def lame_lambda(self) -> float:
        """λ = K − 2G/3 [Pa]."""
        return self.bulk_modulus - 2.0 * self.shear_modulus / 3.0

    @property
    def p_wave_speed(self) -> float:
        """c_P = √((K + 4G/3)/ρ) [m/s] (docs/theory/sph.md §2.6: 5402 m/s for the tape)."""
        return ((self.bulk_modulus + 4.0 * self.shear_modulus / 3.0) / self.density) ** 0.5


@dataclass(frozen=True)
class PowerLaw:
    """REBCO power law E = Ec (|K|/Kc)^n (docs/design.md §1).

    ec : float — electric-field criterion Ec [V/m]
    n : float — power-law exponent [-]
    """

    ec: float = 1e-4
    n: float = 25.0

    def __post_init__(self):
        if not self.ec > 0:
            raise ValueError(f"PowerLaw.ec must be a positive field in V/m, got {self.ec!r}")
        if not self.n >= 1:
            raise ValueError(f"PowerLaw.n must be ≥ 1, got {self.n!r}")


SEED_GEOMETRY = TapeGeometry()
SEED_TAPE = TapeMaterial()
SEED_POWER_LAW = PowerLaw()
