"""Run the benchmarks and print their figures as JSON.

Each ``benchmarks/bench_<name>.py`` defines ``run(quick: bool) -> dict`` returning plain JSON-able
figures (times in seconds, rates per second). This runner adds the machine facts, so a number in
BENCHMARKS.md can always be traced to the machine that produced it.

    python benchmarks/run.py                 # all benchmarks
    python benchmarks/run.py peec master     # only bench_peec.py and bench_master.py
    python benchmarks/run.py --quick         # small sizes, to check the scripts still run
"""

from __future__ import annotations

import argparse
import datetime as _dt
import importlib.util
import json
import os
import pathlib
import platform
import sys
import traceback

HERE = pathlib.Path(__file__).resolve().parent


def machine() -> dict:
    """CPU model, core count, memory and library versions of this machine."""
    info = {
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
    }
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu"] = line.split(":", 1)[1].strip()
                break
        for line in pathlib.Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                info["mem_gib"] = round(int(line.split()[1]) / 2**20, 1)
                break
    except OSError:
        pass
    for name in ("numpy", "scipy", "numba", "fmpy", "pythonfmu"):
        try:
            info[name] = __import__(name).__version__
        except Exception:  # a missing library is a fact, not a failure
            info[name] = None
    return info


def discover(names: list[str]) -> list[pathlib.Path]:
    files = sorted(HERE.glob("bench_*.py"))
    if names:
        wanted = {f"bench_{n.removeprefix('bench_').removesuffix('.py')}.py" for n in names}
        unknown = wanted - {f.name for f in files}
        if unknown:
            raise SystemExit(f"unknown benchmark(s): {', '.join(sorted(unknown))}; have {[f.stem for f in files]}")
        files = [f for f in files if f.name in wanted]
    return files


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("names", nargs="*", help="benchmark names (bench_<name>.py); default all")
    parser.add_argument("--quick", action="store_true", help="small sizes: check that the scripts run")
    args = parser.parse_args(argv)
    results = {"machine": machine(), "benchmarks": {}}
    failed = False
    for path in discover(args.names):
        spec = importlib.util.spec_from_file_location(path.stem, path)
        module = importlib.util.module_from_spec(spec)
        try:
            spec.loader.exec_module(module)
            results["benchmarks"][path.stem] = module.run(quick=args.quick)
        except Exception as exc:
            failed = True
            results["benchmarks"][path.stem] = {"error": f"{type(exc).__name__}: {exc}"}
            traceback.print_exc(file=sys.stderr)
    print(json.dumps(results, indent=2))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
