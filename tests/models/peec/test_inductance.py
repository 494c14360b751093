"""Closed-form partial inductances (docs/theory/peec.md §2, §5 T1)."""

import numpy as np
import pytest
from scipy import integrate

from rebcosim.models.common.materials import MU0
from rebcosim.models.peec.inductance import partial_inductance, rect_pair_integral


def _self_term(a, b):
    """Self term of an a×b rectangle (docs/theory/peec.md §2), an independent closed form [m³]."""
    return (
        (2 / 3) * (a**3 + b**3 - (a * a + b * b) ** 1.5)
        + 2 * a * a * b * np.arcsinh(b / a)
        + 2 * a * b * b * np.arcsinh(a / b)
    )


def test_unit_square_matches_known_value():
    # 4 ln(1+√2) − (4/3)(√2−1) (docs/theory/peec.md §2); rounding only
    expected = 4 * np.log(1 + np.sqrt(2)) - (4 / 3) * (np.sqrt(2) - 1)
    assert rect_pair_integral(0, 1, 0, 1, 0, 1, 0, 1) == pytest.approx(expected, rel=1e-13)


def test_t1_flat_bar_self_inductance():
    l, w = 1e-3, 1e-4
    m = partial_inductance(np.array([[0.0, l, 0.0, w]]))[0, 0]
    # same quantity from the self-term formula: rounding-level agreement (T1: 1e-6 rel, closed form)
    assert m == pytest.approx(MU0 / (4 * np.pi * w * w) * _self_term(l, w), rel=1e-10)
    assert m == pytest.approx(7.0573e-10, abs=0.00005e-10)  # docs/theory/peec.md §5 T1, given to 5 digits
    grover = MU0 * l / (2 * np.pi) * (np.log(2 * l / w) + 0.5 + 0.2235 * w / l)
    assert m == pytest.approx(grover, rel=0.004)  # Grover's formula: 0.3 % off at l/w = 10 (peec.md §2)


def test_separated_pair_matches_quadrature():
    r = (0.0, 1.0, 0.0, 0.5, 1.5, 2.5, 0.3, 1.0)
    f = lambda y2, x2, y1, x1: 1.0 / np.hypot(x1 - x2, y1 - y2)
    ref, err = integrate.nquad(f, [[0.3, 1.0], [1.5, 2.5], [0, 0.5], [0, 1]], opts={"epsabs": 1e-12, "epsrel": 1e-12})
    assert rect_pair_integral(*r) == pytest.approx(ref, rel=1e-9)  # quadrature's own tolerance


def test_overlapping_and_touching_pairs_are_additive():
    # ∫∫ is additive in each rectangle: splitting [0,1]×[0,1] into halves must reproduce the whole, including the
    # self term and a partly overlapping partner (the grid's bars touch and overlap; exact up to rounding)
    whole = rect_pair_integral(0, 1, 0, 1, 0, 1, 0, 1)
    halves = (
        rect_pair_integral(0, 0.5, 0, 1, 0, 0.5, 0, 1)
        + 2 * rect_pair_integral(0, 0.5, 0, 1, 0.5, 1, 0, 1)
        + rect_pair_integral(0.5, 1, 0, 1, 0.5, 1, 0, 1)
    )
    assert halves == pytest.approx(whole, rel=1e-12)
    partner = (0.5, 1.5, 0.25, 0.75)
    split = rect_pair_integral(0, 0.3, 0, 1, *partner) + rect_pair_integral(0.3, 1, 0, 1, *partner)
    assert split == pytest.approx(rect_pair_integral(0, 1, 0, 1, *partner), rel=1e-12)


def test_far_field_rule_agrees_with_closed_form_at_switch():
    bars = np.array([[0.0, 1e-4, 0.0, 1e-4], [3.1e-3, 3.2e-3, 0.0, 1e-4]])
    near = partial_inductance(bars, far=1e9)[0, 1]  # closed form everywhere
    far = partial_inductance(bars, far=20.0)[0, 1]  # Gauss 2×2 for this pair (31 sizes apart)
    # Gauss 2×2 error ~ (h/R)⁴/…: ≤ 1e-6 here; closed-form cancellation ~ (R/h)⁴·1e-16 ≈ 1e-10
    assert far == pytest.approx(near, rel=1e-6)


def test_matrix_is_symmetric_and_positive():
    bars = np.array([[0.0, 1e-3, 0.0, 1e-4], [0.0, 1e-3, 1e-4, 2e-4], [1e-3, 2e-3, 0.0, 1e-4]])
    m = partial_inductance(bars)
    assert np.allclose(m, m.T, rtol=0, atol=0)
    assert np.all(np.linalg.eigvalsh(m) > 0)
    assert np.allclose(partial_inductance(bars[:1], bars), m[:1], rtol=1e-14)


@pytest.mark.parametrize("bad", [np.zeros((2, 3)), np.array([[1.0, 0.0, 0.0, 1.0]]), np.array([[0, 1, 0, np.nan]])])
def test_bad_bars_are_rejected(bad):
    with pytest.raises(ValueError, match="bars_a"):
        partial_inductance(bad)
