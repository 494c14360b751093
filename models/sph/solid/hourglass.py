"""Ganzenmüller hourglass (zero-energy mode) control for TLSPH [Ganzenmueller2015].

For the pair (a, b) with reference separation X_ba = X_b − X_a and current x_ba = x_b − x_a, the
deformation gradients predict ½(F_a + F_b) X_ba; the error γ_ab = ½(F_a + F_b) X_ba − x_ba, projected on
the current pair direction x̂_ba, is δ_ab = γ_ab · x̂_ba. The penalty force on a is

    f_a^hg = −α_hg E Σ_b V_a V_b W_ab δ_ab / |X_ba|² x̂_ba,

antisymmetric in (a, b) (momentum is conserved) and zero for every deformation that F describes exactly
(rigid motions, linear fields), so it leaves the patch test untouched. The pair potential whose gradient it
is (holding F fixed) is ½ k_ab δ_ab², k_ab = α_hg E V_a V_b W_ab / |X_ba|²; :func:`hourglass_pair` returns a
quarter of it per ordered pair, so summing over all ordered pairs gives the energy once.

References
----------
[Ganzenmueller2015] G. C. Ganzenmüller, "An hourglass control algorithm for Lagrangian Smooth Particle
Hydrodynamics", CMAME 286 (2015) 87–106; arXiv:1410.7221. LAMMPS MACHDYN ``pair_smd_tlsph.cpp``.
"""

from __future__ import annotations

from numba import njit


@njit(cache=True, inline="always")
def hourglass_pair(hgrad, a, b, xr0, xr1, xr2, du0, du1, du2, k):
    """Hourglass force on a from b and the pair's energy share: returns (f0, f1, f2 [N], energy [J]).

    hgrad : (N, 3, 3) displacement gradients H = F − I [-]; a, b : the pair (γ = ½(H_a + H_b) X_ba − (u_b − u_a)
    equals ½(F_a + F_b) X_ba − x_ba without the cancellation of forming F first)
    xr0..xr2 : reference separation X_b − X_a [m]; du0..du2 : u_b − u_a [m]
    k : α_hg E V_a V_b W_ab / |X_ba|² [N/m] (times the out-of-plane depth in 2-D)

    With g = γ·x_ba, δ = g/r and the force −k δ x̂ = −k g x_ba / r², so no square root is needed.
    """
    xc0 = xr0 + du0
    xc1 = xr1 + du1
    xc2 = xr2 + du2
    r2 = xc0 * xc0 + xc1 * xc1 + xc2 * xc2
    if r2 == 0.0:
        return 0.0, 0.0, 0.0, 0.0
    g0 = 0.5 * ((hgrad[a, 0, 0] + hgrad[b, 0, 0]) * xr0 + (hgrad[a, 0, 1] + hgrad[b, 0, 1]) * xr1
                + (hgrad[a, 0, 2] + hgrad[b, 0, 2]) * xr2) - du0  # fmt: skip
    g1 = 0.5 * ((hgrad[a, 1, 0] + hgrad[b, 1, 0]) * xr0 + (hgrad[a, 1, 1] + hgrad[b, 1, 1]) * xr1
                + (hgrad[a, 1, 2] + hgrad[b, 1, 2]) * xr2) - du1  # fmt: skip
    g2 = 0.5 * ((hgrad[a, 2, 0] + hgrad[b, 2, 0]) * xr0 + (hgrad[a, 2, 1] + hgrad[b, 2, 1]) * xr1
                + (hgrad[a, 2, 2] + hgrad[b, 2, 2]) * xr2) - du2  # fmt: skip
    g = g0 * xc0 + g1 * xc1 + g2 * xc2
    kg = k * g / r2
    return -kg * xc0, -kg * xc1, -kg * xc2, 0.25 * kg * g
