"""Batched ``auv_formation_v0``: B copies of the fleet stepped together on the same core.

``AUVFormationVectorEnv(num_envs=B, **config)`` takes the same keywords as the PettingZoo env. Arrays
are ``(B, N, ...)``::

    obs, infos = venv.reset(seed=0)                  # obs (B, N, D) float32; copy b seeded seed + b
    obs, rew, term, trunc, infos = venv.step(actions)  # actions (B, N, A); rew/term/trunc (B, N)

Copies that end are reset in the same call (same-step auto-reset, as SB3 expects): ``obs`` then holds
the new episode's first observation, ``infos["final_obs"]`` (B, N, D) the last observation of the
finished episode where ``infos["_final"]`` (B,) is True, and ``infos["final_info"]`` the finished
episode's info arrays. Copy b with seed s follows exactly the trajectory a single env reset with seed s
follows (its k-th auto-reset equals the single env's k-th plain ``reset()``).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np

from .auv_formation.auv_formation import validate_actions
from .config import EnvConfig, make_config
from .core.sim import FormationSim
from .core.task import observation_dim

__all__ = ["INFO_ARRAYS", "AUVFormationVectorEnv"]

INFO_ARRAYS = (
    "eta", "nu", "eta_d", "eta_d_dot", "eta_d_ddot", "theta", "theta_dot", "theta_ddot", "tau", "action",
    "pos_error", "heading_error", "formation_error", "consensus_error", "n_heard", "collision",
    "min_distance", "t", "terminated", "truncated", "diverged", "nonfinite",
)


class AUVFormationVectorEnv:
    """B vectorised copies of the AUV formation environment (no PettingZoo dicts, arrays only)."""

    def __init__(self, num_envs: int = 1, config: EnvConfig | None = None, **kwargs: Any) -> None:
        self.config = make_config(**kwargs) if config is None else config.replace(**kwargs)
        if self.config.render_mode is not None:
            raise ValueError("render_mode is not supported by the vector env; use the PettingZoo env")
        self.sim = FormationSim(self.config, num_envs)
        self.num_envs = self.sim.B
        self.n_agents = self.config.n_agents
        self.agents = [f"auv_{i}" for i in range(self.n_agents)]
        dim = observation_dim(self.config.n_neighbors_observed)
        self.single_observation_space = gymnasium.spaces.Box(-10.0, 10.0, (dim,), np.float32)
        self.single_action_space = gymnasium.spaces.Box(-1.0, 1.0, (self.config.action_dim,), np.float32)
        self._seeded = False

    def reset(self, seed: int | list[int] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every copy; an int seed s gives copy b the seed s + b, a list gives one per copy."""
        seeds = None
        if seed is not None:
            seeds = np.asarray(seed, dtype=np.int64)
            seeds = seeds + np.arange(self.num_envs) if seeds.ndim == 0 else seeds
            if seeds.shape != (self.num_envs,) or np.any(seeds < 0):
                raise ValueError(f"seed must be a non-negative int or {self.num_envs} non-negative ints")
            seeds = seeds.astype(np.uint64)
        out = self.sim.reset(seeds=seeds)
        return out["obs"].copy(), self._infos(out)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        a = np.asarray(actions, dtype=np.float64)
        if a.ndim != 3 or a.shape[0] != self.num_envs:
            raise ValueError(
                f"actions must have shape ({self.num_envs}, {self.n_agents}, {self.config.action_dim}), "
                f"got {a.shape}"
            )
        validate_actions(a, self.agents, self.config.action_dim)
        out = self.sim.step(a)
        rewards = out["reward"].copy()
        term = np.repeat(out["terminated"][:, None], self.n_agents, axis=1)
        trunc = np.repeat(out["truncated"][:, None], self.n_agents, axis=1)
        infos = self._infos(out)
        done = out["terminated"] | out["truncated"]  # a fresh array: the reset below changes out in place
        infos["_final"] = done
        if done.any():
            infos["final_obs"] = out["obs"].copy()
            infos["final_info"] = {k: v for k, v in infos.items() if k != "_final"}
            fresh = self._infos(self.sim.reset(mask=done))
            infos = {**_merge(fresh, infos, done), "_final": done, "final_obs": infos["final_obs"],
                     "final_info": infos["final_info"]}
            obs = np.where(done[:, None, None], self.sim.out["obs"], infos["final_obs"])
        else:
            obs = out["obs"].copy()
        return obs, rewards, term, trunc, infos

    def _infos(self, out: dict[str, np.ndarray]) -> dict[str, Any]:
        infos: dict[str, Any] = {k: np.array(out[k], copy=True) for k in INFO_ARRAYS}
        infos["reward_terms"] = {k: np.array(v, copy=True) for k, v in out["terms"].items()}
        infos["messages"] = self.sim.channel.messages(out["t"], self.config.message_timeout)
        infos["formation_offset"] = self.sim.offsets.copy()
        infos["truth"] = {
            "payload_mass": out["truth_payload"].copy(),
            "current": out["truth_current"].copy(),
            "theta_leader": out["truth_theta0"].copy(),
        }
        return infos

    def close(self) -> None:
        """Nothing to release; present for API symmetry."""


def _merge(fresh: dict, old: dict, done: np.ndarray) -> dict:
    """Per-copy merge: copies in ``done`` take ``fresh`` (the new episode), the others keep ``old``."""
    merged: dict[str, Any] = {}
    for k, v in fresh.items():
        if isinstance(v, dict):
            merged[k] = _merge(v, old[k], done)
        elif k == "formation_offset":
            merged[k] = v
        else:
            merged[k] = np.where(_expand(done, v.ndim), v, old[k])
    return merged


def _expand(mask: np.ndarray, ndim: int) -> np.ndarray:
    return mask.reshape(mask.shape + (1,) * (ndim - 1))
