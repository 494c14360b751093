"""Ctrl-C (SIGINT) and SIGTERM during a run: the macro-step in progress finishes, then the run stops cleanly.

A signal that raised ``KeyboardInterrupt`` wherever the interpreter happened to be would often land inside an
FMU's ``fmi2DoStep`` (a pythonfmu slave runs its Python code in this interpreter); the unit then fails with
fmi2Error or fmi2Fatal, and the run ends as a failed one. :func:`deferred_signals` (the CLI wraps each run in it)
instead notes the signal; :class:`StopOnSignal`, an observer of every run, raises :class:`Stopped` after the next
accepted macro-step. The driver's ``finally`` clauses then flush the results, close the files and terminate the
units (which removes their extracted folders), and the CLI exits with 128 + the signal number: 130 for SIGINT,
143 for SIGTERM. A second Ctrl-C stops at once (``KeyboardInterrupt`` where it lands, as without this module).
"""

from __future__ import annotations

import contextlib
import signal
import sys

#: signals noted during the current run, in order of arrival
_received: list[int] = []


class Stopped(KeyboardInterrupt):
    """The run stopped after an accepted macro-step because the process received ``signum``."""

    def __init__(self, signum: int, t: float | None = None):
        self.signum, self.t = signum, t
        self.status = 128 + signum  # the shell's status of a process ended by that signal
        self.name = signal.Signals(signum).name
        super().__init__(f"{self.name} received" + (f"; stopped at t = {t!r} s" if t is not None else ""))


def _note(signum, frame) -> None:
    if signum == signal.SIGINT and signal.SIGINT in _received:
        raise KeyboardInterrupt  # the second Ctrl-C: now
    _received.append(signum)
    hint = " (Ctrl-C again to stop at once)" if signum == signal.SIGINT else ""
    print(f"\nrebcosim: {signal.Signals(signum).name}: stopping after this macro-step{hint}", file=sys.stderr)


@contextlib.contextmanager
def deferred_signals(signums=(signal.SIGINT, signal.SIGTERM)):
    """Within the block, SIGINT and SIGTERM are noted for :class:`StopOnSignal` instead of interrupting (main thread
    only: elsewhere Python cannot install handlers, and the block changes nothing)."""
    try:
        previous = {s: signal.signal(s, _note) for s in signums}
    except ValueError:  # not the main thread
        previous = {}
    _received.clear()
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        _received.clear()


class StopOnSignal:
    """Observer raising :class:`Stopped` at the first accepted macro-step (or the start) after a noted signal."""

    def on_start(self, sim) -> None:
        self._check(sim)

    def on_step(self, sim, record) -> None:
        self._check(sim)

    def on_end(self, sim) -> None:
        pass

    @staticmethod
    def _check(sim) -> None:
        if _received:
            raise Stopped(_received[0], float(sim.t) if sim.t is not None else None)
