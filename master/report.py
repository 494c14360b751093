"""Figures and a Markdown summary page from a run folder (``rebcosim report DIR``).

Generic figures, for any scenario (the master knows nothing about the units it ran):

- ``timeseries_<unit>.png`` — every recorded scalar output of each unit against time;
- ``iterations.png`` — coupling iterations per macro-step, the last residual norm, the residual history of every
  iterated step (``/steps/residuals``) and the macro-step H;
- ``energy_residual.png`` — the per-bond energy residuals (Sadjina et al. 2017), when the scenario has bonds.

Units that provide their own figures add them through :data:`FIGURE_PROVIDERS` (module paths of functions
``figures(results, out_dir) -> list[(title, file name, caption)]``); the REBCO tape's are in
:mod:`rebcosim.models.tape_report`. A provider that does not recognise the run returns an empty list.
The page ``report.md`` lists the run's facts (scenario, steps, iterations, wall times) and every figure.

>>> _finite([1.0, float("nan"), 3.0]).tolist()
[1.0, 3.0]
"""

from __future__ import annotations

import importlib
from pathlib import Path

import numpy as np

from .quantities import parse_quantity
from .recorder import RESULTS, read_results

#: modules with a ``figures(results, out_dir)`` function adding unit-specific figures to the report
FIGURE_PROVIDERS = ("rebcosim.models.tape_report",)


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
        if np.ndim(values) == 1:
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
    made.append(("Coupling iterations", _save(fig, out_dir, "iterations.png"), "evaluations, residuals and H per step"))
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
        made.append(("Energy residuals", _save(fig, out_dir, "energy_residual.png"), "per power bond, accumulated"))
    return made


def _facts(results: dict) -> list[str]:
    steps, scenario = results["steps"], results["scenario"]
    lines = [f"- scenario: `{scenario.get('name', '?')}` — {scenario.get('description', '')}"]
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


def make_report(run_dir: str | Path, out_dir: str | Path | None = None) -> Path:
    """Write the figures and ``report.md`` for the run in ``run_dir`` (default into ``run_dir/report``).

    Returns the path of ``report.md``. Raises FileNotFoundError when ``run_dir`` has no results.h5.
    """
    run_dir = Path(run_dir)
    path = run_dir / RESULTS
    if not path.is_file():
        raise FileNotFoundError(f"no {RESULTS} in {run_dir} (run a scenario there first: rebcosim run ... --out DIR)")
    out = Path(out_dir) if out_dir is not None else run_dir / "report"
    out.mkdir(parents=True, exist_ok=True)
    results = read_results(path)
    results["run_dir"] = run_dir
    _parameters_to_si(results["scenario"])
    figures = timeseries_figures(results, out) + iteration_figures(results, out)
    for module in FIGURE_PROVIDERS:
        try:
            provider = importlib.import_module(module)
        except ImportError:
            continue
        figures += provider.figures(results, out)
    lines = [f"# Run report: {results['scenario'].get('name', run_dir.name)}", "", *_facts(results), ""]
    for title, name, caption in figures:
        lines += [f"## {title}", "", f"![{title}]({name})", "", caption, ""]
    page = out / "report.md"
    page.write_text("\n".join(lines), encoding="utf-8")
    return page


def main(argv: list[str] | None = None) -> int:
    """``rebcosim report DIR [--out FOLDER]``: write the figures and report.md; returns the exit status."""
    import argparse
    import sys

    parser = argparse.ArgumentParser(prog="rebcosim report", description="figures and a summary page of a run")
    parser.add_argument("run_dir", metavar="DIR", help="the run folder of `rebcosim run` (holds results.h5)")
    parser.add_argument("--out", metavar="FOLDER", help="where the figures go (default DIR/report)")
    args = parser.parse_args(argv)
    try:
        page = make_report(args.run_dir, args.out)
    except (FileNotFoundError, OSError, KeyError, ValueError) as exc:
        print(f"rebcosim report: error: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {page}")
    return 0
