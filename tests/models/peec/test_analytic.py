"""The analytic references as code reproduce the values docs/theory/peec.md §5 quotes, and agree with each other."""

import numpy as np
import pytest
from scipy import integrate, optimize

from rebcosim.models.common.materials import MU0
from rebcosim.models.peec import analytic


def test_t10_bean_loss_values():
    kc = 2.8e4  # A/m (4 mm × 1 µm, Jc = 2.8e10 A/m²)
    for bm, ref in ((0.010, 3.664e-4), (0.020, 2.772e-3), (0.050, 1.545e-2)):
        assert analytic.bean_strip_loss(bm, kc, 2e-3) == pytest.approx(ref, rel=1e-3)  # T10, 4 digits quoted


def test_t11_norris_values():
    for f, ref in ((0.4, 2.291e-5), (0.6, 1.279e-4), (0.8, 4.823e-4)):
        assert analytic.norris_strip_loss(f * 112.0, 112.0) == pytest.approx(ref, rel=1e-3)  # T11


def test_t13_disk_values():
    kc, r = 2e5, 2e-3
    assert analytic.disk_moment(MU0 * kc / 2, kc, r) == pytest.approx(1.44995e-3, rel=1e-5)  # h = 1 (T13)
    assert analytic.disk_moment(MU0 * kc * 50, kc, r) == pytest.approx(np.pi * kc * r**3 / 3, rel=1e-3)  # saturation


def test_bean_profile_integrates_to_moment():
    kc, a = 2e5, 2e-3
    b = 0.7 * analytic.penetration_field(kc)
    front = analytic.bean_flux_front(b, kc, a)
    moment, _ = integrate.quad(lambda x: 2 * x * analytic.bean_strip_current(x, b, kc, a), 0, a, points=[front])
    # m' = ∫ x K dx over the width (both halves) = Kc a² tanh h [BI1993]
    assert moment == pytest.approx(analytic.bean_strip_moment(b, kc, a), rel=1e-7)


def test_descending_branch_crosses_zero_after_ln3_bd():
    kc, a = 2e5, 2e-3
    b_max = 8 * analytic.penetration_field(kc)
    drop = optimize.brentq(lambda db: analytic.bean_strip_descending(b_max - db, b_max, kc, a), 1e-6, b_max)
    # saturated start: ΔB = ln 3 · B_d up to tanh(8)-level corrections (docs/theory/peec.md §5)
    assert drop == pytest.approx(analytic.bean_reversal_drop(kc), rel=1e-5)


def test_powerlaw_profile_integrates_to_moment():
    kc, a, rate, ec, n = 2e5, 2e-3, 5.15e-3, 1e-4, 25.0
    moment, _ = integrate.quad(lambda x: 2 * x * analytic.powerlaw_strip_current(x, rate, kc, ec, n), 0, a)
    assert moment == pytest.approx(analytic.powerlaw_strip_moment(a, rate, kc, ec, n), rel=1e-9)
    assert analytic.powerlaw_strip_current(np.array([0.4e-3]), rate, kc, ec, n)[0] / kc == pytest.approx(
        0.8562, abs=1e-4
    )
