"""J2 return mapping: yield surface, normality, uniaxial plateau (docs/theory/sph.md §6.5) and consistent tangents."""

import numpy as np
import pytest

from rebcosim.models.common import ModelInputError
from rebcosim.models.sph.core.plasticity import (
    radial_return,
    radial_return_plane_stress,
    return_map_3d,
    return_map_plane_stress,
    tangent_3d,
    tangent_plane_stress,
    von_mises,
)

E, NU, SY = 182e9, 0.319, 800e6  # seed tape (docs/design.md §1)
MU = E / (2 * (1 + NU))
LAM = E * NU / ((1 + NU) * (1 - 2 * NU))


def _sym(rng, scale):
    a = rng.normal(size=(3, 3)) * scale
    return 0.5 * (a + a.T)


def test_3d_return_lands_on_the_yield_surface_with_normal_flow():
    rng = np.random.default_rng(1)
    eps = np.stack([_sym(rng, 0.01) for _ in range(50)])
    eps_p0 = np.stack([_sym(rng, 0.002) for _ in range(50)])
    sig, eps_p, dep = radial_return(eps, eps_p0, E, NU, SY)
    plastic = dep > 0
    assert plastic.sum() > 40  # strains of 1 % are well beyond ε_y = 0.44 %
    assert np.allclose(von_mises(sig[plastic]), SY, rtol=1e-12)  # exact for radial return
    deps = eps_p - eps_p0
    s = sig - np.trace(sig, axis1=1, axis2=2)[:, None, None] * np.eye(3) / 3
    for a in np.flatnonzero(plastic):
        cosang = np.sum(deps[a] * s[a]) / np.linalg.norm(deps[a]) / np.linalg.norm(s[a])
        assert cosang == pytest.approx(1.0, abs=1e-12)  # associated flow: Δε_p ∥ s
        assert np.trace(deps[a]) == pytest.approx(0.0, abs=1e-15)  # isochoric
        # plastic work σ:Δε_p = σ_y Δε̄_p
        assert np.sum(sig[a] * deps[a]) == pytest.approx(SY * dep[a], rel=1e-10)


def test_uniaxial_plateau_3d_path():
    # Uniaxial stress path: σ11 = E ε11 up to ε_y = σ_y/E, then σ11 = σ_y (docs/theory/sph.md §6.5)
    eps_p = np.zeros((3, 3))
    sig = np.empty((3, 3))
    new = np.empty((3, 3))
    for e11 in np.linspace(0, 0.01, 41)[1:]:
        # lateral strains chosen so that σ22 = σ33 = 0: fixed-point on ε22 = ε33
        lat = -NU * e11
        for _ in range(200):
            eps = np.diag([e11, lat, lat])
            return_map_3d(eps, eps_p, LAM, MU, SY, sig, new)
            c = np.empty((6, 6))
            tangent_3d(eps, eps_p, LAM, MU, SY, c)
            # Newton on σ22(lat) = 0 using the tangent's dσ22/dε22 + dσ22/dε33
            lat -= sig[1, 1] / (c[1, 1] + c[1, 2])
            if abs(sig[1, 1]) < 1e-6:
                break
        expected = min(E * e11, SY)
        assert sig[0, 0] == pytest.approx(expected, rel=1e-8)
        eps_p = new.copy()


def test_3d_tangent_matches_finite_differences():
    rng = np.random.default_rng(5)
    eps = _sym(rng, 0.008)
    eps_p = _sym(rng, 0.001)
    c = np.empty((6, 6))
    tangent_3d(eps, eps_p, LAM, MU, SY, c)
    vi, vj = (0, 1, 2, 1, 0, 0), (0, 1, 2, 2, 2, 1)
    sig, tmp = np.empty((3, 3)), np.empty((3, 3))
    step = 1e-9
    for q in range(6):
        d = np.zeros((3, 3))
        if q < 3:
            d[vi[q], vj[q]] = step
        else:  # engineering shear γ = 2ε
            d[vi[q], vj[q]] = d[vj[q], vi[q]] = step / 2
        return_map_3d(eps + d, eps_p, LAM, MU, SY, sig, tmp)
        sp = np.array([sig[i, j] for i, j in zip(vi, vj, strict=True)])
        return_map_3d(eps - d, eps_p, LAM, MU, SY, sig, tmp)
        sm = np.array([sig[i, j] for i, j in zip(vi, vj, strict=True)])
        # central differences on a smooth map: error ~ step² · σ''' ≪ 1e-6 relative
        assert np.allclose(c[:, q], (sp - sm) / (2 * step), rtol=1e-5, atol=1e-6 * E)


def test_plane_stress_return_on_surface_and_uniaxial_plateau():
    rng = np.random.default_rng(2)
    eps = rng.normal(size=(60, 3)) * 0.01
    sig, eps_p, dep, dgam = radial_return_plane_stress(eps, np.zeros_like(eps), E, NU, SY)
    plastic = dep > 0
    seq = np.sqrt(sig[:, 0] ** 2 + sig[:, 1] ** 2 - sig[:, 0] * sig[:, 1] + 3 * sig[:, 2] ** 2)
    assert plastic.sum() > 50
    assert np.allclose(seq[plastic], SY, rtol=1e-12)
    # plastic work σ:Δε_p = σ_y Δε̄_p (engineering γ12 pairs with σ12)
    assert np.allclose(np.sum(sig * eps_p, axis=1)[plastic], SY * dep[plastic], rtol=1e-10)
    # uniaxial strain path with σ22 = 0 solved by Newton on ε22: plateau σ11 = σ_y (docs/theory/sph.md §6.5)
    ep = np.zeros(3)
    s, new = np.empty(3), np.empty(3)
    ratios = []
    for e11 in np.linspace(0, 0.01, 21)[1:]:
        e22 = -NU * e11
        for _ in range(100):
            _, dg, _ = return_map_plane_stress(np.array([e11, e22, 0.0]), ep, E, NU, SY, s, new)
            c = np.empty((3, 3))
            tangent_plane_stress(s, dg, E, NU, c)
            e22 -= s[1] / c[1, 1]
            if abs(s[1]) < 1e-5:
                break
        assert s[0] == pytest.approx(min(E * e11, SY), rel=1e-8)
        ratios.append(-e22 / e11)
        ep = new.copy()
    # docs/theory/sph.md §6.5: secant lateral ratio −ε22/ε11 = 0.42 at ε = 1 % (incremental ν → ½ after yield)
    assert ratios[-1] == pytest.approx(0.42, abs=0.005)


def test_plane_stress_tangent_matches_finite_differences():
    eps = np.array([0.006, -0.002, 0.004])
    ep0 = np.array([0.0005, 0.0, -0.0003])
    s, tmp = np.empty(3), np.empty(3)
    _, dg, _ = return_map_plane_stress(eps, ep0, E, NU, SY, s, tmp)
    assert dg > 0
    c = np.empty((3, 3))
    tangent_plane_stress(s, dg, E, NU, c)
    step = 1e-9
    for q in range(3):
        d = np.zeros(3)
        d[q] = step
        sp, sm = np.empty(3), np.empty(3)
        return_map_plane_stress(eps + d, ep0, E, NU, SY, sp, tmp)
        return_map_plane_stress(eps - d, ep0, E, NU, SY, sm, tmp)
        assert np.allclose(c[:, q], (sp - sm) / (2 * step), rtol=1e-5, atol=1e-6 * E)
    # Δγ = 0 gives the elastic plane-stress matrix E/(1−ν²)[[1, ν, 0], [ν, 1, 0], [0, 0, (1−ν)/2]]
    tangent_plane_stress(s, 0.0, E, NU, c)
    ce = E / (1 - NU**2) * np.array([[1, NU, 0], [NU, 1, 0], [0, 0, (1 - NU) / 2]])
    assert np.allclose(c, ce, rtol=1e-13)


def test_bad_material_is_rejected():
    with pytest.raises(ModelInputError, match="poisson_ratio"):
        radial_return(np.zeros((1, 3, 3)), np.zeros((1, 3, 3)), E, 0.5, SY)
    with pytest.raises(ModelInputError, match="yield_stress"):
        radial_return_plane_stress(np.zeros((1, 3)), np.zeros((1, 3)), E, NU, -1.0)
