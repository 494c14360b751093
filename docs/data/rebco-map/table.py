"""The Markdown table of a REBCO map study (docs/coupling-stability.md §3.4).

    python docs/data/rebco-map/table.py docs/data/rebco-map/map_gs.csv

One row per scheme (kind and order, iteration/acceleration, kmag spring or not), one column per macro-step H.
A bounded run whose error against the reference exceeds 20 % of max|θ_ref| is reported as wrong, not stable.
"""

import csv
import math
import sys

WRONG = 0.2  # error above which a bounded run is not an answer [-]
ORDERS = {'["peec","sph"]': "PEEC→shell", '["sph","peec"]': "shell→PEEC"}
ACCELERATION = {"none": "plain", "aitken": "Aitken", "iqn_ils": "IQN-ILS"}


def scheme(row: dict) -> tuple[str, str, str]:
    # an axis the study did not vary has no column: quick_reversal.toml's value (GS PEEC → shell) applies
    order = row.get("scheme.order") or '["peec","sph"]'
    kind = "Jacobi" if row.get("scheme.kind") == "jacobi" else "GS " + ORDERS.get(order, "")
    if row["scheme.iteration"] == "none":
        iteration = "explicit (one pass)"
    else:
        iteration = ACCELERATION[row["scheme.acceleration.kind"]]
    return kind, iteration, "kmag" if "kmag" in row["connections"] else "—"


def cell(row: dict | None) -> str:
    if row is None:
        return "not run"
    error = float(row["error"]) if row["error"] not in ("", "nan") else math.nan
    if row["verdict"] == "stable":
        if error > WRONG:
            return f"**wrong**: error {100 * error:.3g} % (bounded, not converged)"
        return f"stable, {float(row['iterations_mean']):.1f} ev/step, error {100 * error:.2g} %"
    if row["verdict"] == "unstable":
        return f"**fails** at t = {float(row['fail_time']):g} s ({row['reason'].split(':')[-1].strip()})"
    return f"{row['verdict']} {row['reason'][:40]}"


def main(path: str) -> None:
    with open(path, newline="", encoding="utf-8") as f:
        rows = [r for r in csv.DictReader(f) if r["run"] != "ref"]
    table: dict[tuple, dict] = {}
    for row in rows:
        table.setdefault(scheme(row), {})[float(row["H"])] = row
    steps = sorted({float(r["H"]) for r in rows})
    print("| scheme | iteration | kmag spring | " + " | ".join(f"H = {h:g} s" for h in steps) + " |")
    print("|---|---|---|" + "---|" * len(steps))
    for key in sorted(table):
        print("| " + " | ".join(key) + " | " + " | ".join(cell(table[key].get(h)) for h in steps) + " |")


if __name__ == "__main__":
    main(sys.argv[1])
