"""Convergence measures (master/convergence.py), with values checked by hand."""

import numpy as np
import pytest

from rebcosim.master.config import ConvergenceConfig
from rebcosim.master.convergence import AbsoluteMeasure, RelativeMeasure, WRMSMeasure, make_measure
from rebcosim.master.errors import ConfigError

R, Y = np.array([3e-6, 4e-6]), np.array([1.0, -2.0])  # ‖r‖ = 5e-6, ‖y‖ = √5


def test_absolute():
    assert AbsoluteMeasure(1e-5).norm(R, Y) == pytest.approx(5e-6, rel=1e-14)
    assert AbsoluteMeasure(1e-5).converged(R, Y) and not AbsoluteMeasure(4e-6).converged(R, Y)


def test_relative():
    assert RelativeMeasure(1e-5).norm(R, Y) == pytest.approx(5e-6 / np.sqrt(5), rel=1e-14)
    assert RelativeMeasure(3e-6).converged(R, Y) and not RelativeMeasure(2e-6).converged(R, Y)
    assert RelativeMeasure(1e-3).norm(np.zeros(2), np.zeros(2)) == 0.0


def test_wrms():
    # weights 1e-6 + 1e-6·|y| = (2e-6, 3e-6): sqrt(((3/2)² + (4/3)²)/2) = 1.4191...
    m = WRMSMeasure(abs_tol=1e-6, rel_tol=1e-6)
    assert m.norm(R, Y) == pytest.approx(np.sqrt((1.5**2 + (4 / 3) ** 2) / 2), rel=1e-12)
    assert not m.converged(R, Y) and WRMSMeasure(1e-5, 0.0).converged(R, Y)


def test_make_measure_and_errors():
    assert isinstance(make_measure(ConvergenceConfig(measure="relative", rel_tol=1e-3)), RelativeMeasure)
    with pytest.raises(ConfigError, match="convergence.measure = 'max'"):
        ConvergenceConfig(measure="max")
    with pytest.raises(ConfigError, match="convergence.abs_tol = -1"):
        ConvergenceConfig(abs_tol=-1)
