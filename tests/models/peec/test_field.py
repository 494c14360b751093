"""Field histories (docs/design.md §1)."""

import numpy as np
import pytest

from rebcosim.models.common import ModelInputError
from rebcosim.models.peec import FieldHistory


def test_seed_cycle_shape():
    f = FieldHistory.seed_cycle(peak=5.0, rate=1 / 60, angle=np.deg2rad(18))
    assert f.breakpoints.tolist() == [0.0, 300.0, 600.0]
    assert f.b(300.0) == 5.0 and f.b(700.0) == 0.0
    assert f.rate(100.0) == pytest.approx(1 / 60) and f.rate(400.0) == pytest.approx(-1 / 60)
    assert f.rate(300.0, "left") == pytest.approx(1 / 60) and f.rate(300.0, "right") == pytest.approx(-1 / 60)
    assert f.next_breakpoint(300.0) == 600.0 and f.next_breakpoint(600.0) == np.inf


def test_components_follow_rotation():
    f = FieldHistory.table([0, 1], [0, 2], angle=0.3)
    b_par, b_perp = f.components(1.0, np.array([0.0, 0.3]))
    assert np.allclose(b_par, [2 * np.cos(0.3), 2.0]) and np.allclose(b_perp, [2 * np.sin(0.3), 0.0])


def test_poster_ramp_holds_after_end():
    f = FieldHistory.ramp(2.0, 120.0)
    assert f.b(60.0) == pytest.approx(1.0) and f.b(500.0) == 2.0 and f.rate(500.0) == 0.0


@pytest.mark.parametrize(
    "times, values, match",
    [([0, 0], [0, 1], "increase"), ([0, 1], [0], "same length"), ([0, np.inf], [0, 1], "finite")],
)
def test_bad_tables(times, values, match):
    with pytest.raises(ModelInputError, match=match):
        FieldHistory.table(times, values)
