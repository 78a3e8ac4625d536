"""Reward: a weighted sum of bounded, named costs per agent and step.

Each cost c_k lies in [0, 1]; the reward is ``r = -sum_k w_k c_k``, so ``r`` is in ``[-sum_k w_k, 0]``::

    tracking   e / (e + tracking_scale)            e = |p - p_d| (m), own slot
    heading    (1 - cos(psi - psi_d)) / 2
    formation  f / (f + formation_scale)           f = mean_j |(p_i - p_j) - (p_d,i - p_d,j)| (m)
    effort     mean_j a_j^2                         normalised applied action
    rate       mean_j ((a_j - a_j,prev) / 2)^2
    collision  1 if the nearest vehicle is closer than safety_radius, else 0

A user ``reward_fn(terms) -> (B, N)`` replaces the sum; ``terms`` holds the costs above (``cost_*``)
and the raw quantities (``pos_error``, ``heading_error``, ``formation_error``, ``min_distance``,
``action``, ``prev_action``), all batched ``(B, N, ...)``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np

from .arrays import sum_last

__all__ = ["reward_costs", "total_reward"]


def reward_costs(
    pos_error: np.ndarray,
    heading_error: np.ndarray,
    formation_error: np.ndarray,
    action: np.ndarray,
    prev_action: np.ndarray,
    collision: np.ndarray,
    tracking_scale: float,
    formation_scale: float,
    cos_heading_error: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Named costs, each (B, N) in [0, 1]; ``cos_heading_error`` may be passed if already computed."""
    che = np.cos(heading_error) if cos_heading_error is None else cos_heading_error
    return {
        "tracking": pos_error / (pos_error + tracking_scale),
        "heading": 0.5 * (1.0 - che),
        "formation": formation_error / (formation_error + formation_scale),
        "effort": sum_last(action * action) * (1.0 / action.shape[-1]),
        "rate": sum_last(np.square(action - prev_action)) * (0.25 / action.shape[-1]),
        "collision": collision.astype(float),
    }


def total_reward(
    costs: Mapping[str, np.ndarray],
    weights: Mapping[str, float],
    reward_fn: Callable | None = None,
    raw: Mapping[str, np.ndarray] | None = None,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Reward (B, N) and its weighted terms ``{name: -w c}``; ``reward_fn`` overrides the sum."""
    terms = {name: -weights.get(name, 0.0) * c for name, c in costs.items()}
    if reward_fn is None:
        return sum(terms.values()), terms
    ctx = {f"cost_{k}": v for k, v in costs.items()}
    ctx.update(raw or {})
    r = np.asarray(reward_fn(ctx), dtype=float)
    ref = next(iter(costs.values()))
    if r.shape != ref.shape or not np.all(np.isfinite(r)):
        raise ValueError(f"reward_fn must return a finite array of shape {ref.shape} (batch, agents)")
    return r, terms
