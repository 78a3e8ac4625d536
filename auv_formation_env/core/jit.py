"""The core's one compilation policy: numba ``njit`` with an on-disk cache and NumPy's float semantics.

Every kernel of the core is decorated with :func:`njit` (or :func:`njit_parallel` for the loops over
copies of a batched env). With ``NUMBA_DISABLE_JIT=1`` in the environment numba returns the plain Python
functions, so the same code runs uncompiled (slowly) under a debugger or a coverage tool.

* ``cache=True``: compiled machine code is stored next to the sources (``__pycache__``) and reused by later
  processes, so only the first start after an install or an edit pays for compilation.
* ``error_model="numpy"``: a division by zero gives inf/NaN as in NumPy instead of raising.
* no ``fastmath``: results are IEEE-exact and reproducible bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numba

__all__ = ["njit", "njit_parallel", "prange"]

prange = numba.prange

_OPTIONS: dict[str, Any] = {"cache": True, "error_model": "numpy", "nogil": True}


def njit(fn: Callable) -> Callable:
    """Compile ``fn`` for the CPU, cached, single-threaded."""
    return numba.njit(**_OPTIONS)(fn)


def njit_parallel(fn: Callable) -> Callable:
    """Compile ``fn`` with ``prange`` loops spread over numba's thread pool."""
    return numba.njit(parallel=True, **_OPTIONS)(fn)
