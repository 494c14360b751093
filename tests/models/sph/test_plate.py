"""Gray (2001) oscillating plate, TLSPH plane strain, no artificial viscosity (docs/theory/sph.md §6.1)."""

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from rebcosim.models.common import TapeMaterial
from rebcosim.models.sph.analytic import gray_plate_period, gray_plate_velocity
from rebcosim.models.sph.core.boundary import Boundary
from rebcosim.models.sph.solid.tlsph import TLSPHSolid
from rebcosim.models.sph.solvers.dynamic import run_dynamic
from rebcosim.models.sph.solvers.static import FDJacobian

L, H, E, NU, RHO = 0.2, 0.02, 2e6, 0.3975, 1000.0  # Gray 2001 / PySPH oscillating_plate
MAT = TapeMaterial(density=RHO, youngs_modulus=E, shear_modulus=E / (2 * (1 + NU)), yield_stress=np.inf)
T_THEORY = gray_plate_period(L, H, E, NU, RHO)  # 0.2541 s (docs/theory/sph.md §6.1)


def plate(lattice, ny):
    dx = H / ny
    nl = int(round(L / dx))
    x = lattice([nl + 3, ny], dx, origin=[-3 * dx, -H / 2])  # 3 clamped layers ≥ one support (2.6 dx)
    body = TLSPHSolid(x, dx, MAT, plane="strain", stress="svk")
    bc = Boundary(body.n, 2)
    bc.fix(x[:, 0] < 0)
    tip = np.flatnonzero(np.isclose(x[:, 0], x[:, 0].max()))
    return body, bc, x, tip


def discrete_period(body, bc):
    """First period of the linearised TLSPH plate from K φ = ω² M φ (the period the explicit run oscillates at)."""
    free = bc.free_dofs()
    k = -FDJacobian(body)(body.q.copy())[free][:, free].tocsc()
    m = sp.diags(body.dof_mass()[free]).tocsc()
    omega2 = spla.eigs(k, k=1, M=m, sigma=0, which="LM", return_eigenvectors=False)
    return 2 * np.pi / np.sqrt(omega2.real[0])


@pytest.mark.parametrize(("ny", "band"), [(10, 0.10), (20, 0.04)])
def test_plate_period_within_the_note_bands(lattice, ny, band):
    # docs/theory/sph.md §6.1: |T/T_th − 1| < 10 % at H/dx = 10 and < 4 % at H/dx = 20
    body, bc, _, _ = plate(lattice, ny)
    assert abs(discrete_period(body, bc) / T_THEORY - 1) < band


@pytest.mark.slow
def test_plate_oscillates_ten_periods_without_decay_or_energy_drift(lattice):
    # H/dx = 5 keeps 10 periods affordable (6e4 steps); the period is checked against the same resolution's
    # eigenvalue, which the H/dx = 10, 20 test above checks against theory.
    body, bc, x, tip = plate(lattice, 5)
    t_disc = discrete_period(body, bc)
    c0 = np.sqrt(MAT.bulk_modulus / RHO)
    body.v[:, 1] = np.where(x[:, 0] > 0, gray_plate_velocity(x[:, 0], L, 1e-3 * c0), 0.0)  # V_f = 1e-3: linear
    res = run_dynamic(body, bc, 10 * t_disc, cfl=0.5, record_every=5, probe=lambda m: {"tip": m.u[tip, 1].mean()})
    tip_y, t = res.probes["tip"], res.t
    s = np.sign(tip_y)
    cross = np.flatnonzero(s[1:] * s[:-1] < 0)
    tc = t[cross] - tip_y[cross] * (t[cross + 1] - t[cross]) / (tip_y[cross + 1] - tip_y[cross])
    period = 2 * np.mean(np.diff(tc))
    assert period == pytest.approx(t_disc, rel=0.01)  # the explicit run oscillates at the discrete eigenperiod
    peaks = [np.abs(tip_y[(t > a) & (t < b)]).max() for a, b in zip(tc[:-1], tc[1:], strict=True)]
    assert len(peaks) >= 18
    assert peaks[-1] / peaks[0] > 0.95  # docs/theory/sph.md §6.1: amplitude decay < 5 % over 10 periods, no AV
    total = res.total
    assert (total.max() - total.min()) / total[0] < 0.01  # energy drift < 1 % (symplectic Verlet)
