"""Escort with a keep-out zone: the fleet keeps its formation ahead of an escorted vessel and never enters
the disc of radius ``keep_out`` around it.

The vessel sails ``lag`` metres behind the formation's reference centre, along the path's tangent, so it
moves with the formation's reference at the leader's speed U_0. A vehicle that falls behind its slot (by
stopping, or by drifting back) is caught up by the vessel. Per agent and step:

* reward: the default reward minus ``weight * c``, ``c = clip(1 - d / keep_out, 0, 1)``, with ``d`` the
  vehicle's distance to the vessel (m): 0 outside the disc, 1 at its centre;
* termination (the whole fleet): any vehicle inside the disc (``d < keep_out``), added to the default
  termination;
* observation: the default observation, then the vessel's position relative to the vehicle in its body
  frame / 20 m (clipped to +-10): ``obs_dim = 18 + 8 K + 2``;
* infos: ``escort_distance`` (m) and ``keep_out_breach`` (bool).
"""

from __future__ import annotations

import numpy as np

from ..core.task import OBS_CLIP, POS_SCALE, observation_dim
from ..task import Task, TaskView

__all__ = ["EscortTask", "vessel_position"]


def vessel_position(s: TaskView, lag: float) -> np.ndarray:
    """(B, 2) earth-frame position of the escorted vessel: ``lag`` m behind the formation's reference centre.

    Each slot's reference eta_d = p(theta_i) + R(psi_t) l_i (Eq. 20, l_i in the path frame; psi_t the path
    tangent, psi_d = psi_t + l_i[2]) gives the path point p(theta_i) = eta_d[:2] - R(psi_t) l_i[:2]; the centre
    is their mean, and the tangent their circular mean.
    """
    eta_d, off = s.eta_d, s.offsets
    psi_t = eta_d[..., 2] - off[:, 2]  # (B, N)
    c, si = np.cos(psi_t), np.sin(psi_t)
    px = eta_d[..., 0] - (c * off[:, 0] - si * off[:, 1])
    py = eta_d[..., 1] - (si * off[:, 0] + c * off[:, 1])
    heading = np.arctan2(si.mean(axis=1), c.mean(axis=1))
    return np.stack([px.mean(axis=1) - lag * np.cos(heading), py.mean(axis=1) - lag * np.sin(heading)], axis=1)


class EscortTask(Task):
    """Keep formation ahead of an escorted vessel, outside its keep-out disc (module docstring).

    ``n_neighbors``: the env's neighbour slots K (the observation is the default one plus two entries);
    ``keep_out`` (m) the disc's radius; ``lag`` (m) how far behind the reference centre the vessel sails;
    ``weight`` the penalty weight of a full breach.
    """

    def __init__(self, n_neighbors: int = 3, keep_out: float = 10.0, lag: float = 20.0, weight: float = 5.0) -> None:
        for name, value in (("keep_out", keep_out), ("lag", lag), ("weight", weight)):
            if not (isinstance(value, (int, float)) and not isinstance(value, bool) and 0 < value < np.inf):
                raise ValueError(f"EscortTask {name} must be a positive finite number, got {value!r}")
        self.keep_out, self.lag, self.weight = float(keep_out), float(lag), float(weight)
        self.obs_dim = observation_dim(n_neighbors) + 2
        self._last: tuple[TaskView | None, np.ndarray, np.ndarray] = (None, np.zeros(0), np.zeros(0))

    def _distance(self, s: TaskView) -> tuple[np.ndarray, np.ndarray]:
        """(B, N, 2) vessel minus vehicle position (m) and (B, N) its norm; computed once per view (the env
        hands every method of one step the same view)."""
        if self._last[0] is not s:
            rel = vessel_position(s, self.lag)[:, None, :] - s.eta[..., :2]
            self._last = (s, rel, np.hypot(rel[..., 0], rel[..., 1]))
        return self._last[1], self._last[2]

    def observation(self, s: TaskView) -> np.ndarray:
        rel, _ = self._distance(s)
        c, si = np.cos(s.eta[..., 2]), np.sin(s.eta[..., 2])
        body = np.stack([c * rel[..., 0] + si * rel[..., 1], c * rel[..., 1] - si * rel[..., 0]], axis=-1)
        return np.concatenate([s.obs, np.clip(body / POS_SCALE, -OBS_CLIP, OBS_CLIP)], axis=-1)

    def reward(self, s: TaskView) -> np.ndarray:
        _, d = self._distance(s)
        return s.reward - self.weight * np.clip(1.0 - d / self.keep_out, 0.0, 1.0)

    def done(self, s: TaskView) -> np.ndarray:
        _, d = self._distance(s)
        return (d < self.keep_out).any(axis=1)

    def info(self, s: TaskView) -> dict[str, np.ndarray]:
        _, d = self._distance(s)
        return {"escort_distance": d, "keep_out_breach": d < self.keep_out}
