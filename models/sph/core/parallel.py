"""The parallel and the serial driver of one numba kernel body (docs/contributing.md §3).

A kernel whose result does not depend on the thread count (each output row written by one loop iteration, every
sum formed in the same order) is written once, with :func:`numba.prange` for its parallel loop;
:func:`parallel_and_serial` compiles it twice: with ``parallel=True``, and without, where ``prange`` is ``range``.
The serial driver is for small problems (a parallel launch wakes the threads, ~0.1–1 ms) and one numba thread;
both give bit-identical results.

>>> import numpy as np
>>> from numba import prange
>>> def _doubled(a, out):
...     for i in prange(a.size):
...         out[i] = 2.0 * a[i]
>>> par, ser = parallel_and_serial(_doubled, cache=False)
>>> out = np.empty(3); ser(np.arange(3.0), out); out.tolist()
[0.0, 2.0, 4.0]
>>> ser.__name__, par.__name__
('_doubled_serial', '_doubled')
"""

from __future__ import annotations

import types

from numba import njit


def parallel_and_serial(body, cache=True):
    """(parallel, serial) numba dispatchers of the Python function ``body``.

    The serial one is compiled from a copy of ``body`` named ``<name>_serial``: numba's on-disk cache is keyed on
    the function's qualified name and source line, not on the ``parallel`` option, so the two need distinct names.
    """
    serial = types.FunctionType(
        body.__code__, body.__globals__, body.__name__ + "_serial", body.__defaults__, body.__closure__
    )
    serial.__qualname__ = body.__qualname__ + "_serial"
    serial.__doc__ = f":func:`{body.__name__}` on one thread (the same sums in the same order: bit-identical)."
    return njit(cache=cache, parallel=True)(body), njit(cache=cache)(serial)
