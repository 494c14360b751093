"""Helpers of the PEEC tests: the tape grid and a perpendicular-field strip at constant Kc (docs/theory/peec.md §5)."""

import numpy as np

from rebcosim.models.common import CouplingGrid
from rebcosim.models.peec import ConstantCriticalCurrent, PeecConfig, PeecModel
from rebcosim.models.peec.analytic import penetration_field

KC = 2e5  # A/m (docs/theory/peec.md §5, T4–T9)
RATE = 5.15e-3  # T/s, B⊥ rate of the seed case (docs/theory/peec.md §5)
A = 2e-3  # half-width [m]
B_D = penetration_field(KC)


def tape_grid(nw=10, nl=45):
    return CouplingGrid(nw=nw, nl=nl, length=45e-3, width=4e-3)


def mid_moment(model) -> float:
    """Moment per unit length at mid-length, diamagnetic sign taken out [A·m]: −Σ_i I_i hy over the middle column."""
    grid = model.grid
    mid = np.arange(grid.nw) + (grid.nl // 2) * grid.nw
    return -float(model.current[mid].sum() * grid.hy)


def strip_model(field, nw=10, nl=45, **kw):
    kw.setdefault("critical_current", ConstantCriticalCurrent(KC))
    kw.setdefault("self_field", False)
    return PeecModel(tape_grid(nw, nl), PeecConfig(field=field, **kw))


def run_to(model, t_end, macro=None, record=None):
    """Advance ``model`` to t_end in macro-steps (default one call); record(model) after each, returned as list."""
    out = []
    macro = macro or (t_end - model.t)
    theta = np.zeros(model.grid.n_cells)
    while model.t < t_end - 1e-9:
        model.step(model.t, min(macro, t_end - model.t), theta)
        if record is not None:
            out.append(record(model))
    return out
