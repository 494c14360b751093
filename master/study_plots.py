"""Plots of a coupling-scheme study (matplotlib, Agg backend; no window ever opens).

- :func:`plot_error_vs_step` — error against the reference vs macro-step per scheme, log–log, each scheme
  labelled with its fitted order (docs/theory/coupling.md §2.7);
- :func:`plot_stability_map` — scheme × H, stable (o) / unstable (x), the identified boundary H* (◆) and
  the analytic boundary (black bar, ``gid="analytic_boundary"``) where the problem has one
  (docs/theory/coupling.md §2.3, §2.4);
- :func:`plot_spectral_radius` — ρ̂(H) per scheme with the analytic ρ(M(H)) where known;
- :func:`plot_iterations` — mean unit evaluations per macro-step vs H.

Each function takes the rows of :func:`rebcosim.master.studies.run_study` (and its summaries) and returns the
Figure; :func:`write_plots` saves all four as PNG.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ANALYTIC_GID = "analytic_boundary"


def _groups(rows):
    groups: dict[str, list[dict]] = {}
    for row in rows:
        if row["group"] != "reference" and row["verdict"] in ("stable", "unstable") and math.isfinite(row["H"]):
            groups.setdefault(row["group"], []).append(row)
    return {g: sorted(m, key=lambda r: r["H"]) for g, m in groups.items()}


def short_labels(groups) -> dict[str, str]:
    """Plot labels of scheme groups: the assignments that differ between groups, keys without their section.

    >>> short_labels(["scheme.kind=jacobi, scheme.iteration=none", "scheme.kind=gauss_seidel, scheme.iteration=none"])
    {'scheme.kind=jacobi, scheme.iteration=none': 'kind=jacobi', \
'scheme.kind=gauss_seidel, scheme.iteration=none': 'kind=gauss_seidel'}
    """
    parsed = {g: [tuple(p.split("=", 1)) if "=" in p else (p, "") for p in g.split(", ")] for g in groups}
    common = set.intersection(*(set(v) for v in parsed.values())) if len(parsed) > 1 else set()
    labels = {}
    for g, pairs in parsed.items():
        kept = [f"{k.split('.', 1)[-1]}={v}" if v else k for k, v in pairs if (k, v) not in common]
        labels[g] = ", ".join(kept) or g
    return labels


def plot_error_vs_step(rows, orders=()):
    """log–log error vs H of the stable runs, one line per scheme, the fitted order in the legend."""
    order_of = {o["group"]: o["order"] for o in orders}
    fig, ax = plt.subplots(figsize=(7, 4.5))
    groups = _groups(rows)
    short = short_labels(groups)
    for group, members in groups.items():
        ok = [r for r in members if r["verdict"] == "stable" and math.isfinite(r["error"]) and r["error"] > 0]
        if not ok:
            continue
        label = short[group] + (f"  (order {order_of[group]:.2f})" if group in order_of else "")
        ax.loglog([r["H"] for r in ok], [r["error"] for r in ok], "o-", label=label)
    ax.set_xlabel("macro-step H [s]")
    ax.set_ylabel("max relative error vs reference")
    ax.set_title("Accuracy of the coupling schemes")
    ax.grid(True, which="both", alpha=0.3)
    if ax.lines:
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def plot_stability_map(rows, boundaries=()):
    """Scheme × H: stable (green o) / unstable (red x); identified H* (◆) and analytic H* (black bar)."""
    groups = _groups(rows)
    fig, ax = plt.subplots(figsize=(9, 1.6 + 0.55 * max(1, len(groups))))
    by_group = {b["group"]: b for b in boundaries}
    labelled = set()
    for i, (group, members) in enumerate(groups.items()):
        for verdict, marker, color in (("stable", "o", "tab:green"), ("unstable", "x", "tab:red")):
            H = [r["H"] for r in members if r["verdict"] == verdict]
            if H:
                ax.plot(H, [i] * len(H), marker, color=color, label=None if verdict in labelled else verdict)
                labelled.add(verdict)
        b = by_group.get(group, {})
        if math.isfinite(b.get("H_star", math.nan)):
            ax.plot([b["H_star"]], [i], "D", color="tab:blue", label=None if "H*" in labelled else "H* identified")
            labelled.add("H*")
        if math.isfinite(b.get("H_star_analytic", math.nan)):
            h = b["H_star_analytic"]
            ax.plot(
                [h, h],
                [i - 0.35, i + 0.35],
                "-",
                color="k",
                lw=2,
                gid=ANALYTIC_GID,
                label=None if "analytic" in labelled else "H* analytic",
            )
            labelled.add("analytic")
    ax.set_xscale("log")
    ax.set_yticks(range(len(groups)))
    ax.set_yticklabels([short_labels(groups)[g] for g in groups], fontsize=7)
    ax.set_ylim(-0.6, len(groups) - 0.4)
    ax.set_xlabel("macro-step H [s]")
    ax.set_title("Stability map")
    ax.grid(True, axis="x", which="both", alpha=0.3)
    if ax.lines:
        ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    return fig


def plot_spectral_radius(rows):
    """ρ̂(H) per scheme (markers) and the analytic ρ(M(H)) (line) where known; ρ = 1 dashed."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    groups = _groups(rows)
    short = short_labels(groups)
    for group, members in groups.items():
        fit = [r for r in members if math.isfinite(r["rho"])]
        if fit:
            (line,) = ax.semilogx([r["H"] for r in fit], [r["rho"] for r in fit], "o", label=short[group])
            known = [r for r in members if math.isfinite(r["rho_analytic"])]
            if known:
                ax.semilogx([r["H"] for r in known], [r["rho_analytic"] for r in known], "-", color=line.get_color())
    ax.axhline(1.0, color="k", ls="--", lw=1)
    ax.set_xlabel("macro-step H [s]")
    ax.set_ylabel("spectral radius ρ")
    ax.set_title("One-step map: identified (o), analytic (—)")
    ax.grid(True, which="both", alpha=0.3)
    if ax.lines:
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def plot_iterations(rows):
    """Mean unit evaluations per macro-step vs H, one line per scheme."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    groups = _groups(rows)
    short = short_labels(groups)
    for group, members in groups.items():
        ok = [r for r in members if math.isfinite(r["iterations_mean"])]
        if ok:
            ax.semilogx([r["H"] for r in ok], [r["iterations_mean"] for r in ok], "o-", label=short[group])
    ax.set_xlabel("macro-step H [s]")
    ax.set_ylabel("evaluations per macro-step (mean)")
    ax.grid(True, which="both", alpha=0.3)
    if ax.lines:
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def write_plots(result, plot_dir) -> list[Path]:
    """Save the four plots of a :class:`~rebcosim.master.studies.StudyResult` as PNG; returns their paths."""
    plot_dir = Path(plot_dir)
    plot_dir.mkdir(parents=True, exist_ok=True)
    figures = {
        "error_vs_step.png": plot_error_vs_step(result.rows, result.orders),
        "stability_map.png": plot_stability_map(result.rows, result.boundaries),
        "spectral_radius.png": plot_spectral_radius(result.rows),
        "iterations.png": plot_iterations(result.rows),
    }
    paths = []
    for name, fig in figures.items():
        fig.savefig(plot_dir / name, dpi=110)
        plt.close(fig)
        paths.append(plot_dir / name)
    return paths
