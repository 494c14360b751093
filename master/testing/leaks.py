"""Process-size growth of FMU-state get/free patterns (docs/theory/coupling.md §5.2, pitfall 2).

Measured in a process of its own (run through :func:`.isolated.call_isolated`): in a long test session the
allocator has free pages left over from earlier work, so leaked states can land in them without growing the
resident set, and the positive control (a reused handle, which must leak) would measure nothing.
"""

from __future__ import annotations

import ctypes
import os
from pathlib import Path

STATM = Path("/proc/self/statm")


def rss_mb() -> float:
    """Resident set size of this process [MiB] (Linux /proc; no extra dependency)."""
    return int(STATM.read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def state_pair_growth(fmu_path: str, parameters: dict, pairs: int = 10_000) -> dict[str, float]:
    """RSS growth [MiB] over ``pairs`` fresh get/set/free state triples, and over as many fmi2GetFMUstate calls
    into one reused handle (the forbidden pattern of libcosim's overwrite path)."""
    from ..units import Unit

    unit = Unit("leak", fmu_path, parameters)
    unit.instantiate(0.0, 10.0)
    try:
        for _ in range(1000):  # warm up the allocator and the pythonfmu wrapper
            unit.free_state(unit.get_state())
        start = rss_mb()
        for _ in range(pairs):
            state = unit.get_state()
            unit.set_state(state)
            unit.free_state(state)
        fresh = rss_mb() - start
        handle = unit.get_state()
        get = unit._fmu._functions["fmi2GetFMUstate"]
        start = rss_mb()
        for _ in range(pairs):
            get(unit._c, ctypes.byref(handle))
        reused = rss_mb() - start
        unit.free_state(handle)
    finally:
        unit.terminate()
    return {"fresh": fresh, "reused": reused}
