"""Compiled per-frame kernels: numba's ``njit`` with the options every coach_live kernel shares.

A live frame passes through a dozen small steps (a DTW column, a SPRING column, extremum runs,
event columns, a spline knot ...) whose arrays are tens to hundreds of numbers long.  As numpy
calls each step costs microseconds of call overhead; compiled, each is one call.  numba compiles
plain Python loops over numpy arrays, so the kernels read as the algorithms they implement.

Options, and why:
- ``cache=True``: the machine code is written next to the module (or numba's user cache when
  that is read-only) and loaded by later processes, so an engine process starts in well under a
  second instead of compiling again.
- ``nogil=True``: a kernel never holds the GIL, so the engine's socket threads keep running.
- ``error_model="numpy"``: division by zero gives inf/NaN as numpy does (no Python exception
  check in the inner loops).
- no ``fastmath``: IEEE arithmetic in the written order, so the kernels agree with their numpy
  references to rounding and stay deterministic.

``NUMBA_DISABLE_JIT=1`` runs every kernel as plain Python (for a debugger).

Developers: numba drops a cached kernel when *its own* file changes, not when a kernel it calls
from another file does (reps' kernels build in align's cost kernel, the comparator's input step
the normaliser's and the spline's).  After editing a kernel, delete
``coach_live/**/__pycache__/*.nb[ic]`` or run with ``NUMBA_CACHE_DIR`` set to a fresh folder.
An install or upgrade rewrites every file, so users never run stale code.
"""

from __future__ import annotations

from typing import Callable, TypeVar

import numba

F = TypeVar("F", bound=Callable)


def kernel(fn: F) -> F:
    """Compile ``fn`` as a coach_live kernel (see the module docstring for the options)."""
    return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)
