"""BLAS thread limits shared by the models (threadpoolctl).

A multi-threaded OpenBLAS call leaves its worker threads spinning for a while after it returns. Beside numba's
parallel kernels (the shell's forces and tangent on both cores) or another co-simulation unit, those spinning
workers take a core: on the 2-core machine the shell's tangent took 35 ms inside a load step against 20 ms alone,
after the band solve's 216 × 209 matrix–vector products (BENCHMARKS.md "Tape shell"); the PEEC model's
dense algebra ran ~20× slower on a loaded machine.
"""

from __future__ import annotations

_CONTROLLER = None  # threadpoolctl controller (the scan of the loaded BLAS libraries is done once)


def blas_limit(threads: int):
    """Context manager limiting the BLAS thread pools to ``threads`` (threadpoolctl; ~16 µs to enter and leave)."""
    global _CONTROLLER
    from threadpoolctl import ThreadpoolController

    if _CONTROLLER is None:
        _CONTROLLER = ThreadpoolController()
    return _CONTROLLER.limit(limits=int(threads), user_api="blas")
