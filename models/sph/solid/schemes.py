"""Which equations, corrections and solver make up a discretisation (docs/contributing.md §1: the scheme layer).

- ``solid``: TLSPH (:mod:`.tlsph`) — reference-configuration neighbours, Bonet–Lok corrected gradients,
  Ganzenmüller hourglass control, small-strain or St-Venant–Kirchhoff stress, J2 return mapping.
- ``gray``: the seed's updated-Lagrangian Gray–Monaghan SPH (:mod:`.gray`), explicit only: its own
  symplectic-Euler step, on none of the solvers (:mod:`..solvers.problem` says why).

(The reduced-dimension ``shell`` of the tape lives in :mod:`..shell`.) A scheme is a validated, frozen
set of options; ``build`` makes the model and ``solver`` the equilibrium solver (``static`` or ``relax``;
``dynamic`` is :func:`..solvers.dynamic.run_dynamic`).

>>> s = make_scheme("solid", stress="linear", hourglass=0.05)
>>> s.stress, s.hourglass, s.kernel
('linear', 0.05, 'wendland_c2')
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from ...common.errors import ModelInputError
from ...common.materials import TapeMaterial
from ..core.boundary import Boundary
from ..solvers.relax import RelaxSolver
from ..solvers.static import StaticSolver
from .gray import GraySolid
from .tlsph import TLSPHSolid

SOLVERS = {"static": StaticSolver, "relax": RelaxSolver}


@dataclass(frozen=True)
class SolidScheme:
    """TLSPH options: kernel, h/dx, stress model, 2-D assumption, α_hg, equilibrium solver."""

    kernel: str = "wendland_c2"  # Wendland C2 with h = 1.3 dx: more accurate than quintic (docs/theory/sph.md §6.2)
    h_factor: float = 1.3
    stress: str = "svk"  # rotation-invariant (tape rotations reach tenths of a radian, docs/theory/sph.md §3)
    plane: str = "stress"
    hourglass: float = 0.1  # α_hg (docs/theory/sph.md §2.4: 0.05–1 changes the static deflection < 1 %)
    solver: str = "static"  # one equilibrium per communication point (docs/design.md §4)

    def __post_init__(self):
        if self.solver not in SOLVERS:
            raise ModelInputError(f"solver = {self.solver!r}: expected one of {sorted(SOLVERS)}")
        if not self.h_factor > 0:
            raise ModelInputError(f"h_factor must be positive, got {self.h_factor!r}")

    def build(self, x_ref, spacing: float, material: TapeMaterial, depth: float = 1.0) -> TLSPHSolid:
        """The TLSPH body of reference positions x_ref (N, dim) [m], spacing [m], depth [m] (2-D)."""
        return TLSPHSolid(x_ref, spacing, material, h=self.h_factor * spacing, kernel=self.kernel, stress=self.stress,
                          plane=self.plane, hourglass=self.hourglass, depth=depth)  # fmt: skip

    def make_solver(self, model, boundary: Boundary, **options):
        """The equilibrium solver named by ``solver`` for ``model`` under ``boundary``."""
        return SOLVERS[self.solver](model, boundary, **options)


@dataclass(frozen=True)
class GrayScheme:
    """Gray–Monaghan ULSPH options [Gray2001]: kernel, h/dx, artificial viscosity, artificial stress, XSPH."""

    kernel: str = "wendland_c2"
    h_factor: float = 1.3
    alpha: float = 1.0  # PySPH's oscillating plate uses α = β = 1
    beta: float = 1.0
    artificial_stress: float = 0.3  # ε of Monaghan (2000), Gray (2001)
    xsph: float = 0.5

    def build(self, x, spacing: float, material: TapeMaterial, fixed=None) -> GraySolid:
        """The ULSPH body at positions x (N, dim) [m], spacing [m]; ``fixed`` (N,) bool marks clamps."""
        return GraySolid(x, spacing, material, h=self.h_factor * spacing, kernel=self.kernel, alpha=self.alpha,
                         beta=self.beta, artificial_stress=self.artificial_stress, xsph=self.xsph,
                         fixed=fixed)  # fmt: skip


SCHEMES = {"solid": SolidScheme, "gray": GrayScheme}


def make_scheme(name: str, **options):
    """The scheme ``name`` ("solid", "gray") with ``options``; unknown options raise naming the key."""
    try:
        cls = SCHEMES[name]
    except KeyError:
        raise ModelInputError(f"scheme = {name!r}: expected one of {sorted(SCHEMES)}") from None
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(options) - known)
    if unknown:
        raise ModelInputError(f"scheme {name!r} has no option(s) {unknown}; known: {sorted(known)}")
    return cls(**options)
