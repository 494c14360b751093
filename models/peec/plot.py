"""Pictures of the screening currents: current distribution on the tape and the magnetisation loop.

matplotlib only, with explicit Figure objects (no pyplot state), so it runs under the Agg backend in tests and
reports. A snapshot is a dict ``{"t": s, "loop_currents": (N,) A, "kc_bar": (nb,) A/m}`` as returned by
:meth:`.model.PeecModel.snapshot`.

>>> sorted(_cell_field_names())
['K_over_Kc', 'Kx', 'Ky']
"""

from __future__ import annotations

import numpy as np

from .loops import LoopSystem


def _cell_field_names():
    return ("Kx", "Ky", "K_over_Kc")


def cell_sheet_current(system: LoopSystem, loop_currents, kc_bar=None) -> dict[str, np.ndarray]:
    """Sheet current at the cell centres: mean of the cell's two x-bars (K_x) and two y-bars (K_y) [A/m], and
    |K|/Kc with Kc averaged the same way (if ``kc_bar`` is given).

    system : LoopSystem; loop_currents : (N,) [A]; kc_bar : (nb,) [A/m] or None
    """
    grid, bars = system.grid, system.bars
    ib = system.incidence @ np.asarray(loop_currents, float)
    k_bar = ib / bars.width
    nw, nl = grid.nw, grid.nl
    kx_edges = k_bar[: bars.n_x].reshape(nl, nw + 1)
    ky_edges = k_bar[bars.n_x :].reshape(nl + 1, nw)
    kx = 0.5 * (kx_edges[:, 1:] + kx_edges[:, :-1])
    ky = 0.5 * (ky_edges[1:, :] + ky_edges[:-1, :])
    out = {"Kx": kx.ravel(), "Ky": ky.ravel()}
    if kc_bar is not None:
        kc = np.asarray(kc_bar, float)
        kcx = kc[: bars.n_x].reshape(nl, nw + 1)
        kcy = kc[bars.n_x :].reshape(nl + 1, nw)
        kc_cell = 0.25 * (kcx[:, 1:] + kcx[:, :-1] + kcy[1:, :] + kcy[:-1, :])
        out["K_over_Kc"] = np.hypot(kx, ky).ravel() / kc_cell.ravel()
    return out


def plot_current_distribution(system: LoopSystem, snapshots, fig=None, levels: int = 12):
    """One panel per snapshot: |K|/Kc as colour on the tape (x along the length, y across the width, mm) and
    stream-function contours (lines of current). Returns the matplotlib Figure.

    system : LoopSystem; snapshots : list of snapshot dicts (module docstring); fig : Figure or None
    levels : number of stream-function contour levels
    """
    from matplotlib.figure import Figure

    snapshots = list(snapshots)
    if not snapshots:
        raise ValueError("plot_current_distribution needs at least one snapshot")
    grid = system.grid
    fig = fig or Figure(figsize=(8.0, 1.6 * len(snapshots) + 0.6), layout="constrained")
    axes = fig.subplots(len(snapshots), 1, squeeze=False)[:, 0]
    xe, ye = grid.x_edges() * 1e3, grid.y_edges() * 1e3
    xc, yc = 0.5 * (xe[1:] + xe[:-1]), 0.5 * (ye[1:] + ye[:-1])
    mesh = None
    for ax, snap in zip(axes, snapshots, strict=True):
        fields = cell_sheet_current(system, snap["loop_currents"], snap.get("kc_bar"))
        ratio = fields.get("K_over_Kc", np.hypot(fields["Kx"], fields["Ky"]))
        mesh = ax.pcolormesh(
            xe,
            ye,
            ratio.reshape(grid.nl, grid.nw).T,
            cmap="viridis",
            vmin=0.0,
            vmax=max(1.0, float(ratio.max())) if "K_over_Kc" in fields else None,
        )
        stream = np.asarray(snap["loop_currents"], float).reshape(grid.nl, grid.nw).T
        if np.ptp(stream) > 0:
            ax.contour(xc, yc, stream, levels=levels, colors="white", linewidths=0.6)
        ax.set_aspect("equal")
        ax.set_ylabel("y [mm]")
        ax.set_title(f"t = {snap['t']:.1f} s", fontsize=9)
    axes[-1].set_xlabel("x [mm]")
    fig.colorbar(mesh, ax=list(axes), label="|K|/Kc" if "kc_bar" in snapshots[0] else "|K| [A/m]", shrink=0.8)
    return fig


def plot_magnetisation_loop(field, moment, fig=None, component_label: str = "m⊥"):
    """Magnetisation loop m(B): applied field [T] against moment [A·m²]. Returns the Figure.

    field : (m,) applied field B [T]; moment : (m,) moment component [A·m²]; fig : Figure or None
    """
    from matplotlib.figure import Figure

    field, moment = np.asarray(field, float), np.asarray(moment, float)
    if field.shape != moment.shape or field.ndim != 1:
        raise ValueError(f"field and moment need the same 1-D shape, got {field.shape} and {moment.shape}")
    fig = fig or Figure(figsize=(5.0, 4.0), layout="constrained")
    ax = fig.subplots()
    ax.plot(field, moment, lw=1.2)
    ax.axhline(0.0, color="0.6", lw=0.6)
    ax.set_xlabel("B [T]")
    ax.set_ylabel(f"{component_label} [A·m²]")
    ax.grid(alpha=0.3)
    return fig
