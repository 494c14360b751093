"""The ``rebcosim`` command line.

    rebcosim run [SCENARIO] [--set section.key=value ...] [--out DIR] [--quiet] [--checkpoint-every N]
    rebcosim resume DIR [--quiet]
    rebcosim export-ssp SCENARIO -o FILE.ssp [--set ...]
    rebcosim <command> ...                 (a command registered under the entry-point group rebcosim.commands,
                                            e.g. ``rebcosim fmu``: build / inspect the tape's FMUs)

Without a scenario, ``run`` runs :data:`~rebcosim.master.scenario.DEFAULT_SCENARIO`. A bad scenario, a
failed run or a missing checkpoint prints one message to stderr (no traceback) and exits non-zero:
2 for a usage or scenario error, 1 for a run that failed, 130 when interrupted (Ctrl-C), 143 on SIGTERM (a
signal during a run stops it after the macro-step in progress, with the results flushed: master/signals.py).
``REBCOSIM_DEBUG=1`` shows the traceback of an unexpected error. A unit that ends the simulation before the
stop time (fmi2Terminated, FMI 2.0 §4.2.3) ends the run cleanly: exit 0, one line naming the unit and the time.
"""

from __future__ import annotations

import argparse
import os
import sys
import traceback
import warnings

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
_OWN_COMMANDS = ("run", "resume", "export-ssp", "study", "report")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rebcosim",
        description="Co-simulation of a REBCO tape (PEEC ↔ SPH FMUs) and any FMI 2.0 co-simulation units.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    run = sub.add_parser("run", help="run a scenario (default: scenarios/quick.toml)")
    run.add_argument("scenario", nargs="?", help="scenario TOML file")
    run.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario value, e.g. --set experiment.stop=2 --set scheme.kind=gauss_seidel",
    )
    run.add_argument("--out", metavar="DIR", help="run folder (default: output.dir or results/<name>)")
    run.add_argument("--quiet", action="store_true", help="no progress bar, no summary")
    run.add_argument("--checkpoint-every", type=int, metavar="N", help="checkpoint every N accepted macro-steps")

    resume = sub.add_parser("resume", help="continue a run from its newest checkpoint")
    resume.add_argument("run_dir", metavar="DIR", help="the run folder of `rebcosim run`")
    resume.add_argument("--quiet", action="store_true", help="no progress bar, no summary")

    export = sub.add_parser("export-ssp", help="export a scenario as an SSP 1.0 archive")
    export.add_argument("scenario", help="scenario TOML file")
    export.add_argument("-o", "--output", required=True, metavar="FILE.ssp", help="archive to write")
    export.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")

    for name, point in sorted(_registered_commands().items()):
        if name not in _OWN_COMMANDS:
            module = point.value.partition(":")[0]
            sub.add_parser(name, help=f"registered by {module} (see `rebcosim {name} --help`)", add_help=False)
    sub.add_parser("study", help="sweep a scenario over schemes and steps (`rebcosim study --help`)", add_help=False)
    return parser


def _summary(result, quiet: bool) -> None:
    if result.ended:  # a unit ended the simulation before the stop time: a clean end, said even with --quiet
        print(f"rebcosim: {result.ended}; the run ends there", file=sys.stderr)
    if not quiet:
        print(
            f"finished: {result.steps} macro-steps to t = {result.t:.6g} s in {result.wall:.3g} s wall; "
            f"results in {result.results}"
        )


def _run(args) -> int:
    from .prepare import prepare
    from .runner import run_scenario
    from .scenario import load_scenario
    from .signals import deferred_signals

    overrides = list(args.overrides)
    if args.checkpoint_every is not None:
        overrides.append(f"output.checkpoint_every={args.checkpoint_every}")
    if args.quiet:
        overrides.append("output.progress=false")
    prepared = prepare(load_scenario(args.scenario, overrides))
    with deferred_signals():
        result = run_scenario(prepared, out_dir=args.out, quiet=args.quiet)
    _summary(result, args.quiet)
    return EXIT_OK


def _resume(args) -> int:
    from .checkpoint import CheckpointWarning
    from .runner import resume_run
    from .signals import deferred_signals

    with warnings.catch_warnings():  # a damaged checkpoint passed over: one line, as the errors are
        warnings.simplefilter("always", CheckpointWarning)
        show = warnings.showwarning

        def one_line(message, category, *rest, **options):
            if issubclass(category, CheckpointWarning):
                print(f"rebcosim: warning: {message}", file=sys.stderr)
            else:
                show(message, category, *rest, **options)

        warnings.showwarning = one_line
        with deferred_signals():
            result = resume_run(args.run_dir, quiet=args.quiet)
    _summary(result, args.quiet)
    return EXIT_OK


def _export(args) -> int:
    from .prepare import prepare
    from .scenario import load_scenario
    from .ssp import export_ssp

    path = export_ssp(prepare(load_scenario(args.scenario, args.overrides)), args.output)
    print(f"wrote {path}")
    return EXIT_OK


#: entry-point group of further commands: ``rebcosim <name> ARGS`` calls the registered ``main(ARGS) -> status``
COMMANDS = "rebcosim.commands"


def _registered_commands() -> dict:
    from importlib.metadata import entry_points

    return {point.name: point for point in entry_points(group=COMMANDS)}


def _registered(point, argv: list[str]) -> int:
    try:
        command = point.load()
    except ImportError as exc:
        print(f"rebcosim {point.name}: the command ({point.value}) is not available: {exc}", file=sys.stderr)
        return EXIT_USAGE
    return int(command(argv) or 0)


def _error(message: str) -> None:
    print(f"rebcosim: error: {message}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``rebcosim`` console script; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    registered = _registered_commands()
    if argv and argv[0] in registered and argv[0] not in _OWN_COMMANDS:
        return _registered(registered[argv[0]], argv[1:])
    if argv[:1] == ["study"]:  # coupling-scheme studies: rebcosim.master.studies parses its own options
        from .studies import main as study_main

        return study_main(argv[1:])
    if argv[:1] == ["report"]:  # figures and a summary page of a run folder: rebcosim.master.report
        from .report import main as report_main

        return report_main(argv[1:])
    args = _parser().parse_args(argv)  # exits 2 with argparse's message on a usage error

    from .checkpoint import CheckpointError
    from .errors import MasterError
    from .scenario import ScenarioError
    from .signals import Stopped

    handlers = {"run": _run, "resume": _resume, "export-ssp": _export}
    try:
        return handlers[args.command](args)
    except ScenarioError as exc:
        _error(str(exc))
        return EXIT_USAGE
    except CheckpointError as exc:
        _error(str(exc))
        return EXIT_USAGE
    except MasterError as exc:  # StepTooSmall, DivergenceError, UnitError, ConfigError: the run failed
        _error(f"the run failed: {exc}")
        return EXIT_FAILED
    except Stopped as exc:  # SIGINT or SIGTERM, after the step in progress: the results are flushed and closed
        _error(f"{exc}; the results up to there are kept (continue with `rebcosim resume DIR` if checkpointed)")
        return exc.status
    except KeyboardInterrupt:
        _error("interrupted; results written so far are kept (continue with `rebcosim resume DIR` if checkpointed)")
        return EXIT_INTERRUPTED
    except OSError as exc:
        _error(f"{exc.strerror or exc}: {exc.filename}" if getattr(exc, "filename", None) else str(exc))
        return EXIT_FAILED
    except Exception as exc:  # an internal error: one line, the traceback on request
        if os.environ.get("REBCOSIM_DEBUG"):
            traceback.print_exc()
        _error(f"internal error: {type(exc).__name__}: {exc} (set REBCOSIM_DEBUG=1 for the traceback)")
        return EXIT_FAILED


def console() -> None:
    """The ``rebcosim`` console script: :func:`main`, then leave without the interpreter's teardown.

    Everything a command writes is closed before :func:`main` returns. What is skipped is the teardown after it:
    module clean-up, garbage collection and the C libraries' exit handlers. In a process that loaded pythonfmu
    FMUs that teardown can crash after a correct run. pythonfmu 0.7's library destructor
    ``finalizePythonInterpreter`` resets its static ``std::shared_ptr<PyState>`` after the C++ static destructors
    have already freed it. valgrind: "Invalid read … in finalizePythonInterpreter", a block "free'd by
    __run_exit_handlers", "alloc'd by pythonfmu::createInstance", once per FMU binary loaded. The heap corrupted
    there aborts a later free ("corrupted double-linked list", seen in OpenBLAS's thread shutdown), exit status 134.
    A successful run must not end with 134. Our FMUs' linux64 binary is rebcosim's own
    (fmus/fmi2_python.c), which has no such destructor, so this matters for FMUs that still carry pythonfmu's
    binary (other platforms, an FMU built without a C compiler, third-party pythonfmu FMUs in a scenario).
    """
    try:
        status = main()
    except SystemExit as exc:  # argparse: usage errors and --help
        if exc.code is not None and not isinstance(exc.code, int):
            raise
        status = exc.code or 0
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)


if __name__ == "__main__":  # pragma: no cover
    console()
