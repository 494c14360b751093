"""Figures of a coupled REBCO-tape run (PEEC unit ↔ shell unit) for ``rebcosim report`` (master/report.py).

Works on the dict of :func:`rebcosim.master.recorder.read_results`; the EM unit is the one with outputs
``I``, ``Fx``, ``torque``, ``B``; the mechanics unit the one with ``theta``, ``ux``, ``strain_energy``.
Figures (each returned as ``(title, file name, caption)``):

- ``theta_x.png`` — θ(t) (mean over the width) at several x along the free span, with the field angle α;
- ``torque_magnetisation.png`` — total torque and the moment components against the applied field B;
- ``energy_balance.png`` — work of the Lorentz forces on the tape against strain energy + plastic dissipation;
- ``current_distribution.png`` — |K| and the current stream lines at chosen times (models/peec/plot.py);
- ``cross_sections.png`` — the deformed mid-span cross-section with the Lorentz-force arrows at chosen times.

The cross-section is drawn from the cell-centroid displacements the shell unit outputs (10 points across the
width at CI resolution), not the particle field; the ParaView series (``snapshot_dir``) holds the latter.

>>> _grid_shape("10x45")
(10, 45)
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np

from .common import CouplingGrid
from .peec.loops import build_bars
from .peec.plot import plot_current_distribution


def _grid_shape(text: str) -> tuple[int, int]:
    nw, nl = (int(v) for v in str(text).lower().split("x"))
    return nw, nl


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
    nw, nl = _grid_shape(spec.get("grid") or "10x45")
    if nw * nl != n_cells:
        raise ValueError(f"unit {unit}: grid {nw}x{nl} does not match the {n_cells} recorded cells")
    length, width = float(params.get("length", 45e-3)), float(params.get("width", 4e-3))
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
    alpha = float(params.get("field_angle", np.deg2rad(18.0)))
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
    ax.legend(fontsize="small")
    ax.grid(alpha=0.3)
    made.append(("Rotation θ(t) along the span", _name(fig, out_dir, "theta_x.png"), "θ of the cross-section at x"))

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
    b.legend(fontsize="small")
    for axx in (a, b):
        axx.grid(alpha=0.3)
    made.append(
        ("Torque and magnetisation vs field", _name(fig, out_dir, "torque_magnetisation.png"), "the hysteresis loops")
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
            ("Energy balance of the tape", _name(fig, out_dir, "energy_balance.png"), f"worst mismatch {worst:.2%}")
        )

    rows = _times(time)
    bars = build_bars(grid)
    system = SimpleNamespace(grid=grid, bars=bars, incidence=bars.incidence(grid.n_cells))
    snaps = [{"t": float(time[r]), "loop_currents": out[f"{em}.I"][r]} for r in rows]
    fig = plot_current_distribution(system, snaps)
    made.append(("Current distribution", _name(fig, out_dir, "current_distribution.png"), "|K| and stream lines"))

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
    made.append(("Mid-span cross-sections", _name(fig, out_dir, "cross_sections.png"), "deformed shape and forces"))
    return made


def _name(fig, out_dir: Path, name: str) -> str:
    fig.savefig(Path(out_dir) / name, dpi=110)
    return name
