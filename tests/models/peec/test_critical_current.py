"""Kc(B∥, B⊥) laws (docs/theory/peec.md §4)."""

import numpy as np
import pytest

from rebcosim.models.common import ModelInputError
from rebcosim.models.peec.critical_current import ConstantCriticalCurrent, KimCriticalCurrent, evaluate


def test_42k_preset_reproduces_note_values():
    kc = KimCriticalCurrent.preset("4.2K")
    # docs/theory/peec.md §4: Ic per 4 mm tape at B∥c (B⊥ = B) 882, 659, 485, 337 A at 2, 5, 10, 20 T (rounded to 1 A)
    ic = kc(np.zeros(4), np.array([2.0, 5.0, 10.0, 20.0])) * 4e-3
    assert np.allclose(ic, [882, 659, 485, 337], atol=0.6)
    # 5 T at 18°: Kc = 2.22e5 A/m (docs/theory/peec.md §4, 3 digits)
    a = np.deg2rad(18)
    assert kc(5 * np.cos(a), 5 * np.sin(a)) == pytest.approx(2.22e5, rel=3e-3)


def test_77k_preset_gives_bean_ic():
    kc = KimCriticalCurrent.preset("77K")
    assert kc(0.0, 0.0) * 4e-3 == pytest.approx(120.0, rel=1e-12)  # Ic = Kc0·w = 120 A (docs/theory/peec.md §4)


def test_kim_is_even_and_decreasing():
    kc = KimCriticalCurrent()
    b = np.linspace(0, 10, 11)
    assert np.all(np.diff(kc(0 * b, b)) < 0)
    assert np.array_equal(kc(-b, b), kc(b, -b))
    assert kc(1.0, 0.0) > kc(0.0, 1.0)  # parallel field weighs k = 0.25 only


def test_unknown_preset_and_bad_parameters():
    with pytest.raises(ModelInputError, match="preset"):
        KimCriticalCurrent.preset("20K")
    with pytest.raises(ModelInputError, match="kc0"):
        KimCriticalCurrent(kc0=-1.0)
    with pytest.raises(ModelInputError, match="kc"):
        ConstantCriticalCurrent(0.0)


def test_evaluate_accepts_plain_callables_and_checks_them():
    b = np.zeros(3)
    assert np.array_equal(evaluate(lambda bp, bn: 5.0, b, b), np.full(3, 5.0))  # scalar broadcast
    with pytest.raises(ModelInputError, match="finite Kc > 0"):
        evaluate(lambda bp, bn: -np.ones_like(bp), b, b)
    with pytest.raises(ModelInputError, match="shape"):
        evaluate(lambda bp, bn: np.ones(2), b, b)
    with pytest.raises(ModelInputError, match="failed"):
        evaluate(lambda bp, bn: 1 / 0, b, b)
