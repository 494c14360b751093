"""static, relax and dynamic (slow ramp) agree on the same elastic problem; the relaxation loop's strategies are
interchangeable; LU reuse; rollback on failure."""

import numpy as np
import pytest

from rebcosim.models.common import ConvergenceError, ModelInputError, TapeMaterial
from rebcosim.models.sph.core.boundary import Boundary
from rebcosim.models.sph.solid.tlsph import TLSPHSolid
from rebcosim.models.sph.solvers.dynamic import run_dynamic
from rebcosim.models.sph.solvers.problem import ContinuumProblem
from rebcosim.models.sph.solvers.relax import (
    GershgorinMasses,
    Residual,
    StepBack,
    StepBackAfterDrift,
    kinetic_damping,
    relax,
)
from rebcosim.models.sph.solvers.static import StaticSolver

E, NU = 1e9, 0.3
MAT = TapeMaterial(density=1000.0, youngs_modulus=E, shear_modulus=E / (2 * (1 + NU)), yield_stress=np.inf)


def _stubby_cantilever(lattice, stress="svk"):
    """L/H = 4, H/dx = 4, plane stress, uniform tip load: a tiny problem all three solvers can afford."""
    dx = 0.25
    x = lattice([16 + 3, 4], dx, origin=[-3 * dx, -0.5])
    body = TLSPHSolid(x, dx, MAT, plane="stress", stress=stress)
    bc = Boundary(body.n, 2)
    bc.fix(x[:, 0] < 0)
    tip = np.flatnonzero(np.isclose(x[:, 0], x[:, 0].max()))
    bc.add_force(tip, -1e3 / tip.size, components=[1])  # δ/L ≈ 1e-5: linear regime
    return body, bc, tip


def test_static_and_relax_agree(lattice):
    a, bc, tip = _stubby_cantilever(lattice)
    StaticSolver(a, bc, rtol=1e-10).solve()
    b, _, _ = _stubby_cantilever(lattice)
    res = relax(b, bc, rtol=1e-7, ke_tol=1e-8)
    assert res.converged and res.peaks > 0
    # DR stops at ‖R‖ ≤ 1e-7 ‖F‖; the displacement error is that times the condition of K, ≲ 1e-4 here
    assert np.allclose(b.u, a.u, rtol=0, atol=1e-4 * np.abs(a.u).max())


def test_relax_strategies_are_interchangeable(lattice):
    """The one kinetic-damping loop with the shell's strategies (Gershgorin masses with Δt = 1, the step back in
    place of the drift or the continuum's full drift and step back, the residual criterion) on the continuum problem
    reaches the Newton equilibrium: ‖R‖ ≤ 1e-7 ‖F‖, so the displacements agree to that times cond(K) (measured
    3e-7 of the largest)."""
    a, bc, tip = _stubby_cantilever(lattice)
    StaticSolver(a, bc, rtol=1e-10).solve()
    for restart in (StepBack(), StepBackAfterDrift()):
        b, _, _ = _stubby_cantilever(lattice)
        problem = ContinuumProblem(b, bc)
        q = problem.start_state()
        out = kinetic_damping(problem, q, GershgorinMasses(), restart, Residual(1e-7), 100_000)
        assert out.converged and out.peaks > 0 and out.residual <= 1e-7 * out.reference
        u = q.reshape(b.n, 2)
        assert np.allclose(u, a.u, rtol=0, atol=1e-5 * np.abs(a.u).max())


@pytest.mark.slow
@pytest.mark.ci
def test_dynamic_slow_ramp_reaches_the_static_solution(lattice):
    a, bc, tip = _stubby_cantilever(lattice)
    StaticSolver(a, bc).solve()
    b, _, _ = _stubby_cantilever(lattice)
    # first period from the static tip stiffness and the beam's modal mass (≈ 0.24 m_total, Rayleigh)
    k_tip = 1e3 / abs(a.u[tip, 1].mean())
    period = 2 * np.pi * np.sqrt(0.24 * b.mass.sum() / k_tip)
    t_ramp = 20 * period  # docs/theory/sph.md §5.2: ramp ≥ 10–20 T₁ for a quasi-static explicit run
    ramp = lambda t: 0.5 * (1 - np.cos(np.pi * min(t / t_ramp, 1.0)))  # smooth start and end: no shock
    res = run_dynamic(b, bc, t_ramp, cfl=0.5, ramp=ramp, record_every=50)
    assert res.kinetic[-1] <= 0.05 * res.elastic[-1]  # the Abaqus quasi-static criterion (docs/theory/sph.md §5.2)
    # residual vibration after a C¹ ramp of 20 T₁ is far below 1 % of the static deflection
    assert np.allclose(b.u[tip, 1].mean(), a.u[tip, 1].mean(), rtol=0.01)
    del ramp


def test_lu_is_reused_across_load_steps_and_plastic_state_commits_only_on_success(lattice):
    mat = TapeMaterial(density=1000.0, youngs_modulus=E, shear_modulus=E / (2 * (1 + NU)), yield_stress=2e5)
    dx = 0.25
    x = lattice([16 + 3, 4], dx, origin=[-3 * dx, -0.5])
    body = TLSPHSolid(x, dx, mat, plane="stress")
    bc = Boundary(body.n, 2)
    bc.fix(x[:, 0] < 0)
    tip = np.flatnonzero(np.isclose(x[:, 0], x[:, 0].max()))
    bc.add_force(tip, -1.0 / tip.size, components=[1])
    solver = StaticSolver(body, bc)
    r1 = solver.solve(0.5)
    r2 = solver.solve(1.0)
    assert r1.factorisations == 1 and r2.factorisations == 0  # linear elastic: the first LU serves both
    assert np.array_equal(body.eps_p, np.zeros_like(body.eps_p))
    before = body.get_state()
    with pytest.raises(ConvergenceError):
        # 8× the collapse load M_p/L = σ_y H²/4/L = 1.25e4 N: no equilibrium exists
        StaticSolver(body, bc, max_iter=8).solve(1e5)
    assert np.array_equal(body.u, before["u"]) and np.array_equal(body.eps_p, before["eps_p"])


def test_analytic_and_finite_difference_tangents_reach_the_same_equilibrium(lattice):
    # both Newton variants stop at ‖R‖ ≤ 1e-10 ‖F‖; the displacements then agree to that times cond(K) ≲ 1e4
    a, bc, tip = _stubby_cantilever(lattice)
    bc.force *= 200.0  # δ/L ≈ 2 %: geometrically nonlinear (SVK), several Newton iterations
    sa = StaticSolver(a, bc, rtol=1e-10, tangent="analytic")
    ra = sa.solve()
    b, _, _ = _stubby_cantilever(lattice)
    sf = StaticSolver(b, bc, rtol=1e-10, tangent="fd")
    rf = sf.solve()
    assert sa.tangent == "analytic" and sf.tangent == "fd"
    assert StaticSolver(a, bc).tangent == "analytic"  # "auto" picks the model's tangent
    assert np.allclose(a.u, b.u, rtol=0, atol=1e-6 * np.abs(a.u).max())
    assert ra.converged and rf.converged and ra.iterations <= rf.iterations


@pytest.mark.parametrize("linear_solver,preconditioner,tangent", [
    ("bicgstab", "jacobi", "analytic"),  # matrix-free products
    ("cg", "jacobi", "analytic"),
    ("bicgstab", "two_level", "analytic"),  # assembled tangent + coarse space
    ("bicgstab", "jacobi", "fd"),  # assembled finite-difference tangent
])  # fmt: skip
def test_krylov_solvers_agree_with_the_direct_factorisation_in_3d(lattice, linear_solver, preconditioner, tangent):
    # a clamped 3-D block under an end shear load; the Krylov solves are inexact Newton steps to the same
    # tolerance (‖R‖ ≤ 1e-9 ‖F‖), so the solutions agree to ~1e-9 cond(K) ≲ 1e-6 of the deflection
    def block():
        dx = 0.25
        x = lattice([10, 4, 4], dx, origin=[-3 * dx, 0, 0])
        body = TLSPHSolid(x, dx, MAT, stress="svk")
        bc = Boundary(body.n, 3)
        bc.fix(x[:, 0] < 0)
        tip = np.flatnonzero(np.isclose(x[:, 0], x[:, 0].max()))
        bc.add_force(tip, -1e3 / tip.size, components=[2])
        return body, bc

    a, bc = block()
    StaticSolver(a, bc, rtol=1e-9).solve()
    b, bc = block()
    solver = StaticSolver(b, bc, rtol=1e-9, linear_solver=linear_solver, preconditioner=preconditioner,
                          aggregate_size=2, tangent=tangent)  # fmt: skip
    res = solver.solve()
    assert res.converged and solver.krylov_iterations and max(solver.krylov_iterations) < 1000
    assert np.allclose(b.u, a.u, rtol=0, atol=1e-6 * np.abs(a.u).max())


def test_bad_solver_options(lattice):
    a, bc, _ = _stubby_cantilever(lattice)
    with pytest.raises(ModelInputError, match="tangent"):
        StaticSolver(a, bc, tangent="secant")
    with pytest.raises(ModelInputError, match="linear_solver"):
        StaticSolver(a, bc, linear_solver="gmres")
    with pytest.raises(ModelInputError, match="preconditioner"):
        StaticSolver(a, bc, linear_solver="direct", preconditioner="two_level")
    with pytest.raises(ModelInputError, match="aggregate_size"):
        StaticSolver(a, bc, linear_solver="cg", preconditioner="two_level", aggregate_size=0)
    with pytest.raises(ModelInputError, match="krylov_max_iter"):
        StaticSolver(a, bc, linear_solver="cg", krylov_max_iter=0)
    with pytest.raises(ConvergenceError, match="bicgstab did not reach"):
        StaticSolver(a, bc, linear_solver="bicgstab", krylov_max_iter=1, rtol=1e-12).solve()
    assert np.array_equal(a.u, np.zeros_like(a.u))  # the failed solve left the model as it was
