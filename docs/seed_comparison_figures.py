"""Figures and numbers for docs/seed-comparison.md from a run of scenarios/paper.toml (the seed's 0 → 5 → 0 T cycle).

    python docs/seed_comparison_figures.py RUN_DIR [--out docs/img/seed-comparison] [--times 60,120,...]

Writes, for the seed's times (t = 60, 120, 180, 240, 300, 360, 420 s by default):

- ``cross_sections.png`` — the deformed mid-span cross-section with the Lorentz-force arrows (the seed's Fig. 5–6);
- ``theta.png`` — θ(t) at mid-span and next to a clip, with B(t) and the field angle α (the seed's Fig. 7 story);
- ``stress_plastic.png`` — per cell the largest von Mises stress and the plastic region (ε̄_p > 0) over the tape
  (the seed's Fig. 8);
- ``currents.png`` — |K|/Kc and current stream lines at 60, 120, 180 s (the seed's Fig. 10);

and prints one JSON line per time with the numbers the page quotes (θ, torque, von Mises, plastic cells, the
screening current in the middle of the span against next to the clips). Reads only results.h5 (per-cell outputs
``sph.von_mises`` and ``sph.plastic_strain`` of the SPH FMU).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from matplotlib.figure import Figure

from rebcosim.fmus.tape_report import _grid, tape_units
from rebcosim.master.recorder import read_results
from rebcosim.master.report import _parameters_to_si
from rebcosim.models.peec.loops import build_bars
from rebcosim.models.peec.plot import cell_sheet_current, plot_current_distribution

SEED_TIMES = (60.0, 120.0, 180.0, 240.0, 300.0, 360.0, 420.0)


def _rows(time: np.ndarray, times) -> list[int]:
    rows = [int(np.argmin(np.abs(time - t))) for t in times]
    for t, r in zip(times, rows, strict=True):
        if abs(time[r] - t) > 1e-6 * max(1.0, t):
            raise ValueError(f"t = {t} s is not a recorded time of the run (nearest {time[r]} s)")
    return rows


def make(run_dir: Path, out: Path, times=SEED_TIMES) -> list[dict]:
    results = read_results(run_dir / "results.h5")
    _parameters_to_si(results["scenario"])
    units = tape_units(results)
    if units is None:
        raise ValueError(f"{run_dir} is not a coupled tape run")
    em, mech = units
    o, time = results["outputs"], results["time"]
    grid = _grid(results, em, o[f"{mech}.theta"].shape[1])
    nw, nl = grid.nw, grid.nl
    params = results["scenario"]["units"][em].get("parameters", {}) or {}
    alpha = float(params.get("field_angle", np.deg2rad(18.0)))
    clip = float((results["scenario"]["units"][mech].get("parameters", {}) or {}).get("clip_length", 10e-3))
    rows = _rows(time, times)
    out.mkdir(parents=True, exist_ok=True)
    centroids = grid.centroids()
    xc = centroids[:, 0].reshape(nl, nw)[:, 0]
    mid = nl // 2
    near_clip = int(np.argmin(np.abs(xc - (clip + 0.5 * grid.length / nl))))  # first free column
    theta_cols = np.mean(o[f"{mech}.theta"].reshape(len(time), nl, nw), axis=2)

    # cross-sections (Fig. 5-6)
    cells = np.arange(mid * nw, (mid + 1) * nw)
    fmax = max(float(np.max(np.hypot(o[f"{em}.Fy"][:, cells], o[f"{em}.Fz"][:, cells]))), 1e-30)
    scale = 0.25 * grid.width / fmax
    fig = Figure(figsize=(3.0 * len(rows), 3.4), layout="constrained")
    axes = fig.subplots(1, len(rows), squeeze=False)[0]
    for ax, r in zip(axes, rows, strict=True):
        y = centroids[cells, 1] + o[f"{mech}.uy"][r, cells]
        z = o[f"{mech}.uz"][r, cells]
        ax.plot(y * 1e3, z * 1e3, "o-", ms=3, color="C0")
        ax.quiver(
            y * 1e3, z * 1e3, o[f"{em}.Fy"][r, cells] * scale * 1e3, o[f"{em}.Fz"][r, cells] * scale * 1e3,
            angles="xy", scale_units="xy", scale=1.0, color="C3", width=0.006,
        )  # fmt: skip
        ax.set_aspect("equal")
        ax.set_xlim(-3.2, 3.2)
        ax.set_ylim(-2.2, 2.2)
        ax.set_title(f"t = {time[r]:.0f} s, B = {o[f'{em}.B'][r]:.2f} T\nθ = {np.rad2deg(theta_cols[r, mid]):.1f}°")
        ax.set_xlabel("y [mm]")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("z [mm]")
    fig.suptitle(f"mid-span cross-section (x = {xc[mid] * 1e3:.1f} mm), cell centroids and Lorentz forces")
    fig.savefig(out / "cross_sections.png", dpi=110)

    # theta(t)
    fig = Figure(figsize=(7.5, 4.0), layout="constrained")
    ax = fig.subplots()
    ax.plot(time, np.rad2deg(theta_cols[:, mid]), label=f"mid-span (x = {xc[mid] * 1e3:.1f} mm)")
    ax.plot(time, np.rad2deg(theta_cols[:, near_clip]), label=f"next to the clip (x = {xc[near_clip] * 1e3:.1f} mm)")
    ax.plot(time[rows], np.rad2deg(theta_cols[rows, mid]), "ko", ms=4, label="the seed's times")
    ax.axhline(np.rad2deg(alpha), color="0.5", ls="--", lw=0.8, label="field angle α")
    ax2 = ax.twinx()
    ax2.plot(time, o[f"{em}.B"], color="0.7", lw=0.8)
    ax2.set_ylabel("B [T]", color="0.5")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("θ [deg] (mean over the width)")
    ax.legend(fontsize="small", loc="lower center")
    ax.grid(alpha=0.3)
    fig.savefig(out / "theta.png", dpi=110)

    # von Mises and the plastic region (Fig. 8)
    xe, ye = grid.x_edges() * 1e3, grid.y_edges() * 1e3
    fig = Figure(figsize=(10.0, 1.25 * len(rows) + 0.8), layout="constrained")
    axes = fig.subplots(len(rows), 1, squeeze=False)[:, 0]
    vmax = float(np.max(o[f"{mech}.von_mises"])) / 1e6
    mesh = None
    for ax, r in zip(axes, rows, strict=True):
        vm = o[f"{mech}.von_mises"][r].reshape(nl, nw).T / 1e6
        ep = o[f"{mech}.plastic_strain"][r].reshape(nl, nw).T
        mesh = ax.pcolormesh(xe, ye, vm, cmap="magma", vmin=0.0, vmax=vmax)
        if np.any(ep > 0):
            ax.contourf(0.5 * (xe[1:] + xe[:-1]), 0.5 * (ye[1:] + ye[:-1]), (ep > 0).astype(float), levels=[0.5, 1.5],
                        colors="none", hatches=["////"])  # fmt: skip
        for xclip in (clip * 1e3, (grid.length - clip) * 1e3):
            ax.axvline(xclip, color="w", lw=1.0, ls="--")
        ax.set_ylabel("y [mm]")
        ax.set_title(f"t = {time[r]:.0f} s: max σ_vM per cell (hatched: plastic, ε̄_p > 0)", fontsize=9)
    axes[-1].set_xlabel("x [mm] (clips: outside the dashed lines)")
    if mesh is not None:
        fig.colorbar(mesh, ax=list(axes), label="σ_vM [MPa]")
    fig.savefig(out / "stress_plastic.png", dpi=110)

    # currents (Fig. 10)
    bars = build_bars(grid)
    system = SimpleNamespace(grid=grid, bars=bars, incidence=bars.incidence(grid.n_cells))
    early = [r for r, t in zip(rows, times, strict=True) if t <= 180.0]
    snaps = [{"t": float(time[r]), "loop_currents": o[f"{em}.I"][r]} for r in early]
    if snaps:
        plot_current_distribution(system, snaps).savefig(out / "currents.png", dpi=110)

    facts = []
    free = (xc > clip) & (xc < grid.length - clip)
    middle = np.abs(xc - 0.5 * grid.length) <= 0.15 * grid.length
    beside = free & ~middle & (np.abs(xc - 0.5 * grid.length) >= 0.3 * (grid.length - 2 * clip))
    for r in rows:
        k = cell_sheet_current(system, o[f"{em}.I"][r])
        kmag = np.hypot(k["Kx"], k["Ky"]).reshape(nl, nw)
        ep = o[f"{mech}.plastic_strain"][r].reshape(nl, nw)
        plastic_columns = np.flatnonzero(ep.max(axis=1) > 0)
        facts.append(
            {
                "t": float(time[r]),
                "B": float(o[f"{em}.B"][r]),
                "theta_mid_deg": float(np.rad2deg(theta_cols[r, mid])),
                "theta_clip_deg": float(np.rad2deg(theta_cols[r, near_clip])),
                "theta_span_deg": [
                    float(np.rad2deg(theta_cols[r, free].min())),
                    float(np.rad2deg(theta_cols[r, free].max())),
                ],  # fmt: skip
                "torque_mNm": float(o[f"{em}.torque"][r] * 1e3),
                "max_von_mises_MPa": float(o[f"{mech}.von_mises"][r].max() / 1e6),
                "plastic_fraction": float(o[f"{mech}.plastic_fraction"][r]),
                "plastic_x_mm": [float(xc[j] * 1e3) for j in plastic_columns],
                "mean_K_middle_over_beside": float(kmag[middle].mean() / max(kmag[beside].mean(), 1e-30)),
                "max_K_over_Kc": float(o[f"{em}.max_k_over_kc"][r]) if f"{em}.max_k_over_kc" in o else None,
            }
        )
    return facts


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "img" / "seed-comparison")
    parser.add_argument("--times", default=",".join(f"{t:g}" for t in SEED_TIMES), help="comma-separated [s]")
    args = parser.parse_args(argv)
    for fact in make(args.run_dir, args.out, [float(t) for t in args.times.split(",")]):
        print(json.dumps(fact))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
