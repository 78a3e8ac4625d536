"""Reductions over a short last axis (the agents axis), which NumPy's ``reduce`` handles slowly.

``a.sum(axis=-1)`` on a (1024, 3, 3) array costs ~35 us, mostly per-row overhead; adding the N slices
costs ~10 us for N = 3. Above ``_UNROLL`` the plain reduction is used.
"""

from __future__ import annotations

import numpy as np

__all__ = ["max_last", "min_last", "sum_last"]

_UNROLL = 8


def _fold(a: np.ndarray, op: np.ufunc, reduce_name: str) -> np.ndarray:
    n = a.shape[-1]
    if n == 0 or n > _UNROLL:
        return getattr(a, reduce_name)(axis=-1)
    out = a[..., 0].copy()
    for k in range(1, n):
        op(out, a[..., k], out=out)
    return out


def sum_last(a: np.ndarray) -> np.ndarray:
    """Sum over the last axis."""
    return _fold(a, np.add, "sum")


def min_last(a: np.ndarray) -> np.ndarray:
    """Minimum over the last axis (NaN propagates)."""
    return _fold(a, np.minimum, "min")


def max_last(a: np.ndarray) -> np.ndarray:
    """Maximum over the last axis (NaN propagates)."""
    return _fold(a, np.maximum, "max")
