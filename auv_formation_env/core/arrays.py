"""Small array helpers of the core: pairwise planar distances, and reductions over a short last axis
(the agents axis), which NumPy's ``reduce`` handles slowly.

``a.sum(axis=-1)`` on a (1024, 3, 3) array costs ~35 us, mostly per-row overhead; adding the N slices
costs ~10 us for N = 3. Above ``_UNROLL`` the plain reduction is used.
"""

from __future__ import annotations

import numpy as np

__all__ = ["max_last", "min_last", "pairwise_sq_dist", "sum_last"]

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


def pairwise_sq_dist(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Squared planar distances (..., N, N) between the points (x, y), each (..., N).

    Callers take ``np.sqrt`` themselves where they need distances (``np.hypot`` is ~9x slower).
    """
    dx = x[..., :, None] - x[..., None, :]
    dy = y[..., :, None] - y[..., None, :]
    return dx * dx + dy * dy
