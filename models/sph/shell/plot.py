"""Cross-sections of the tape shell with force arrows (matplotlib); its ParaView snapshots: :mod:`.snapshots`.

:func:`plot_cross_sections`: the cross-section y–z at chosen x, drawn as the particles' thickness segments
(x ± t/2 d), coloured by the surface von Mises stress, with the particle force arrows.
"""

from __future__ import annotations

import numpy as np


def plot_cross_sections(model, x_positions, forces=None, ax=None, arrow_scale=None):
    """Cross-sections of the deformed tape at the lattice columns nearest to ``x_positions`` [m].

    forces : (n, 3) particle forces [N] to draw as arrows (default: the model's current applied load).
    Returns the matplotlib Axes.
    """
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(7, 3.5))
    nx, ny = model.shape
    x, d = model.positions, model.directors
    f = model._f if forces is None else np.asarray(forces, dtype=float)
    vm = model.von_mises()
    half = 0.5 * model.geometry.thickness
    hx = model.spacing[0]
    fmax = float(np.abs(f[:, 1:]).max()) or 1.0
    scale = arrow_scale if arrow_scale is not None else 0.25 * model.geometry.width / fmax
    for xq in np.atleast_1d(x_positions):
        i = int(np.clip(round(xq / hx - 0.5), 0, nx - 1))
        p = np.arange(i * ny, (i + 1) * ny)
        (line,) = ax.plot(x[p, 1] * 1e3, x[p, 2] * 1e3, "-", label=f"x = {model.X[p[0], 0] * 1e3:.2f} mm")
        for q in p:
            bot, top = x[q] - half * d[q], x[q] + half * d[q]
            ax.plot([bot[1] * 1e3, top[1] * 1e3], [bot[2] * 1e3, top[2] * 1e3], color=line.get_color(), lw=2)
        ax.quiver(
            x[p, 1] * 1e3, x[p, 2] * 1e3, f[p, 1] * scale * 1e3, f[p, 2] * scale * 1e3,
            angles="xy", scale_units="xy", scale=1.0, color=line.get_color(), width=0.003,
        )  # fmt: skip
        ax.scatter(x[p, 1] * 1e3, x[p, 2] * 1e3, c=vm[p, -1] / 1e6, s=12, cmap="viridis", zorder=3)
    ax.set_xlabel("y [mm]")
    ax.set_ylabel("z [mm]")
    ax.set_aspect("equal")
    ax.legend(fontsize="small")
    return ax
