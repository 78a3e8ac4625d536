"""Ocean current models: none, constant, and first-order Gauss-Markov (Fossen 2011, §8.3).

The current is uniform over the formation's area and expressed in the earth frame, (2,) per copy (m/s).
It is updated once per control step and held over the step, so the relative-velocity model of
``vehicle.py`` (constant irrotational current, Fossen's Property 8.1) holds exactly inside each step.

Gauss-Markov: each horizontal component is ``mean + w`` with ``w' = -w / tau_c + white noise``, discretised
exactly: ``w_{k+1} = a w_k + sigma sqrt(1 - a^2) n_k``, ``a = exp(-dt / tau_c)``, ``n_k ~ N(0, 1)`` and
``w_0`` drawn from the stationary law N(0, sigma^2). The mean has the configured speed and direction
(uniform random per episode when no direction is given). Draws are counter-based (``core.rng``): the
direction at (step 0, index 0), w_0 at step 1 and n_k at step k + 2 of the "current" stream.
"""

from __future__ import annotations

import math

from . import rng
from .jit import njit

__all__ = ["CURRENT_MODELS", "advance_fluctuation", "initial_current"]

CURRENT_MODELS = ("none", "constant", "gauss_markov")
_STREAM = rng.STREAMS["current"]


@njit
def initial_current(key, speed: float, direction: float, sigma: float, gauss_markov: bool, mean, w) -> None:
    """Mean current (2,) and initial fluctuation (2,) of one copy; ``direction`` NaN draws it (rad)."""
    angle = direction
    if angle != angle:
        angle = 2.0 * math.pi * rng.uniform_at(key, 0, _STREAM, 0)
    mean[0] = speed * math.cos(angle)
    mean[1] = speed * math.sin(angle)
    for c in range(2):
        w[c] = sigma * rng.normal_at(key, 1, _STREAM, c, 2) if gauss_markov else 0.0


@njit
def advance_fluctuation(key, step: int, a: float, b: float, w) -> None:
    """w <- a w + b n_k with b = sigma sqrt(1 - a^2), n_k the normals of control step ``step``."""
    for c in range(2):
        w[c] = a * w[c] + b * rng.normal_at(key, step + 2, _STREAM, c, 2)
