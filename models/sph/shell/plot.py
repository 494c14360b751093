"""Pictures of the tape shell: VTK XML snapshots (+ .pvd series, ParaView) and cross-sections with force arrows.

- :func:`write_vtu_series`: the deformed mid-surface extruded to the thickness along the directors (bottom
  x − t/2 d, top x + t/2 d), one hexahedron per lattice quad; point data: displacement [m], von Mises [Pa] and
  equivalent plastic strain [-] of the surface point (ξ = ∓1) on that side.
- :func:`plot_cross_sections`: the cross-section y–z at chosen x, drawn as the particles' thickness segments
  (x ± t/2 d), coloured by the surface von Mises stress, with the particle force arrows.
"""

from __future__ import annotations

import pathlib
from xml.sax.saxutils import quoteattr

import numpy as np


def _hexahedra(nx: int, ny: int) -> np.ndarray:
    """(nquads, 8) VTK hexahedron connectivity over a bottom and a top copy of an nx × ny lattice (p = i·ny + j)."""
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), indexing="ij")
    p00 = (i * ny + j).ravel()
    quad = np.column_stack([p00, p00 + ny, p00 + ny + 1, p00 + 1])
    return np.hstack([quad, quad + nx * ny])


def write_vtu_series(model, directory: pathlib.Path, t: float, series: list) -> pathlib.Path:
    """Write ``shell_NNNNN.vtu`` for ``model`` (a :class:`.model.ShellModel`) at time t [s] and rewrite
    ``shell.pvd``; ``series`` is the model's list of (t, file name), appended to. Returns the .vtu path."""
    import meshio

    directory.mkdir(parents=True, exist_ok=True)
    nx, ny = model.shape
    x, d = model.positions, model.directors
    half = 0.5 * model.geometry.thickness
    points = np.vstack([x - half * d, x + half * d])
    x_ref = np.column_stack([model.X, np.zeros(len(model.X))])
    disp = np.vstack([x - x_ref, x - x_ref])
    vm = model.von_mises()
    ep = model.plastic_strain()
    mesh = meshio.Mesh(
        points,
        [("hexahedron", _hexahedra(nx, ny))],
        point_data={
            "displacement": disp,
            "von_mises": np.concatenate([vm[:, 0], vm[:, -1]]),
            "plastic_strain": np.concatenate([ep[:, 0], ep[:, -1]]),
        },
    )
    name = f"shell_{len(series):05d}.vtu"
    path = directory / name
    mesh.write(path)
    series.append((t, name))
    entries = "\n".join(f'    <DataSet timestep="{ti!r}" group="" part="0" file={quoteattr(fn)}/>' for ti, fn in series)
    (directory / "shell.pvd").write_text(
        '<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n  <Collection>\n'
        f"{entries}\n  </Collection>\n</VTKFile>\n"
    )
    return path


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
