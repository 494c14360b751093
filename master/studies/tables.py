"""A study's tables: the row of each run (``results.csv``, ``results.parquet``), read back exactly, and the
per-scheme summaries (``boundaries.csv``: the stability boundary; ``orders.csv``: the observed order of accuracy).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

VERDICTS = ("stable", "unstable", "invalid", "failed")
COLUMNS = (
    "run",
    "group",
    "label",
    "H",
    "verdict",
    "reason",
    "fail_step",
    "fail_time",
    "steps",
    "t_end",
    "error",
    "error_abs",
    "accurate",
    "max_residual",
    "iterations_mean",
    "iterations_max",
    "rejected",
    "rho",
    "det",
    "contraction",
    "rho_analytic",
    "H_star_analytic",
    "energy_residual",
    "wall",
)


@dataclass
class StudyResult:
    """What a study left: its folder, the rows by run id, and the per-scheme summaries."""

    out_dir: Path
    rows: list[dict]
    boundaries: list[dict] = field(default_factory=list)
    orders: list[dict] = field(default_factory=list)
    plots: list[Path] = field(default_factory=list)


def _sorted_rows(rows: dict) -> list[dict]:
    return [rows[k] for k in sorted(rows, key=lambda k: (k != "ref", k))]


def _cell(value) -> str:
    if isinstance(value, (float, np.floating)):
        return repr(float(value))  # round-trips exactly
    if isinstance(value, np.integer):
        return str(int(value))
    return str(value)


def _write_csv(path: Path, rows: list[dict]) -> None:
    if not rows:
        path.write_text("", encoding="utf-8")
        return
    columns = list(rows[0])
    for row in rows[1:]:
        columns += [k for k in row if k not in columns]
    tmp = path.with_suffix(path.suffix + ".part")
    with tmp.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(columns)
        for row in rows:
            writer.writerow([_cell(row.get(c, "")) for c in columns])
    tmp.replace(path)


def _write_table(out_dir: Path, rows: dict, final: bool = False) -> None:
    ordered = _sorted_rows(rows)
    _write_csv(out_dir / "results.csv", ordered)
    if final:
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            return
        columns = list(ordered[0])
        pq.write_table(pa.table({c: [r.get(c) for r in ordered] for c in columns}), out_dir / "results.parquet")


def read_table(path) -> list[dict]:
    """Rows of a ``results.csv`` with numbers parsed back (floats exactly: they are written with repr)."""
    rows = []
    with Path(path).open(newline="", encoding="utf-8") as f:
        for row in csv.DictReader(f):
            rows.append({k: _parse_cell(v) for k, v in row.items()})
    return rows


def load_result(out_dir) -> StudyResult:
    """A finished study read back from its folder (tables only), e.g. to redraw its plots::

    from rebcosim.master.study_plots import write_plots
    write_plots(load_result("results/osc-study"), "results/osc-study/plots")
    """
    out_dir = Path(out_dir)
    result = StudyResult(out_dir, read_table(out_dir / "results.csv"))
    for name in ("boundaries", "orders"):
        path = out_dir / f"{name}.csv"
        if path.is_file() and path.stat().st_size:
            setattr(result, name, read_table(path))
    return result


def _parse_cell(text: str):
    if text in ("True", "False"):
        return text == "True"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            continue
    return text


def _by_group(rows: list[dict]) -> dict[str, list[dict]]:
    groups: dict[str, list[dict]] = {}
    for row in rows:
        if row["group"] != "reference" and row["verdict"] in ("stable", "unstable") and math.isfinite(row["H"]):
            groups.setdefault(row["group"], []).append(row)
    for members in groups.values():
        members.sort(key=lambda r: r["H"])
    return groups


def _bracket(members: list[dict]) -> tuple[dict, dict] | None:
    """(largest stable run below the smallest unstable one, that unstable run), or None."""
    unstable = [r for r in members if r["verdict"] == "unstable"]
    if not unstable:
        return None
    first = unstable[0]
    stable = [r for r in members if r["verdict"] == "stable" and r["H"] < first["H"]]
    return (stable[-1], first) if stable else None


def boundaries(rows: list[dict]) -> list[dict]:
    """Per scheme: the bracketing H values, H* where ρ̂ − 1 changes sign (interpolated linearly in H between
    the bracket when both ρ̂ are finite, else the geometric mean) and the analytic H* where known."""
    result = []
    for group, members in _by_group(rows).items():
        bracket = _bracket(members)
        entry = {"group": group, "H_stable": math.nan, "H_unstable": math.nan, "H_star": math.nan}
        if bracket is not None:
            lo, hi = bracket
            entry.update(H_stable=lo["H"], H_unstable=hi["H"])
            g0, g1 = lo["rho"] - 1, hi["rho"] - 1
            if math.isfinite(g0) and math.isfinite(g1) and g1 > max(g0, 0):
                entry["H_star"] = lo["H"] + (hi["H"] - lo["H"]) * (-g0) / (g1 - g0)
            else:
                entry["H_star"] = math.sqrt(lo["H"] * hi["H"])
        known = [r["H_star_analytic"] for r in members if math.isfinite(r.get("H_star_analytic", math.nan))]
        entry["H_star_analytic"] = known[0] if known else math.nan
        entry["runs"] = len(members)
        result.append(entry)
    return result


def convergence_orders(rows: list[dict]) -> list[dict]:
    """Per scheme: slope of log(error) vs log(H) over its stable runs with error > 0 (≥ 3 runs), the
    observed order of accuracy (docs/theory/coupling.md §3, item 3)."""
    result = []
    for group, members in _by_group(rows).items():
        ok = [r for r in members if r["verdict"] == "stable" and math.isfinite(r["error"]) and r["error"] > 0]
        if len(ok) < 2:
            continue
        H = np.array([r["H"] for r in ok])
        e = np.array([r["error"] for r in ok])
        order = float(np.polyfit(np.log(H), np.log(e), 1)[0])
        result.append(
            {"group": group, "order": order, "runs": len(ok), "H_min": float(H.min()), "H_max": float(H.max())}
        )
    return result
