"""Single-agent Gymnasium view of the whole fleet (a centralised controller / baseline for MARL).

``CentralizedAUVFormationEnv(**config)``: observation = the N per-agent observations concatenated
``(N * D,)``, action = the N actions concatenated ``(N * A,)``, reward = the mean of the agents' rewards.
The episode ends when the fleet's does (termination or ``max_cycles`` truncation). ``reset(seed=s)``
gives exactly the episode of the PettingZoo env reset with seed ``s``; ``reset()`` continues the seed's
episode sequence. ``options={"eta": (N, 3), "nu": (N, 3)}`` fixes the initial poses / velocities.

``info`` is flat, like the env's: the fleet means of the weighted reward terms (``reward_<term>``, e.g.
``reward_tracking``; until 0.2.5 nested in a ``reward_terms`` dict), the per-agent rewards
(``agent_rewards``), the mean position and formation errors (m) and the reasons for an ending
(``collision``, ``diverged``, ``nonfinite``).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np

from auv_formation_env.auv_formation.auv_formation import (
    check_real,
    check_reset_option_keys,
    step_core,
    validate_seed,
)
from auv_formation_env.config import EnvConfig, make_config
from auv_formation_env.core.sim import FormationSim
from auv_formation_env.core.task import observation_dim

__all__ = ["CentralizedAUVFormationEnv"]


class CentralizedAUVFormationEnv(gymnasium.Env):
    """The N-AUV formation as one Gymnasium agent acting for the whole fleet."""

    metadata = {"render_modes": [], "render_fps": 10}

    def __init__(self, config: EnvConfig | None = None, **kwargs: Any) -> None:
        self.config = make_config(**kwargs) if config is None else config.replace(**kwargs)
        if self.config.render_mode is not None:
            raise ValueError("render_mode is not supported by the centralised env; use the PettingZoo env")
        self.render_mode = None
        c = self.config
        self.n_agents = c.n_agents
        self.agents = [f"auv_{i}" for i in range(c.n_agents)]
        d = observation_dim(c.n_neighbors_observed)
        self.observation_space = gymnasium.spaces.Box(-10.0, 10.0, (c.n_agents * d,), np.float32)
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (c.n_agents * c.action_dim,), np.float32)
        self._sim = FormationSim(c, 1)
        self._done = True

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        eta = nu = None  # every argument is checked before anything changes
        if options:
            check_reset_option_keys(options)
            eta, nu = (self._pose_option(options, key) for key in ("eta", "nu"))
        if seed is not None:
            seed = validate_seed(seed)
        super().reset(seed=seed)
        seeds = None if seed is None else np.array([int(seed)], dtype=np.uint64)
        out = self._sim.reset(seeds=seeds, eta=eta, nu=nu)
        self._done = False
        return out["obs"][0].reshape(-1).astype(np.float32), self._info(out)

    def _pose_option(self, options: dict, key: str) -> np.ndarray | None:
        """``options[key]`` as a finite (N, 3) array (None if absent), checked like the PettingZoo env's."""
        value = options.get(key)
        if value is None:
            return None
        shape = (self.n_agents, 3)
        check_real(value, f"options[{key!r}]", str(shape))
        arr = np.asarray(value, dtype=float)
        if arr.shape != shape or not np.all(np.isfinite(arr)) or np.any(np.abs(arr) > 1e7):
            raise ValueError(f"options[{key!r}] must be a finite array of shape {shape} with entries within +-1e7, "
                             f"got shape {arr.shape}")
        return arr

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self._done:
            raise RuntimeError("step() called on a finished episode: call reset() first")
        c = self.config
        check_real(action, "action", str(self.action_space.shape))
        a = np.asarray(action, dtype=np.float64)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {a.shape}")
        a = a.reshape(1, c.n_agents, c.action_dim)
        out = step_core(self._sim, a, self.agents)  # a NaN or inf: refused by the core before any change, named
        terminated = bool(out["terminated"][0])
        truncated = bool(out["truncated"][0])
        self._done = terminated or truncated
        reward = float(np.mean(out["reward"][0]))
        return out["obs"][0].reshape(-1).astype(np.float32), reward, terminated, truncated, self._info(out)

    @staticmethod
    def _info(out: dict[str, np.ndarray]) -> dict[str, Any]:
        return {
            **{f"reward_{k}": float(np.mean(v[0])) for k, v in out["terms"].items()},
            "agent_rewards": np.array(out["reward"][0], dtype=np.float64),
            "pos_error": float(np.mean(out["pos_error"][0])),
            "formation_error": float(np.mean(out["formation_error"][0])),
            "collision": bool(np.any(out["collision"][0])),
            "diverged": bool(out["diverged"][0]),
            "nonfinite": bool(out["nonfinite"][0]),
        }

    def render(self) -> None:
        return None
