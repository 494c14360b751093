"""Figures and a Markdown summary page from a run folder (``rebcosim report DIR``).

Generic figures, for any scenario (the master knows nothing about the units it ran):

- ``timeseries_<unit>.png`` — every recorded scalar output of each unit against time;
- ``iterations.png`` — coupling iterations per macro-step, the last residual norm, the residual history of every
  iterated step (``/steps/residuals``) and the macro-step H;
- ``energy_residual.png`` — the per-bond energy residuals (Sadjina et al. 2017), when the scenario has bonds.

Units that provide their own figures register a module under the entry-point group :data:`FIGURE_PROVIDERS`
(``[project.entry-points."rebcosim.report_figures"]`` in pyproject.toml) with a function
``figures(results, out_dir) -> list[(title, file name, caption)]``; rebcosim registers the REBCO tape's
(``rebcosim.fmus.tape_report``). A provider that does not recognise the run returns an empty list; a
figure it cannot draw (e.g. no snapshots) comes with file name None and its caption says why.
The page ``report.md`` lists the run's facts (scenario, steps, iterations, wall times), the units' snapshot
series (``output.snapshots``: ParaView ``.pvd`` files, other snapshot files counted) and every figure.

Two runs of one scenario (``rebcosim report DIR --compare OTHER [--labels a,b]``, e.g. plastic vs elastic):
the report of DIR gets a comparison section from each provider's ``compare(a, b, labels, out_dir)``, after
:func:`check_comparable` has checked that the runs share their time axis and vector shapes.

>>> _finite([1.0, float("nan"), 3.0]).tolist()
[1.0, 3.0]
"""

from __future__ import annotations

import os
import traceback
from importlib.metadata import entry_points
from pathlib import Path

import numpy as np

from .quantities import parse_quantity
from .recorder import RESULTS, read_results
from .runner import SNAPSHOT_DIR

#: entry-point group of the modules with a ``figures(results, out_dir)`` function adding units' own figures
FIGURE_PROVIDERS = "rebcosim.report_figures"


def _finite(values) -> np.ndarray:
    values = np.asarray(values, dtype=float)
    return values[np.isfinite(values)]


def _figure(width: float, height: float):
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), layout="constrained")


def _save(fig, out_dir: Path, name: str) -> str:
    fig.savefig(out_dir / name, dpi=110)
    return name


def timeseries_figures(results: dict, out_dir: Path) -> list[tuple[str, str, str]]:
    """One figure per unit: each recorded scalar output against time [s]."""
    time, made = results["time"], []
    by_unit: dict[str, list[str]] = {}
    for key, values in results["outputs"].items():
        if np.ndim(values) == 1 and np.asarray(values).dtype.kind in "fiub":  # String outputs are not plotted
            by_unit.setdefault(key.split(".", 1)[0], []).append(key)
    for unit, keys in sorted(by_unit.items()):
        keys = sorted(keys)
        cols = 3
        rows = -(-len(keys) // cols)
        fig = _figure(11.0, 2.2 * rows + 0.4)
        axes = fig.subplots(rows, cols, squeeze=False).ravel()
        for ax, key in zip(axes, keys, strict=False):
            ax.plot(time, results["outputs"][key], lw=1.0)
            ax.set_title(key, fontsize=9)
            ax.grid(alpha=0.3)
            ax.tick_params(labelsize=7)
        for ax in axes[len(keys) :]:
            ax.set_visible(False)
        for ax in axes[-cols:]:
            ax.set_xlabel("t [s]", fontsize=8)
        fig.suptitle(f"scalar outputs of unit {unit}", fontsize=10)
        name = _save(fig, out_dir, f"timeseries_{unit}.png")
        made.append((f"Scalar outputs of {unit}", name, f"every recorded scalar output of unit `{unit}` against time"))
    return made


def iteration_figures(results: dict, out_dir: Path) -> list[tuple[str, str, str]]:
    """Iterations, residuals and macro-step per accepted step; energy residuals when bonds are logged."""
    steps, made = results["steps"], []
    if "t" not in steps or len(steps["t"]) == 0:
        return made
    t = steps["t"]
    fig = _figure(11.0, 6.0)
    (a, b), (c, d) = fig.subplots(2, 2)
    a.plot(t, steps["iterations"], "o-", ms=3)  # each at its step's end time
    a.set_ylabel("evaluations per step")
    b.semilogy(t, np.where(steps["residual"] > 0, steps["residual"], np.nan), "o-", ms=3)
    b.set_ylabel("last residual norm")
    history = steps.get("residuals")
    if history is not None and np.ndim(history) == 2:
        for row in history:
            row = _finite(row)
            if row.size > 1:
                c.semilogy(np.arange(1, row.size + 1), np.where(row > 0, row, np.nan), lw=0.8, alpha=0.6)
    c.set_xlabel("iteration")
    c.set_ylabel("residual norm (each step)")
    d.plot(t, steps["H"], "o-", ms=3)
    d.set_ylabel("H [s]")
    for ax in (a, b, d):
        ax.set_xlabel("t [s]")
    for ax in (a, b, c, d):
        ax.grid(alpha=0.3)
    a.set_title("coupling evaluations per macro-step", fontsize=10)
    b.set_title("residual at the end of each step", fontsize=10)
    c.set_title("residual history of each iterated step", fontsize=10)
    d.set_title("macro-step", fontsize=10)
    made.append(
        (
            "Coupling iterations",
            _save(fig, out_dir, "iterations.png"),
            "evaluations, last residual, residual history and H per accepted step; look for steps that need many "
            "evaluations, residuals that stall, and step cuts.",
        )
    )
    energy = {k: v for k, v in steps.items() if k.startswith("energy.")}
    if energy:
        fig = _figure(7.0, 3.5)
        ax = fig.subplots()
        for key, values in sorted(energy.items()):
            ax.plot(t, np.cumsum(np.nan_to_num(values)), label=key[len("energy.") :])
        ax.set_xlabel("t [s]")
        ax.set_ylabel("accumulated energy residual [J]")
        ax.legend(fontsize="small")
        ax.grid(alpha=0.3)
        ax.set_title("energy residual of each power bond (Sadjina et al. 2017), accumulated", fontsize=10)
        made.append(
            (
                "Energy residuals",
                _save(fig, out_dir, "energy_residual.png"),
                "the energy the coupling creates or destroys at each bond, summed over the steps; it should stay "
                "small against the energy the bond carries.",
            )
        )
    return made


def snapshot_dirs(run_dir: Path, scenario: dict) -> dict[str, Path]:
    """Unit → folder of its snapshots: ``snapshot_dir`` of its parameters, else ``run_dir/snapshots/<unit>``.

    Only folders that exist are returned.
    """
    found = {}
    for unit, spec in (scenario.get("units") or {}).items():
        own = (spec.get("parameters") or {}).get("snapshot_dir")
        folder = Path(own) if own else run_dir / SNAPSHOT_DIR / unit
        if folder.is_dir():
            found[unit] = folder
    return found


def _snapshot_lines(run_dir: Path, folders: dict[str, Path]) -> list[str]:
    if not folders:
        return [
            "No snapshots: the run wrote no field snapshots (set `output.snapshots`, e.g. "
            '`--set output.snapshots="12 s"`, for the ParaView series).'
        ]
    lines = []
    for unit, folder in sorted(folders.items()):
        shown = folder.relative_to(run_dir) if folder.is_relative_to(run_dir) else folder
        pvds = sorted(folder.glob("*.pvd"))
        for pvd in pvds:
            count = pvd.read_text(encoding="utf-8").count("<DataSet")
            where = pvd.relative_to(run_dir) if pvd.is_relative_to(run_dir) else pvd
            lines.append(f"- `{unit}`: ParaView series `{where}` ({count} time steps; open it in ParaView)")
        others = [p for p in folder.iterdir() if p.is_file() and p.suffix not in (".pvd", ".vtu")]
        if others:
            kinds = ", ".join(sorted({p.suffix or p.name for p in others}))
            lines.append(f"- `{unit}`: {len(others)} snapshot files ({kinds}) in `{shown}`")
        if not pvds and not others:
            lines.append(f"- `{unit}`: `{shown}` is empty")
    return lines


def _facts(results: dict) -> list[str]:
    steps, scenario = results["steps"], results["scenario"]
    lines = [f"- scenario: `{scenario.get('name', '?')}` — {scenario.get('description', '')}"]
    units = scenario.get("units") or {}
    if units:  # the grids as run (a --set override is not in the description)
        described = []
        for name, spec in units.items():
            text = f"{name} {spec.get('grid') or spec.get('fmu') or '?'}"
            dx = (spec.get("parameters") or {}).get("dx")
            if isinstance(dx, (int, float)):
                text += f" (dx {dx * 1e6:g} µm)"
            elif dx is not None:
                text += f" (dx {dx})"
            described.append(text)
        lines.append("- units as run: " + ", ".join(described))
    scheme = scenario.get("scheme", {})
    if scheme:
        acc = scheme.get("acceleration", {}) or {}
        lines.append(
            f"- scheme: {scheme.get('kind')} order {scheme.get('order')}, hold {scheme.get('hold')}, "
            f"iteration {scheme.get('iteration')}, acceleration {acc.get('kind', 'none')}"
        )
    t = steps.get("t", np.array([]))
    if len(t):
        its = steps["iterations"]
        lines.append(
            f"- {len(t)} accepted macro-steps to t = {t[-1]:.6g} s; evaluations per step: mean {np.mean(its):.2f}, "
            f"max {int(np.max(its))}; rejected steps: {int(np.sum(steps['rejected']))}"
        )
        walls = {k[len("wall.") :]: float(np.sum(v)) for k, v in steps.items() if k.startswith("wall.")}
        walls["master"] = float(np.sum(steps.get("wall_master", [0.0])))
        lines.append("- wall time [s]: " + ", ".join(f"{k} {v:.3g}" for k, v in sorted(walls.items())))
    return lines


def _parameters_to_si(scenario: dict) -> None:
    """Unit parameters written as ``"<number> <unit>"`` become SI numbers (in place), so providers read floats."""
    for spec in (scenario.get("units") or {}).values():
        params = spec.get("parameters") or {}
        for key, value in params.items():
            if isinstance(value, str):
                try:
                    params[key] = parse_quantity(value)[0]
                except ValueError:
                    pass  # a string parameter (a file name, a choice), not a quantity


def load_run(run_dir: str | Path) -> dict:
    """The results of a run folder for the figures: :func:`read_results` plus ``run_dir``, ``snapshot_dirs`` and
    the unit parameters in SI. Raises FileNotFoundError when ``run_dir`` has no results.h5."""
    run_dir = Path(run_dir)
    path = run_dir / RESULTS
    if not path.is_file():
        raise FileNotFoundError(f"no {RESULTS} in {run_dir} (run a scenario there first: rebcosim run ... --out DIR)")
    results = read_results(path)
    results["run_dir"] = run_dir
    results["snapshot_dirs"] = snapshot_dirs(run_dir, results["scenario"])
    _parameters_to_si(results["scenario"])
    return results


def check_comparable(a: dict, b: dict, labels: tuple[str, str]) -> None:
    """ValueError unless two runs share their time axis [s] and the shapes of the vector outputs they both have."""
    problems = []
    ta, tb = np.asarray(a["time"]), np.asarray(b["time"])
    if ta.shape != tb.shape:
        problems.append(f"{len(ta)} and {len(tb)} recorded times")
    elif ta.size and not np.allclose(ta, tb, rtol=0.0, atol=1e-9 * max(1.0, float(np.max(np.abs(ta))))):
        k = int(np.argmax(~np.isclose(ta, tb, rtol=0.0, atol=1e-9 * max(1.0, float(np.max(np.abs(ta)))))))  # first
        problems.append(f"time axes differ (row {k}: t = {ta[k]:.6g} s and {tb[k]:.6g} s)")
    for key in sorted(set(a["outputs"]) & set(b["outputs"])):
        sa, sb = np.shape(a["outputs"][key])[1:], np.shape(b["outputs"][key])[1:]
        if sa != sb:
            problems.append(f"{key} has {sa} and {sb} values per row (different grids)")
            break
    if problems:
        raise ValueError(f"runs {labels[0]!r} and {labels[1]!r} cannot be compared: " + "; ".join(problems))


def _providers():
    for point in sorted(entry_points(group=FIGURE_PROVIDERS), key=lambda p: p.name):
        try:
            yield point.load()
        except ImportError:
            continue


def _section(title: str, name: str | None, caption: str, level: str = "##") -> list[str]:
    image = [f"![{title}]({name})", ""] if name else []
    return [f"{level} {title}", "", *image, caption, ""]


def make_report(
    run_dir: str | Path,
    out_dir: str | Path | None = None,
    compare: str | Path | None = None,
    labels: tuple[str, str] | None = None,
) -> Path:
    """Write the figures and ``report.md`` for the run in ``run_dir`` (default into ``run_dir/report``).

    compare : path | None — a second run folder of the same scenario on the same time axis (e.g. the elastic
        run beside the plastic one): the page gets a section with both runs side by side
    labels : (str, str) | None — names of the two runs in the comparison (default: the folder names)

    Returns the path of ``report.md``. Raises FileNotFoundError when a folder has no results.h5, ValueError
    when the two runs cannot be compared (:func:`check_comparable`).
    """
    run_dir = Path(run_dir)
    results = load_run(run_dir)
    other = None
    if compare is not None:
        other = load_run(compare)
        labels = tuple(labels) if labels else (run_dir.resolve().name, Path(compare).resolve().name)
        if len(labels) != 2 or labels[0] == labels[1]:
            raise ValueError(f"labels = {labels!r}: expected two different names, e.g. plastic,elastic")
        check_comparable(results, other, labels)
    out = Path(out_dir) if out_dir is not None else run_dir / "report"
    out.mkdir(parents=True, exist_ok=True)
    figures = timeseries_figures(results, out) + iteration_figures(results, out)
    compared = []
    for provider in _providers():
        figures += provider.figures(results, out)
        if other is not None and hasattr(provider, "compare_figures"):
            compared += provider.compare_figures(results, other, labels, out)
    lines = [f"# Run report: {results['scenario'].get('name', run_dir.name)}", "", *_facts(results), ""]
    lines += ["## Snapshots", "", *_snapshot_lines(run_dir, results["snapshot_dirs"]), ""]
    for title, name, caption in figures:
        lines += _section(title, name, caption)
    if other is not None:
        lines += [f"## Comparison: {labels[0]} vs {labels[1]}", ""]
        lines += [f"- {labels[0]}: `{run_dir}`", f"- {labels[1]}: `{Path(compare)}`", ""]
        if not compared:
            lines += ["No unit-specific comparison figures for these runs.", ""]
        for title, name, caption in compared:
            lines += _section(title, name, caption, level="###")
    page = out / "report.md"
    page.write_text("\n".join(lines), encoding="utf-8")
    return page


def main(argv: list[str] | None = None) -> int:
    """``rebcosim report DIR [--out FOLDER] [--compare OTHER [--labels A,B]]``: write the figures and report.md;
    returns the exit status (1 with one message on stderr when a run is missing, its results.h5 is damaged, or the
    runs cannot be compared)."""
    import argparse
    import sys

    parser = argparse.ArgumentParser(prog="rebcosim report", description="figures and a summary page of a run")
    parser.add_argument("run_dir", metavar="DIR", help="the run folder of `rebcosim run` (holds results.h5)")
    parser.add_argument("--out", metavar="FOLDER", help="where the figures go (default DIR/report)")
    parser.add_argument(
        "--compare", metavar="OTHER", help="a second run folder of the same scenario to set beside DIR (same time axis)"
    )
    parser.add_argument(
        "--labels", metavar="A,B", help="names of DIR and OTHER in the comparison (default: the folder names)"
    )
    args = parser.parse_args(argv)
    if args.labels and not args.compare:
        parser.error("--labels needs --compare OTHER")
    labels = tuple(v.strip() for v in args.labels.split(",")) if args.labels else None
    try:
        page = make_report(args.run_dir, args.out, compare=args.compare, labels=labels)
    except (FileNotFoundError, OSError, ValueError) as exc:  # ResultsError: a damaged or crafted results.h5
        print(f"rebcosim report: error: {exc}", file=sys.stderr)
        return 1
    except Exception as exc:  # what the checks of read_results let through: one line, the traceback on request
        if os.environ.get("REBCOSIM_DEBUG"):
            traceback.print_exc()
        where = " and ".join(str(Path(d) / RESULTS) for d in (args.run_dir, args.compare) if d)
        print(f"rebcosim report: error: {where}: cannot be reported ({type(exc).__name__}: {exc}; set "
              "REBCOSIM_DEBUG=1 for the traceback)", file=sys.stderr)  # fmt: skip
        return 1
    print(f"wrote {page}")
    return 0
