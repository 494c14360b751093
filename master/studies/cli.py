"""``rebcosim study``: the options, the :class:`Study` they make, the run and its summary (rebcosim.master.studies)."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from .run import run_study
from .spec import Study, StudyError, load_cases, parse_vary
from .tables import VERDICTS


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The options of ``rebcosim study``."""
    parser.add_argument("scenario", help="scenario TOML file")
    parser.add_argument("--vary", action="append", default=[], metavar="KEY=V1,V2,...", help="a sweep axis")
    parser.add_argument(
        "--cases", metavar="FILE", help="a TOML file of named cases, each run at every point of the axes"
    )
    parser.add_argument(
        "--reference", nargs="+", action="extend", default=[], metavar="KEY=VALUE", help="makes the reference run"
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="study folder")
    parser.add_argument("--set", dest="base", action="append", default=[], metavar="KEY=VALUE", help="for every run")
    parser.add_argument("--scheduler", metavar="ADDRESS", help="existing dask scheduler (default: a LocalCluster)")
    parser.add_argument("--workers", type=int, default=2, help="LocalCluster worker processes; 0: serial")
    parser.add_argument("--retries", type=int, default=2, help="retries of a failed task")
    parser.add_argument("--refine", type=int, default=0, help="bisection runs per scheme at its stability boundary")
    parser.add_argument("--state", default="", metavar="VARS", help="outputs identifying M̂ (default: coupling vector)")
    parser.add_argument("--delays", type=int, default=1, help="delay-embedding depth of the M̂ fit")
    parser.add_argument("--compare", default="", metavar="VARS", help="outputs compared with the reference")
    parser.add_argument("--stability", choices=("rho", "bound"), default="rho", help="verdict from ρ̂ or bounds only")
    parser.add_argument(
        "--error-bound",
        type=float,
        default=math.inf,
        metavar="REL",
        help="a stable run is 'accurate' when its error against the reference is at most REL (default: no bound)",
    )
    parser.add_argument("--divergence-factor", type=float, default=1e6, help="growth that counts as divergence")
    parser.add_argument("--no-plots", action="store_true", help="write the tables only")
    parser.add_argument("--keep-runs", action="store_true", help="each run's results.h5 in DIR/runs/<run>/")
    parser.add_argument("--quiet", action="store_true", help="no progress bar, no summary")
    return parser


def _names(text: str) -> tuple[str, ...]:
    return tuple(n.strip() for n in text.split(",") if n.strip())


def study_from_args(args: argparse.Namespace) -> Study:
    cases = load_cases(args.cases) if args.cases else ()
    if not args.vary and not cases:
        raise StudyError("give at least one --vary axis or a --cases file")
    return Study(
        cases=cases,
        scenario=str(Path(args.scenario).resolve()),
        axes=tuple(parse_vary(v) for v in args.vary),
        reference=tuple(args.reference),
        base=tuple(args.base),
        state=_names(args.state),
        delays=args.delays,
        compare=_names(args.compare),
        stability=args.stability,
        error_bound=args.error_bound,
        divergence_factor=args.divergence_factor,
        refine=args.refine,
        retries=args.retries,
        record_dir=str(Path(args.out).resolve() / "runs") if args.keep_runs else "",
    )


def main(argv: list[str] | None = None) -> int:
    """``rebcosim study ...``; returns the exit status (2: usage/scenario error, 1: the study failed)."""
    from ..scenario import ScenarioError

    parser = add_arguments(
        argparse.ArgumentParser(prog="rebcosim study", description=sys.modules[__package__].__doc__.split("\n\n")[0])
    )
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    try:
        study = study_from_args(args)
        result = run_study(
            study,
            args.out,
            scheduler=args.scheduler,
            workers=args.workers,
            progress=not args.quiet,
            plots=not args.no_plots,
        )
    except (StudyError, ScenarioError) as exc:
        print(f"rebcosim study: error: {exc}", file=sys.stderr)
        return 2
    if not args.quiet:
        counts = {v: sum(r["verdict"] == v for r in result.rows) for v in VERDICTS}
        print(f"{len(result.rows)} runs: " + ", ".join(f"{n} {v}" for v, n in counts.items() if n))
        if math.isfinite(study.error_bound):
            accurate = sum(bool(r.get("accurate")) for r in result.rows)
            print(f"  {accurate} of {counts['stable']} stable runs within the error bound {study.error_bound:g}")
        for b in result.boundaries:
            print(f"  {b['group']}: H* ≈ {b['H_star']:.6g} s (analytic {b['H_star_analytic']:.6g} s)")
        for o in result.orders:
            print(f"  {o['group']}: order {o['order']:.3f} over {o['runs']} runs")
        print(f"results in {result.out_dir / 'results.csv'}")
    return 0
