"""Current-distribution and magnetisation-loop plots (Agg backend; pictures are checked through their data)."""

import numpy as np
import pytest
from peec_helpers import tape_grid

from rebcosim.models.peec import ConstantCriticalCurrent, FieldHistory, PeecConfig, PeecModel
from rebcosim.models.peec.plot import cell_sheet_current, plot_current_distribution, plot_magnetisation_loop


@pytest.fixture(scope="module")
def ramped():
    field = FieldHistory.table([0.0, 20.0], [0.0, 0.3], angle=np.pi / 2)
    model = PeecModel(tape_grid(6, 12), PeecConfig(field=field, critical_current=ConstantCriticalCurrent(2e5)))
    snaps, b, m = [], [], []
    for _ in range(4):
        model.step(model.t, 5.0, None)
        snaps.append(model.snapshot())
        b.append(field.b(model.t))
        m.append(model.magnetisation()[2])
    return model, snaps, np.array(b), np.array(m)


def test_cell_sheet_current_is_the_bar_average(ramped):
    model, snaps, _, _ = ramped
    fields = cell_sheet_current(model.system, snaps[-1]["loop_currents"], snaps[-1]["kc_bar"])
    # saturated strip (0.3 T ≈ 3.8 B_d): |K|/Kc ≈ 0.9 near the long edges, below 1.05 everywhere (n = 25)
    assert fields["K_over_Kc"].max() < 1.05 and fields["K_over_Kc"].max() > 0.8
    grid = model.grid
    kx = fields["Kx"].reshape(grid.nl, grid.nw)
    assert np.all(kx[grid.nl // 2, grid.nw // 2 :] > 0) and np.all(kx[grid.nl // 2, : grid.nw // 2] < 0)  # K_x odd


def test_plots_draw_one_panel_per_snapshot(ramped, tmp_path):
    model, snaps, b, m = ramped
    fig = plot_current_distribution(model.system, snaps[::2])
    assert len(fig.axes) == 3  # two panels and a colour bar
    fig.savefig(tmp_path / "currents.png")
    loop = plot_magnetisation_loop(b, m)
    assert np.array_equal(loop.axes[0].lines[0].get_xdata(), b)
    loop.savefig(tmp_path / "loop.png")
    assert (tmp_path / "currents.png").stat().st_size > 0
    with pytest.raises(ValueError, match="same 1-D shape"):
        plot_magnetisation_loop(b, m[:-1])
