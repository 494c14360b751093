"""``rebcosim fmu ...``: build the FMUs and list their parameters (the master's CLI delegates here).

    rebcosim fmu build peec --grid 10x45 --set field_peak=2.0 --set field_rate=0.016667 -o build/
    rebcosim fmu params sph

>>> _parse_sets(["field_peak=2.0", "snapshot_dir=out/snap"])
{'field_peak': '2.0', 'snapshot_dir': 'out/snap'}
"""

from __future__ import annotations

import argparse
import sys

from .build import KINDS, FmuBuildError, build_fmu, slave_class


def _parse_sets(items: list[str]) -> dict[str, str]:
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise ValueError(f"--set {item!r}: write name=value")
        out[name.strip()] = value.strip()
    return out


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rebcosim fmu", description="Build the rebcosim FMI 2.0 co-simulation units.")
    sub = parser.add_subparsers(dest="command", required=True)
    build = sub.add_parser("build", help="build one FMU for a coupling grid")
    build.add_argument("kind", choices=sorted(KINDS), help="which unit")
    build.add_argument("--grid", default="10x45", help="coupling grid NWxNL (default 10x45)")
    build.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="parameter start value baked into the FMU (repeatable; SI units)",
    )
    build.add_argument("-o", "--output", default=".", help="output folder (default: current folder)")
    build.add_argument("--name", default=None, help="file name (default <kind>_<NWxNL>.fmu)")
    params = sub.add_parser("params", help="list the parameters of a unit with their units and defaults")
    params.add_argument("kind", choices=sorted(KINDS))
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``rebcosim fmu``; returns the process exit status."""
    args = _parser().parse_args(argv)
    try:
        if args.command == "params":
            for spec in slave_class(args.kind).PARAMETERS:
                choices = f" {{{', '.join(spec.choices)}}}" if spec.choices else ""
                head = f"{spec.name:<24} {spec.kind:<8} [{spec.unit}] default {spec.default!r}{choices}"
                print(f"{head}: {spec.description}")
            return 0
        path = build_fmu(args.kind, args.grid, _parse_sets(args.sets), out_dir=args.output, filename=args.name)
    except (ValueError, FmuBuildError) as exc:
        print(f"rebcosim fmu: error: {exc}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
