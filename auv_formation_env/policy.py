"""The interface every benchmarked policy shares: classical controllers, SB3 agents and user policies.

A policy acts on a whole fleet at once. Subclasses implement :meth:`FleetPolicy.act`; the two calling
conventions come from here:

* PettingZoo parallel loop: ``actions = policy(observations, infos)`` with dicts keyed by agent;
* SB3 style: ``actions, state = policy.predict(observation, info=infos)`` with an ``(N, D)`` array (returns
  ``(N, A)``) or a dict (returns a dict).

A policy also says what it can run on: :meth:`FleetPolicy.can_run` ``(config) -> (ok, reason)`` and the
:attr:`FleetPolicy.capabilities` it is built from (action modes, neighbour slots, actuator envelopes, fleet
sizes). The leaderboard records the reason of a ``False`` as the cell's ``skipped`` reason.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["ANY", "FleetPolicy"]

#: a capability value meaning "no restriction"
ANY = "any"


class FleetPolicy:
    """Base class: ``agents`` (names in order), ``reset(seed)`` and ``act(obs, infos, deterministic)``."""

    agents: list[str]
    #: what the policy can run on: ``action_modes`` (tuple of names or ANY), ``min_neighbor_slots`` (int: the
    #: observation must offer at least that many neighbour slots), ``actuator_envelopes`` (ANY: actions are
    #: converted through the physical force), ``fleet_sizes`` ((min, max or None)). Subclasses override.
    capabilities: dict[str, Any] = {"action_modes": ANY, "min_neighbor_slots": 0, "actuator_envelopes": ANY,
                                    "fleet_sizes": (1, None)}

    def can_run(self, config: Any) -> tuple[bool, str]:
        """``(True, "")`` if the policy can act in ``config`` (an ``EnvConfig``), else ``(False, why)``; the
        default checks :attr:`capabilities`."""
        return capabilities_allow(self.capabilities, config)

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


def capabilities_allow(caps: dict[str, Any], config: Any) -> tuple[bool, str]:
    """``(ok, reason)``: does an ``EnvConfig`` fall inside the capabilities ``caps`` (see FleetPolicy)?"""
    modes = caps.get("action_modes", ANY)
    if modes != ANY and config.action_mode not in modes:
        return False, (f"action_mode={config.action_mode!r} is not supported (this policy runs on action_mode "
                       f"{', '.join(map(repr, modes))})")
    slots = int(caps.get("min_neighbor_slots", 0))
    if config.n_neighbors_observed < slots:
        return False, (f"the observation offers {config.n_neighbors_observed} neighbour slot(s) (n_neighbors="
                       f"{config.n_neighbors}) but this policy reads {slots}; use n_neighbors >= {slots}")
    low, high = caps.get("fleet_sizes", (1, None))
    if config.n_agents < low or (high is not None and config.n_agents > high):
        return False, f"n_agents={config.n_agents} is outside this policy's fleet sizes {low}..{high or 'any'}"
    return True, ""
