"""Ocean current models: none, constant, and first-order Gauss-Markov (Fossen 2011, §8.3).

The current is uniform over the formation's area and expressed in the earth frame, ``(2, B, 1)`` (m/s).
It is updated once per control step and held over the step, so the relative-velocity model of
``vehicle.py`` (constant irrotational current, Fossen's Property 8.1) holds exactly inside each step.

Gauss-Markov: each horizontal component is ``mean + w`` with ``w' = -w / tau_c + white noise``, discretised
exactly: ``w_{k+1} = a w_k + sigma sqrt(1 - a^2) n_k``, ``a = exp(-dt / tau_c)``, ``n_k ~ N(0, 1)`` and
``w_0`` drawn from the stationary law N(0, sigma^2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import rng

__all__ = ["CURRENT_MODELS", "CurrentModel"]

CURRENT_MODELS = ("none", "constant", "gauss_markov")


@dataclass(frozen=True)
class CurrentModel:
    """Resolved current settings: speed (m/s), direction (rad, None = random per episode), sigma (m/s),
    tau (s) and the control period dt (s)."""

    kind: str
    speed: float
    direction: float | None
    sigma: float
    tau: float
    dt: float

    @property
    def active(self) -> bool:
        return self.kind != "none"

    def initial(self, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean current (2, B, 1) and initial fluctuation (2, B, 1) for the copies with ``keys`` (B,)."""
        b = keys.shape[0]
        if self.direction is None:
            angle = 2.0 * math.pi * rng.uniform(keys, 0, rng.STREAMS["current"], (1,))[:, 0]
        else:
            angle = np.full(b, float(self.direction))
        mean = np.stack([self.speed * np.cos(angle), self.speed * np.sin(angle)])[:, :, None]
        w = np.zeros((2, b, 1))
        if self.kind == "gauss_markov":
            w = self.sigma * rng.normal(keys, 1, rng.STREAMS["current"], (2,)).T[:, :, None]
        return mean, w

    def advance(self, w: np.ndarray, keys: np.ndarray, step: np.ndarray) -> np.ndarray:
        """Fluctuation after one control step (only the Gauss-Markov model moves)."""
        if self.kind != "gauss_markov":
            return w
        a = math.exp(-self.dt / self.tau)
        noise = rng.normal(keys, step + 2, rng.STREAMS["current"], (2,)).T[:, :, None]
        return a * w + (self.sigma * math.sqrt(1.0 - a * a)) * noise
