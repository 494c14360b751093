"""Holds: the value set before doStep(tₙ, H) (master/holds.py), checked by hand."""

import numpy as np
import pytest

from rebcosim.master.holds import Extrapolation, Interpolation, ZeroOrderHold, make_hold

CUR, PREV = np.array([2.0, -1.0]), np.array([1.0, -2.0])  # uₙ, uₙ₋₁: slope 1 per Hₙ₋₁ = 0.5 s


def _value(hold, latest, fresh, H=0.25, H_prev=0.5, previous=PREV):
    out = np.empty(2)
    hold.value(latest, fresh, CUR, previous, H, H_prev, out)
    return out


def test_zoh_and_interpolation_set_the_latest_value():
    latest = np.array([5.0, 6.0])
    assert _value(ZeroOrderHold(), latest, False).tolist() == [5.0, 6.0]
    assert _value(Interpolation(interpolating=True), latest, True).tolist() == [5.0, 6.0]
    assert Interpolation().unit_mode == "interpolate" and ZeroOrderHold().unit_mode == "zoh"


def test_extrapolation_to_the_end_for_ramping_units():
    # uₙ + (uₙ − uₙ₋₁)·H/Hₙ₋₁ = 2 + 1·0.25/0.5 = 2.5
    assert _value(Extrapolation(interpolating=True), CUR, False).tolist() == pytest.approx([2.5, -0.5], abs=1e-15)


def test_extrapolation_to_the_midpoint_for_zoh_units():
    # the mean of the extrapolated ramp over the step: uₙ + (uₙ − uₙ₋₁)·(H/2)/Hₙ₋₁ = 2.25
    assert _value(Extrapolation(interpolating=False), CUR, False).tolist() == pytest.approx([2.25, -0.75], abs=1e-15)


def test_extrapolation_passes_fresh_values_and_starts_with_zoh():
    fresh = np.array([7.0, 8.0])
    assert _value(Extrapolation(interpolating=True), fresh, True).tolist() == [7.0, 8.0]
    assert _value(Extrapolation(interpolating=True), CUR, False, previous=None, H_prev=None).tolist() == [2.0, -1.0]


def test_make_hold():
    assert isinstance(make_hold("extrapolate", True), Extrapolation)
    with pytest.raises(KeyError):
        make_hold("cubic", False)
