"""Rendezvous under lossy acoustics: the vehicles meet at one point, each knowing the others only from the
acoustic messages it has heard (the channel's range, delay and packet loss apply; configure them, e.g.
``packet_loss=0.3``).

Each vehicle aims at its *heard centroid*: the mean of its own position and the last known positions of the
vehicles with a valid message. Per agent and step:

* observation (``obs_dim = 7``, onboard navigation and heard messages only): 0:2 the heard centroid relative
  to the vehicle in its body frame / 20 m; 2:5 its body velocity u, v, r / (2, 1, 0.5); 5 the fraction of
  the other vehicles heard; 6 the mean age of the valid messages / 10 s (clipped to +-10);
* reward: ``-d / (d + scale)`` with ``d`` the vehicle's distance to the fleet's true centroid (m), plus the
  default collision and effort terms (reward is computed by the env, so it may use the truth);
* termination (the whole fleet): every vehicle within ``meet_radius`` of the true centroid (the fleet met),
  added to the default termination;
* infos: ``rendezvous_distance`` (m, to the true centroid) and ``heard_fraction``.
"""

from __future__ import annotations

import numpy as np

from ..core.task import AGE_SCALE, OBS_CLIP, POS_SCALE, VEL_SCALE
from ..task import Task, TaskView

__all__ = ["RendezvousTask", "heard_centroid"]

_VALID, _AGE, _X, _Y = 0, 1, 4, 5  # columns of TaskView.messages


def heard_centroid(s: TaskView) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per vehicle (B, N, 2) the mean of its own position and the heard positions of valid messages, the
    fraction (B, N) of the other vehicles heard, and the mean age (B, N) of those messages (s; 0 if none)."""
    m = s.messages  # (B, N receiver, N sender, 10)
    n = s.n_agents
    valid = m[..., _VALID] > 0.5
    valid &= ~np.eye(n, dtype=bool)  # a vehicle's own slot is not a message
    count = valid.sum(axis=2)
    heard = np.where(valid[..., None], m[..., [_X, _Y]], 0.0).sum(axis=2)
    centroid = (s.eta[..., :2] + heard) / (1 + count)[..., None]
    age = np.where(valid, m[..., _AGE], 0.0).sum(axis=2) / np.maximum(count, 1)
    return centroid, count / max(n - 1, 1), age


class RendezvousTask(Task):
    """Meet at one point using only heard messages (module docstring).

    ``scale`` (m) of the distance cost, ``meet_radius`` (m) of the success termination.
    """

    obs_dim = 7

    def __init__(self, scale: float = 10.0, meet_radius: float = 10.0) -> None:
        for name, value in (("scale", scale), ("meet_radius", meet_radius)):
            if not (isinstance(value, (int, float)) and not isinstance(value, bool) and 0 < value < np.inf):
                raise ValueError(f"RendezvousTask {name} must be a positive finite number, got {value!r}")
        self.scale, self.meet_radius = float(scale), float(meet_radius)

    @staticmethod
    def _true_distance(s: TaskView) -> np.ndarray:
        xy = s.eta[..., :2]
        return np.linalg.norm(xy - xy.mean(axis=1, keepdims=True), axis=-1)

    def observation(self, s: TaskView) -> np.ndarray:
        centroid, fraction, age = heard_centroid(s)
        rel = centroid - s.eta[..., :2]
        c, si = np.cos(s.eta[..., 2]), np.sin(s.eta[..., 2])
        body = np.stack([c * rel[..., 0] + si * rel[..., 1], c * rel[..., 1] - si * rel[..., 0]], axis=-1)
        obs = np.concatenate([body / POS_SCALE, s.nu / np.asarray(VEL_SCALE), fraction[..., None],
                              age[..., None] / AGE_SCALE], axis=-1)
        return np.clip(obs, -OBS_CLIP, OBS_CLIP)

    def reward(self, s: TaskView) -> np.ndarray:
        d = self._true_distance(s)
        return -d / (d + self.scale) + s.terms["collision"] + s.terms["effort"]

    def done(self, s: TaskView) -> np.ndarray:
        return (self._true_distance(s) < self.meet_radius).all(axis=1)

    def info(self, s: TaskView) -> dict[str, np.ndarray]:
        return {"rendezvous_distance": self._true_distance(s), "heard_fraction": heard_centroid(s)[1]}
