"""Figures of a coupled REBCO-tape run (PEEC unit ↔ shell unit) for ``rebcosim report`` (master/report.py), which
finds this module under the entry-point group ``rebcosim.report_figures``.

Works on the dict of ``rebcosim.master.recorder.read_results``; the EM unit is the one with outputs
``I``, ``Fx``, ``torque``, ``B``; the mechanics unit the one with ``theta``, ``ux``, ``strain_energy``.
Figures (each returned as ``(title, file name, caption)``):

- ``theta_x.png`` — θ(t) (mean over the width) at several x along the free span, with the field angle α;
- ``torque_magnetisation.png`` — total torque and the moment components against the applied field B;
- ``energy_balance.png`` — work of the Lorentz forces on the tape against strain energy + plastic dissipation;
- ``current_distribution.png`` — |K| and the current stream lines at chosen times (models/peec/plot.py);
- ``cross_sections.png`` — the deformed mid-span cross-section with the Lorentz-force arrows at chosen times.

- ``von_mises_surfaces.png`` — σ_vM on the top and bottom surfaces at the peak field and at the end, from the
  shell's VTK snapshots (``output.snapshots``), with the plastic region (ε̄_p > 0) hatched and the clips drawn.

The cross-section is drawn from the cell-centroid displacements the shell unit outputs (10 points across the
width at CI resolution), not the particle field; the ParaView series (``snapshot_dir``) holds the latter and is
read back with :func:`read_series` and :func:`read_surface_map`.

Two runs of the same scenario (e.g. plastic and elastic: ``--set units.sph.parameters.plasticity=false``) are
set side by side by :func:`compare_figures` (``rebcosim report DIR --compare OTHER``, the seed's Fig. 9).

A setting the scenario leaves out is the FMU's own default (:func:`_default`), the grid the kinds' default
(:data:`.kinds.DEFAULT_GRID`).

>>> _default("peec", "width")
0.004
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from types import SimpleNamespace
from xml.etree import ElementTree

import numpy as np

from ..models.common.grid import CouplingGrid, parse_grid
from ..models.peec.loops import build_bars
from ..models.peec.plot import plot_current_distribution
from .kinds import DEFAULT_GRID


def _default(kind: str, name: str):
    """The default of parameter ``name`` of the ``kind`` FMU (its declaration in fmus/<kind>_fmu.py)."""
    from .build import slave_class

    return next(p.default for p in slave_class(kind).PARAMETERS if p.name == name)


def _find_unit(outputs: dict, names: tuple[str, ...]) -> str | None:
    units = {key.split(".", 1)[0] for key in outputs}
    for unit in sorted(units):
        if all(f"{unit}.{name}" in outputs for name in names):
            return unit
    return None


def tape_units(results: dict) -> tuple[str, str] | None:
    """(EM unit, mechanics unit) of a coupled tape run, or None when the run is not one."""
    em = _find_unit(results["outputs"], ("I", "Fx", "Fy", "Fz", "torque", "B"))
    mech = _find_unit(results["outputs"], ("theta", "ux", "uy", "uz", "strain_energy", "plastic_dissipation"))
    if em is None or mech is None:
        return None
    return em, mech


def _grid(results: dict, unit: str, n_cells: int) -> CouplingGrid:
    spec = results["scenario"].get("units", {}).get(unit, {})
    params = spec.get("parameters", {}) or {}
    nw, nl = parse_grid(spec.get("grid") or DEFAULT_GRID)
    if nw * nl != n_cells:
        raise ValueError(f"unit {unit}: grid {nw}x{nl} does not match the {n_cells} recorded cells")
    length = float(params.get("length", _default("peec", "length")))
    width = float(params.get("width", _default("peec", "width")))
    return CouplingGrid(nw=nw, nl=nl, length=length, width=width)


def _times(time: np.ndarray, count: int = 4) -> list[int]:
    """Row indices of ``count`` times spread over the run (the last row included)."""
    if len(time) <= count:
        return list(range(len(time)))
    return sorted({int(round(v)) for v in np.linspace(len(time) / count, len(time) - 1, count)})


def _figure(width: float, height: float):
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), layout="constrained")


def energy_balance(results: dict) -> dict[str, np.ndarray] | None:
    """Work of the loads on the shell vs its stored + dissipated energy [J], and the relative mismatch [-].

    W (``external_work``: the forces' work, incl. the kmag spring) = U (``strain_energy``) + D
    (``plastic_dissipation``) + kinetic energy for an exact static solution; the mismatch is (W − U − D − T)/max|W|.
    """
    units = tape_units(results)
    if units is None:
        return None
    out = results["outputs"]
    mech = units[1]
    if f"{mech}.external_work" not in out:
        return None
    work = out[f"{mech}.external_work"]
    stored = out[f"{mech}.strain_energy"] + out[f"{mech}.plastic_dissipation"]
    stored = stored + out.get(f"{mech}.kinetic_energy", 0.0)
    scale = float(np.max(np.abs(work))) or 1.0
    return {"work": work, "stored": stored, "mismatch": (work - stored) / scale}


def figures(results: dict, out_dir: Path) -> list[tuple[str, str, str]]:
    """The tape figures for ``results`` into ``out_dir``; [] when the run is not a coupled tape run."""
    units = tape_units(results)
    if units is None:
        return []
    em, mech = units
    out, time, made = results["outputs"], results["time"], []
    theta = out[f"{mech}.theta"]
    grid = _grid(results, em, theta.shape[1])
    nw, nl = grid.nw, grid.nl
    params = results["scenario"]["units"][em].get("parameters", {}) or {}
    alpha = float(params.get("field_angle", _default("peec", "field_angle")))
    xc = grid.centroids()[:, 0].reshape(nl, nw)[:, 0]
    columns = np.mean(theta.reshape(len(time), nl, nw), axis=2)

    fig = _figure(7.5, 4.0)
    ax = fig.subplots()
    for x in (12.5e-3, 16e-3, 19e-3, 0.5 * grid.length):
        j = int(np.argmin(np.abs(xc - x)))
        ax.plot(time, np.rad2deg(columns[:, j]), label=f"x = {xc[j] * 1e3:.1f} mm")
    ax.axhline(np.rad2deg(alpha), color="0.5", ls="--", lw=0.8, label="field angle α")
    ax2 = ax.twinx()
    ax2.plot(time, out[f"{em}.B"], color="0.7", lw=0.8)
    ax2.set_ylabel("B [T]", color="0.5")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("θ [deg] (mean over the width)")
    ax.set_title("rotation of the cross-section at several x (grey: applied field B, right axis)", fontsize=10)
    ax.legend(fontsize="small")
    ax.grid(alpha=0.3)
    made.append(
        (
            "Rotation θ(t) along the span",
            _name(fig, out_dir, "theta_x.png"),
            "θ of the cross-section (mean over the width) at four x along the free span; look for θ → α at mid-span "
            "on the ramp-up, less rotation toward the clips, and the twist left at the end.",
        )
    )

    fig = _figure(10.0, 4.0)
    a, b = fig.subplots(1, 2)
    field = out[f"{em}.B"]
    a.plot(field, out[f"{em}.torque"], lw=1.0)
    a.axhline(0.0, color="0.6", lw=0.6)
    a.set_xlabel("B [T]")
    a.set_ylabel("torque about x [N·m]")
    for axis in "yz":
        key = f"{em}.m{axis}"
        if key in out:
            b.plot(field, out[key], label=f"m{axis}")
    b.set_xlabel("B [T]")
    b.set_ylabel("moment [A·m²]")
    a.set_title("Lorentz torque on the tape vs applied field", fontsize=10)
    b.set_title("magnetic moment of the screening currents vs applied field", fontsize=10)
    b.legend(fontsize="small")
    for axx in (a, b):
        axx.grid(alpha=0.3)
    made.append(
        (
            "Torque and magnetisation vs field",
            _name(fig, out_dir, "torque_magnetisation.png"),
            "the hysteresis loops over the field cycle; look for the positive torque on the ramp-up (it turns the "
            "tape toward the field) and its reversal soon after the field starts to fall.",
        )
    )

    balance = energy_balance(results)
    if balance is not None:
        fig = _figure(10.0, 3.8)
        a, b = fig.subplots(1, 2)
        a.plot(time, balance["work"], label="work of the loads W")
        a.plot(time, balance["stored"], "--", label="strain energy + plastic dissipation")
        a.set_ylabel("[J]")
        a.legend(fontsize="small")
        b.plot(time, 100 * balance["mismatch"])
        b.set_ylabel("(W − U − D) / max|W| [%]")
        for axx in (a, b):
            axx.set_xlabel("t [s]")
            axx.grid(alpha=0.3)
        worst = float(np.max(np.abs(balance["mismatch"])))
        made.append(
            (
                "Energy balance of the tape",
                _name(fig, out_dir, "energy_balance.png"),
                f"work of the Lorentz forces vs strain energy + plastic dissipation; the curves should lie on top of "
                f"each other (worst mismatch {worst:.2%} of max |W|: the energy error of the coupled solution).",
            )
        )

    rows = _times(time)
    bars = build_bars(grid)
    system = SimpleNamespace(grid=grid, bars=bars, incidence=bars.incidence(grid.n_cells))
    snaps = [{"t": float(time[r]), "loop_currents": out[f"{em}.I"][r]} for r in rows]
    fig = plot_current_distribution(system, snaps)
    made.append(
        (
            "Current distribution",
            _name(fig, out_dir, "current_distribution.png"),
            "sheet-current magnitude and current stream lines at four times; look for the screening currents at "
            "the edges, their penetration toward the middle and the reversed currents on the downramp.",
        )
    )

    centroids = grid.centroids()
    j = nl // 2
    cells = np.arange(j * nw, (j + 1) * nw)
    fig = _figure(7.5, 4.0)
    ax = fig.subplots()
    fmax = max(float(np.max(np.hypot(out[f"{em}.Fy"][:, cells], out[f"{em}.Fz"][:, cells]))), 1e-30)
    scale = 0.3 * grid.width / grid.nw / fmax
    for r in rows:
        y = centroids[cells, 1] + out[f"{mech}.uy"][r, cells]
        z = out[f"{mech}.uz"][r, cells]
        (line,) = ax.plot(y * 1e3, z * 1e3, "o-", ms=3, label=f"t = {time[r]:.0f} s")
        ax.quiver(
            y * 1e3, z * 1e3, out[f"{em}.Fy"][r, cells] * scale * 1e3, out[f"{em}.Fz"][r, cells] * scale * 1e3,
            angles="xy", scale_units="xy", scale=1.0, color=line.get_color(), width=0.003,
        )  # fmt: skip
    ax.set_aspect("equal")
    ax.set_xlabel("y [mm]")
    ax.set_ylabel("z [mm]")
    ax.legend(fontsize="small")
    ax.set_title(f"cross-section at x = {centroids[cells[0], 0] * 1e3:.1f} mm (cell centroids, force arrows)")
    made.append(
        (
            "Mid-span cross-sections",
            _name(fig, out_dir, "cross_sections.png"),
            "the deformed mid-span cross-section (cell centroids) with the Lorentz-force arrows at four times; look "
            "for the twist toward the field angle and the opposite out-of-plane forces on the two edges.",
        )
    )
    made.append(von_mises_figure(results, out_dir, em, mech))
    return made


def _name(fig, out_dir: Path, name: str) -> str:
    fig.savefig(Path(out_dir) / name, dpi=110)
    return name


# ------------------------------------------------------------------------------------------ shell snapshots

#: distance from a clip end within which the stress "near the clips" is taken [m] (a few shell spacings at 250 µm)
NEAR_CLIP = 2e-3


@dataclasses.dataclass(frozen=True)
class SurfaceMap:
    """One shell snapshot on its reference lattice: nx columns along the length, ny rows across the width.

    t : float — time [s]; x : (nx,) reference x of the columns [m]; y : (ny,) reference y of the rows [m]
    von_mises_top, von_mises_bottom : (nx, ny) σ_vM at the surface points ξ = +1 / −1 [Pa]
    plastic_top, plastic_bottom : (nx, ny) equivalent plastic strain there [-]
    top, bottom : (nx, ny, 3) deformed positions of the two surfaces [m]
    """

    t: float
    x: np.ndarray
    y: np.ndarray
    von_mises_top: np.ndarray
    von_mises_bottom: np.ndarray
    plastic_top: np.ndarray
    plastic_bottom: np.ndarray
    top: np.ndarray
    bottom: np.ndarray

    def near_clips(self, clip_length: float, length: float, within: float = NEAR_CLIP) -> np.ndarray:
        """(nx,) bool: the free columns whose x lies within ``within`` [m] of a clip end."""
        x = self.x
        return ((x > clip_length) & (x < clip_length + within)) | (
            (x < length - clip_length) & (x > length - clip_length - within)
        )


def read_series(pvd) -> list[tuple[float, Path]]:
    """The (time [s], .vtu path) entries of a ParaView ``.pvd`` collection, in time order.

    Raises ValueError naming the file when it is not a VTK collection.
    """
    pvd = Path(pvd)
    try:
        root = ElementTree.parse(pvd).getroot()
    except ElementTree.ParseError as exc:
        raise ValueError(f"{pvd}: not a ParaView .pvd collection ({exc})") from None
    if root.tag != "VTKFile" or root.get("type") != "Collection":
        raise ValueError(f"{pvd}: not a ParaView .pvd collection (root <{root.tag} type={root.get('type')!r}>)")
    entries = [(float(d.get("timestep")), pvd.parent / d.get("file")) for d in root.iter("DataSet")]
    return sorted(entries, key=lambda entry: entry[0])


def read_surface_map(vtu, t: float = float("nan")) -> SurfaceMap:
    """Read a shell snapshot (:func:`rebcosim.models.sph.shell.snapshots.write_snapshot`) back onto its lattice.

    The file holds the bottom surface (n points, particle p = i·ny + j) followed by the top one, with the
    mid-surface displacement on both; the reference mid-surface is (bottom + top)/2 − displacement, from which
    the lattice shape is recovered. Raises ValueError naming the file when it is not such a snapshot.
    """
    import meshio

    mesh = meshio.read(vtu)
    data = mesh.point_data
    missing = [k for k in ("displacement", "von_mises", "plastic_strain") if k not in data]
    points = np.asarray(mesh.points, dtype=float)
    if missing or len(points) % 2:
        raise ValueError(f"{vtu}: not a shell snapshot (point data {sorted(data)}, {len(points)} points)")
    n = len(points) // 2
    bottom, top = points[:n], points[n:]
    ref = 0.5 * (bottom + top) - np.asarray(data["displacement"], dtype=float)[:n]
    offsets = np.abs(ref[:, 0] - ref[0, 0])
    step = offsets[offsets > 1e-12].min() if np.any(offsets > 1e-12) else np.inf
    ny = int(np.sum(offsets < 0.5 * step))
    nx = n // ny
    if nx * ny != n or not np.allclose(ref[:, 0].reshape(nx, ny), ref[::ny, 0][:, None], atol=1e-3 * step):
        raise ValueError(f"{vtu}: the {n} surface points do not form a lattice of columns along x")

    def grid(values):
        return np.asarray(values, dtype=float).reshape(2, nx, ny, *np.shape(values)[1:])

    vm, ep = grid(data["von_mises"]), grid(data["plastic_strain"])
    return SurfaceMap(
        t=float(t),
        x=ref[::ny, 0].copy(),
        y=ref[:ny, 1].copy(),
        von_mises_top=vm[1],
        von_mises_bottom=vm[0],
        plastic_top=ep[1],
        plastic_bottom=ep[0],
        top=top.reshape(nx, ny, 3),
        bottom=bottom.reshape(nx, ny, 3),
    )


def shell_series(results: dict, unit: str) -> list[tuple[float, Path]]:
    """The shell snapshots of ``unit`` in a report's ``results`` ([] when the run wrote none).

    Looks in ``results["snapshot_dirs"][unit]`` (set by master/report.py) or the unit's ``snapshot_dir`` parameter.
    """
    folder = (results.get("snapshot_dirs") or {}).get(unit)
    if folder is None:
        params = results["scenario"].get("units", {}).get(unit, {}).get("parameters", {}) or {}
        folder = params.get("snapshot_dir") or None
    if not folder:
        return []
    pvds = sorted(Path(folder).glob("*.pvd"))
    return read_series(pvds[0]) if pvds else []


def _tape_facts(results: dict, mech: str) -> SimpleNamespace:
    """Length, clip length, yield stress of the mechanics unit (its parameters, else the FMU's defaults)."""
    params = results["scenario"].get("units", {}).get(mech, {}).get("parameters", {}) or {}
    return SimpleNamespace(
        length=float(params.get("length", _default("sph", "length"))),
        clip=float(params.get("clip_length", _default("sph", "clip_length"))),
        yield_stress=float(params.get("yield_stress", _default("sph", "yield_stress"))),
    )


def _field_at(results: dict, em: str, t: float) -> float:
    return float(np.interp(t, results["time"], results["outputs"][f"{em}.B"]))


def chosen_snapshots(results: dict, em: str, series: list) -> list[tuple[float, Path]]:
    """The snapshots nearest to the peak of the applied field and the last one (one entry if they coincide)."""
    if not series:
        return []
    t_peak = float(results["time"][int(np.argmax(results["outputs"][f"{em}.B"]))])
    times = np.array([t for t, _ in series])
    picks = sorted({int(np.argmin(np.abs(times - t_peak))), len(series) - 1})
    return [series[i] for i in picks]


def plot_surface(ax, surface: np.ndarray, plastic: np.ndarray, smap: SurfaceMap, facts, norm):
    """σ_vM [MPa] of one surface on the reference plane (x, y in mm), ε̄_p > 0 hatched, the clips shaded."""
    x, y = smap.x * 1e3, smap.y * 1e3
    mesh = ax.pcolormesh(x, y, surface.T / 1e6, shading="nearest", cmap="viridis", norm=norm)
    if np.any(plastic > 0):
        ax.contourf(x, y, (plastic > 0).T.astype(float), levels=[0.5, 1.5], colors="none", hatches=["////"])
        ax.contour(x, y, (plastic > 0).T.astype(float), levels=[0.5], colors="r", linewidths=0.8)
    for x0, x1 in ((0.0, facts.clip), (facts.length - facts.clip, facts.length)):
        ax.axvspan(x0 * 1e3, x1 * 1e3, facecolor="0.85", edgecolor="0.4", hatch="xx", lw=0.0, zorder=2)
    for xc in (facts.clip, facts.length - facts.clip):
        ax.axvline(xc * 1e3, color="k", lw=1.0, zorder=3)
    margin = min(facts.clip, 2e-3)  # the free span and a strip of each clip: the clips themselves do not deform
    ax.set_xlim((facts.clip - margin) * 1e3, (facts.length - facts.clip + margin) * 1e3)
    ax.set_xlabel("x along the length [mm]")
    ax.set_ylabel("y [mm]")
    return mesh


def _surface_legend(fig):
    from matplotlib.patches import Patch

    handles = [
        Patch(facecolor="none", edgecolor="r", hatch="////", label="plastic (ε̄_p > 0)"),
        Patch(facecolor="0.85", edgecolor="0.4", hatch="xx", label="clip (fixed)"),
    ]
    fig.legend(handles=handles, fontsize="small", loc="outside upper center", ncols=2)


def von_mises_figure(results: dict, out_dir: Path, em: str, mech: str) -> tuple[str, str | None, str]:
    """The seed's Fig. 8: σ_vM on the top and bottom surfaces at the peak field and at the end (snapshots)."""
    from matplotlib.colors import Normalize

    title = "von Mises stress on the top and bottom surfaces"
    series = shell_series(results, mech)
    if not series:
        return (
            title,
            None,
            "**not drawn: the run wrote no shell snapshots.** Run the scenario with `output.snapshots` set (e.g. "
            '`--set output.snapshots="12 s"`) to get the surface stress maps and the ParaView series.',
        )
    facts = _tape_facts(results, mech)
    picks = chosen_snapshots(results, em, series)
    norm = Normalize(0.0, facts.yield_stress / 1e6)
    fig = _figure(11.0, 1.9 * 2 * len(picks) + 0.6)
    axes = fig.subplots(2 * len(picks), 1, squeeze=False)[:, 0]
    mesh = None
    for row, (t, path) in enumerate(picks):
        smap = read_surface_map(path, t)
        for k, (name, vm, ep) in enumerate(
            (
                ("top (ξ = +1)", smap.von_mises_top, smap.plastic_top),
                ("bottom (ξ = −1)", smap.von_mises_bottom, smap.plastic_bottom),
            )
        ):
            ax = axes[2 * row + k]
            mesh = plot_surface(ax, vm, ep, smap, facts, norm)
            ax.set_title(f"{name} surface, t = {t:.0f} s, B = {_field_at(results, em, t):.2f} T", fontsize=9)
    _surface_legend(fig)
    fig.colorbar(mesh, ax=list(axes), label="σ_vM [MPa] (top of the scale: yield)", shrink=0.8)
    name = _name(fig, out_dir, "von_mises_surfaces.png")
    caption = (
        "σ_vM on the two surfaces of the tape over its reference plane (x along the length, y across the width) "
        "at the peak field and at the end; red hatching: plastic strain ε̄_p > 0, grey: the clips. Look for yield "
        "starting next to the clips and for the residual stress left at the end."
    )
    return title, name, caption


# ------------------------------------------------------------------------------------------ two runs side by side


def _columns_near(grid: CouplingGrid, facts) -> dict[str, int]:
    """Lattice column index j of the coupling grid at mid-span and just inside the first clip end."""
    xc = grid.centroids()[:, 0].reshape(grid.nl, grid.nw)[:, 0]
    free = (xc > facts.clip) & (xc < facts.length - facts.clip)
    near = int(np.flatnonzero(free)[0]) if np.any(free) else 0
    return {"mid-span": int(np.argmin(np.abs(xc - 0.5 * facts.length))), "next to the clip": near}


def near_clip_stress(results: dict, mech: str, grid: CouplingGrid) -> tuple[np.ndarray, np.ndarray, str] | None:
    """(t [s], max σ_vM [Pa] within :data:`NEAR_CLIP` of the clip ends, source) for a run, or None.

    From the per-cell output ``von_mises`` when it was recorded (every recorded step), else from the shell
    snapshots (their times only).
    """
    facts = _tape_facts(results, mech)
    key = f"{mech}.von_mises"
    if key in results["outputs"] and np.ndim(results["outputs"][key]) == 2:
        xc = grid.centroids()[:, 0]
        near = ((xc > facts.clip) & (xc < facts.clip + NEAR_CLIP)) | (
            (xc < facts.length - facts.clip) & (xc > facts.length - facts.clip - NEAR_CLIP)
        )
        return results["time"], np.max(results["outputs"][key][:, near], axis=1), "cells"
    series = shell_series(results, mech)
    if not series:
        return None
    values = []
    for t, path in series:
        smap = read_surface_map(path, t)
        cols = smap.near_clips(facts.clip, facts.length)
        values.append(max(smap.von_mises_top[cols].max(), smap.von_mises_bottom[cols].max()) if np.any(cols) else 0.0)
    return np.array([t for t, _ in series]), np.array(values), "snapshots"


def _common_snapshots(series_a, series_b) -> list[tuple[float, Path, Path]]:
    times_b = {round(t, 9): path for t, path in series_b}
    return [(t, pa, times_b[round(t, 9)]) for t, pa in series_a if round(t, 9) in times_b]


def chord_offset(points) -> tuple[np.ndarray, np.ndarray]:
    """A cross-section's bending with its rigid rotation removed: (position along the chord from the first to the
    last point, centred [m]; offset normal to the chord, positive to its left [m]) of points (n, 2) in y–z [m].

    >>> s, off = chord_offset(np.array([[-1.0, -1.0], [0.0, 0.5], [1.0, 1.0]]))
    >>> print(np.round(s / np.sqrt(2), 12).tolist(), np.round(off * np.sqrt(2), 12).tolist())
    [-1.0, 0.25, 1.0] [0.0, 0.5, 0.0]
    """
    points = np.asarray(points, dtype=float)
    rel = points - points[0]
    chord = rel[-1]
    length = float(np.hypot(*chord)) or 1.0
    e = chord / length
    return rel @ e - 0.5 * length, e[0] * rel[:, 1] - e[1] * rel[:, 0]


def _mid_span_sections(a, b, mechs, grid, facts, common):
    """Per run, [(t, (n, 2) y–z points [m])] of the mid-span cross-section at chosen times, and what they are."""
    time = a["time"]
    em = tape_units(a)[0]
    t_peak, t_end = float(time[int(np.argmax(a["outputs"][f"{em}.B"]))]), float(time[-1])
    targets = [0.5 * t_peak, t_peak, 0.5 * (t_peak + t_end), t_end]  # ramp-up, peak field, downramp, end
    if len(common) >= 2:  # the shell particles of the snapshots
        times = np.array([t for t, *_ in common])
        picks = [common[i] for i in sorted({int(np.argmin(np.abs(times - t))) for t in targets})]
        out = [[], []]
        for t, *paths in picks:
            for side in (0, 1):
                smap = read_surface_map(paths[side], t)
                i = int(np.argmin(np.abs(smap.x - 0.5 * facts.length)))
                out[side].append((t, 0.5 * (smap.top[i] + smap.bottom[i])[:, 1:]))
        return out, f"mid-surface of the shell particles at x = {smap.x[i] * 1e3:.2f} mm, from the snapshots"
    centroids = grid.centroids()
    j = grid.nl // 2
    cells = np.arange(j * grid.nw, (j + 1) * grid.nw)
    out = []
    for run, m in zip((a, b), mechs, strict=True):
        out.append(
            [
                (float(time[r]), np.column_stack([centroids[cells, 1] + run["outputs"][f"{m}.uy"][r, cells],
                                                  run["outputs"][f"{m}.uz"][r, cells]]))
                for r in sorted({int(np.argmin(np.abs(time - t))) for t in targets})
            ]
        )  # fmt: skip
    return out, f"cell centroids at x = {centroids[cells[0], 0] * 1e3:.1f} mm (no common snapshots)"


def compare_figures(a: dict, b: dict, labels: tuple[str, str], out_dir: Path) -> list[tuple[str, str | None, str]]:
    """Two runs of the same tape scenario side by side (the seed's Fig. 9: its model against an elastic one).

    a, b : results dicts (:func:`rebcosim.master.recorder.read_results`, with ``snapshot_dirs`` when known) on
    the same coupling grid and time axis; labels : their names in the legends. Figures: θ(t) at mid-span and next
    to a clip, the mid-span cross-sections at chosen times, the stress near the clips and the plastic strain vs t,
    the top-surface σ_vM maps (when both runs wrote snapshots). [] when neither is a tape run; ValueError when
    only one is, or the two differ in grid.
    """
    units = [tape_units(r) for r in (a, b)]
    if units == [None, None]:
        return []
    for label, u in zip(labels, units, strict=True):
        if u is None:
            raise ValueError(f"run {label!r} is not a coupled tape run (no PEEC and shell outputs)")
    (em, mech), (em_b, mech_b) = units
    theta_a, theta_b = a["outputs"][f"{mech}.theta"], b["outputs"][f"{mech_b}.theta"]
    if theta_a.shape[1] != theta_b.shape[1]:
        raise ValueError(
            f"runs {labels[0]!r} and {labels[1]!r} have different coupling grids "
            f"({theta_a.shape[1]} and {theta_b.shape[1]} cells)"
        )
    grid = _grid(a, em, theta_a.shape[1])
    facts = _tape_facts(a, mech)
    time, made = a["time"], []
    styles = ({"ls": "-"}, {"ls": "--"})

    params = a["scenario"]["units"][em].get("parameters", {}) or {}
    alpha = float(params.get("field_angle", _default("peec", "field_angle")))
    fig = _figure(11.0, 3.8)
    axes = fig.subplots(1, 2, sharey=True)
    for ax, (where, j) in zip(axes, _columns_near(grid, facts).items(), strict=True):
        for run, m, label, style in ((a, mech, labels[0], styles[0]), (b, mech_b, labels[1], styles[1])):
            column = np.mean(run["outputs"][f"{m}.theta"].reshape(len(time), grid.nl, grid.nw)[:, j, :], axis=1)
            ax.plot(time, np.rad2deg(column), label=label, **style)
        ax.axhline(np.rad2deg(alpha), color="0.5", ls=":", lw=0.8, label="field angle α")
        ax.set_title(f"{where}: x = {grid.centroids()[j * grid.nw, 0] * 1e3:.1f} mm", fontsize=10)
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("θ [deg] (mean over the width)")
    axes[0].legend(fontsize="small")
    made.append(
        (
            f"θ(t): {labels[0]} vs {labels[1]}",
            _name(fig, out_dir, "compare_theta.png"),
            "rotation of the cross-section at mid-span and next to the clip in both runs; look for where they part "
            "(yield softens the tape: the plastic run turns further at the peak and keeps a residual twist).",
        )
    )

    series = [shell_series(r, m) for r, m in ((a, mech), (b, mech_b))]
    common = _common_snapshots(*series)
    sections, source = _mid_span_sections(a, b, (mech, mech_b), grid, facts, common)
    fig = _figure(11.0, 6.0)
    axes = fig.subplots(2, 2, sharex="row", sharey="row")
    for col, (label, shapes) in enumerate(zip(labels, sections, strict=True)):
        top, bottom = axes[0, col], axes[1, col]
        for t, points in shapes:
            (line,) = top.plot(points[:, 0] * 1e3, points[:, 1] * 1e3, ".-", ms=3, label=f"t = {t:.0f} s")
            along, offset = chord_offset(points)
            bottom.plot(along * 1e3, offset * 1e6, ".-", ms=3, color=line.get_color(), label=f"t = {t:.0f} s")
        top.set_title(f"{label}: deformed cross-section", fontsize=10)
        top.set_aspect("equal")
        top.set_xlabel("y [mm]")
        bottom.set_title(f"{label}: bending (offset from the chord, rotation removed)", fontsize=10)
        bottom.set_xlabel("position along the chord [mm]")
        for ax in (top, bottom):
            ax.grid(alpha=0.3)
            ax.legend(fontsize="x-small")
    axes[0, 0].set_ylabel("z [mm]")
    axes[1, 0].set_ylabel("offset normal to the chord [µm]")
    made.append(
        (
            f"Mid-span cross-sections: {labels[0]} vs {labels[1]}",
            _name(fig, out_dir, "compare_cross_sections.png"),
            f"the deformed cross-section at mid-span at the same times in both runs ({source}); bottom row: its "
            "bending with the rotation removed. Look for the S-shape and for the shape left at the end.",
        )
    )

    fig = _figure(11.0, 3.8)
    left, right = fig.subplots(1, 2)
    sources = []
    for run, m, label, style in ((a, mech, labels[0], styles[0]), (b, mech_b, labels[1], styles[1])):
        stress = near_clip_stress(run, m, grid)
        if stress is not None:
            left.plot(
                stress[0], stress[1] / 1e6, marker="o" if stress[2] == "snapshots" else None, ms=3, label=label, **style
            )
            sources.append(stress[2])
        right.plot(time, run["outputs"][f"{m}.max_plastic_strain"], label=label, **style)
    left.axhline(facts.yield_stress / 1e6, color="r", ls=":", lw=0.8, label="yield σ_y")
    left.set_ylabel(f"max σ_vM within {NEAR_CLIP * 1e3:.0f} mm of the clip ends [MPa]")
    right.set_ylabel("max equivalent plastic strain ε̄_p [-]")
    for ax in (left, right):
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
    made.append(
        (
            f"Stress near the clips: {labels[0]} vs {labels[1]}",
            _name(fig, out_dir, "compare_clip_stress.png"),
            f"left: the largest σ_vM next to the clips (from the {' / '.join(sorted(set(sources))) or 'no'} data); "
            "the elastic run's may exceed σ_y, the plastic run's is capped at it. Right: the largest plastic strain "
            "(zero throughout for an elastic run).",
        )
    )

    if common:
        from matplotlib.colors import Normalize

        picks = chosen_snapshots(a, em, [(t, pa) for t, pa, _ in common])
        by_time = {round(t, 9): (pa, pb) for t, pa, pb in common}
        vmax = max(float(np.max(read_surface_map(p, t).von_mises_top)) for t, _ in picks for p in by_time[round(t, 9)])
        norm = Normalize(0.0, max(vmax, facts.yield_stress) / 1e6)
        fig = _figure(11.0, 1.9 * 2 * len(picks) + 0.6)
        axes = fig.subplots(2 * len(picks), 1, squeeze=False)[:, 0]
        for row, (t, _) in enumerate(picks):
            for k, label in enumerate(labels):
                smap = read_surface_map(by_time[round(t, 9)][k], t)
                ax = axes[2 * row + k]
                mesh = plot_surface(ax, smap.von_mises_top, smap.plastic_top, smap, facts, norm)
                ax.set_title(f"{label}: top surface, t = {t:.0f} s, B = {_field_at(a, em, t):.2f} T", fontsize=9)
        _surface_legend(fig)
        fig.colorbar(mesh, ax=list(axes), label="σ_vM [MPa]", shrink=0.8)
        made.append(
            (
                f"Top-surface von Mises: {labels[0]} vs {labels[1]}",
                _name(fig, out_dir, "compare_von_mises.png"),
                "σ_vM on the top surface at the peak field and at the end in both runs (one colour scale); look for "
                "the elastic run's stress above σ_y where the plastic run has yielded (hatched).",
            )
        )
    else:
        made.append(
            (
                "Surface stress maps side by side",
                None,
                "not drawn: the two runs have no shell snapshots at common times (run both with `output.snapshots`).",
            )
        )
    return made
