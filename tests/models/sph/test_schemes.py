"""Schemes honour every option they take (docs/contributing.md §5: a 3-D run gives 3-D gradients)."""

import numpy as np
import pytest

from rebcosim.models.common import ModelInputError, TapeMaterial
from rebcosim.models.sph.core.boundary import Boundary
from rebcosim.models.sph.solid.schemes import make_scheme
from rebcosim.models.sph.solvers.relax import RelaxSolver
from rebcosim.models.sph.solvers.static import StaticSolver

MAT = TapeMaterial(density=1000.0, youngs_modulus=1e9, shear_modulus=1e9 / 2.6, yield_stress=np.inf)


@pytest.mark.parametrize("dim", [2, 3])
def test_solid_scheme_options_reach_the_model(lattice, dim):
    x = lattice([5] * dim, 0.1)
    s = make_scheme("solid", kernel="quintic", h_factor=1.1, stress="linear", plane="strain", hourglass=0.3)
    body = s.build(x, 0.1, MAT, depth=0.01)
    assert body.kernel.name == "quintic" and body.h == pytest.approx(0.11) and body.stress_model == "linear"
    assert body.alpha_hg == 0.3 and body.dim == dim
    a = np.random.default_rng(1).normal(size=(dim, dim)) * 1e-3
    body.evaluate(x @ a.T)
    assert np.allclose(body.grad_u[:, :dim, :dim], a, atol=1e-14)  # dim-D gradients, exact for linear u
    assert np.all(body.grad_u[:, dim:, :] == 0.0) and np.all(body.grad_u[:, :, dim:] == 0.0)
    bc = Boundary(body.n, dim)
    assert isinstance(s.make_solver(body, bc), StaticSolver)
    assert isinstance(make_scheme("solid", solver="relax").make_solver(body, bc), RelaxSolver)


def test_gray_scheme_options_reach_the_model(lattice):
    x = lattice([4, 4], 0.1)
    g = make_scheme("gray", alpha=0.5, beta=0.0, artificial_stress=0.0, xsph=0.0).build(x, 0.1, MAT)
    assert (g.alpha, g.beta, g.eps_as, g.eps_xsph) == (0.5, 0.0, 0.0, 0.0)


def test_unknown_scheme_or_option():
    with pytest.raises(ModelInputError, match="scheme"):
        make_scheme("ale")
    with pytest.raises(ModelInputError, match="viscosity"):
        make_scheme("solid", viscosity=1.0)
    with pytest.raises(ModelInputError, match="solver"):
        make_scheme("solid", solver="newmark")
