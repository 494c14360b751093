"""Shared runs of the PEEC tests; the helpers live in peec_helpers.py (importable: this folder is put on sys.path)."""

import pathlib
import sys

import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from peec_helpers import B_D, RATE, mid_moment, run_to, strip_model  # noqa: E402

from rebcosim.models.peec import FieldHistory  # noqa: E402


@pytest.fixture(scope="session")
def saturated_strip():
    """10×45 tape, α = 90°, ramp at RATE to 6 B_d; returns (model at the top, m' at 0.5 B_d)."""
    t_half = 0.5 * B_D / RATE
    t_top = 6.0 * B_D / RATE
    field = FieldHistory.table([0.0, t_top], [0.0, 6.0 * B_D], angle=np.pi / 2)
    model = strip_model(field)
    run_to(model, t_half)
    m_half = mid_moment(model)
    run_to(model, t_top)
    return model, m_half
