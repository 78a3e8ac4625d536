"""The interface every benchmarked policy shares: classical controllers, SB3 agents and user policies.

A policy acts on a whole fleet at once. Subclasses implement :meth:`FleetPolicy.act`; the two calling
conventions come from here:

* PettingZoo parallel loop: ``actions = policy(observations, infos)`` with dicts keyed by agent;
* SB3 style: ``actions, state = policy.predict(observation, info=infos)`` with an ``(N, D)`` array (returns
  ``(N, A)``) or a dict (returns a dict).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["FleetPolicy"]


class FleetPolicy:
    """Base class: ``agents`` (names in order), ``reset(seed)`` and ``act(obs, infos, deterministic)``."""

    agents: list[str]

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode (clear any internal state)."""

    def act(self, observation: np.ndarray | None, infos: dict | None, deterministic: bool = True) -> np.ndarray:
        """Actions ``(N, A)`` from the stacked observations ``(N, D)`` (or None) and the env's infos dict."""
        raise NotImplementedError

    def _stack(self, observations: dict) -> np.ndarray:
        missing = [ag for ag in self.agents if ag not in observations]
        if missing:
            raise ValueError(f"{type(self).__name__}: observations lack agent(s) {missing}")
        return np.stack([np.asarray(observations[ag]) for ag in self.agents])

    def __call__(self, observations: dict | None, infos: dict | None = None) -> dict[str, np.ndarray]:
        """PettingZoo parallel API: ``{agent: action}``."""
        obs = None if observations is None else self._stack(observations)
        a = self.act(obs, infos, deterministic=True)
        return {ag: a[i] for i, ag in enumerate(self.agents)}

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
        info: dict | None = None,
    ) -> tuple[Any, Any]:
        """SB3-style ``(actions, state)``; ``info`` is the env's infos dict (classical controllers need it)."""
        if episode_start is not None and np.any(episode_start):
            self.reset()
        if isinstance(observation, dict):
            return self(observation, info), state
        obs = None if observation is None else np.asarray(observation)
        return self.act(obs, info, deterministic), state
