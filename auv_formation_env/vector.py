"""Batched ``auv_formation_v0``: B copies of the fleet stepped together on the same compiled core.

``AUVFormationVectorEnv(num_envs=B, **config)`` takes the same keywords as the PettingZoo env, ``task=``
(a user ``auv_formation_env.Task``; ``single_observation_space`` follows its ``obs_dim``) included. Arrays
are ``(B, N, ...)``::

    obs, infos = venv.reset(seed=0)                  # obs (B, N, D) float32; copy b seeded seed + b
    obs, rew, term, trunc, infos = venv.step(actions)  # actions (B, N, A); rew/term/trunc (B, N)

``infos`` holds every field of ``core.info.INFO_FIELDS`` as a (B, N, ...) array (``t`` (B,)), plus
``terminated``, ``truncated``, ``diverged`` and ``nonfinite`` (B,). Copies that end are reset in the same
call (same-step auto-reset, as SB3 expects): ``obs`` then holds the new episode's first observation,
``infos["final_obs"]`` (B, N, D) the last observation of the finished episode where ``infos["_final"]``
(B,) is True, and ``infos["final_info"]`` the finished episode's info arrays. Copy b with seed s follows
exactly the trajectory a single env reset with seed s follows (its k-th auto-reset equals the single env's
k-th plain ``reset()``).

A rejected call (a bad action, a failing ``reward_fn`` or task) raises and leaves every copy as it was.

``copy=True`` (default) hands out arrays that the env never writes again while the program holds them:
``obs`` and the packed buffers behind the info arrays are arrays that the simulator renews before each step
instead of copying them afterwards (``FormationSim.renew_outputs``), the flags and the integer and boolean
info fields are copies. Since 0.6.6 a renewal takes the arrays of two steps ago back when nothing outside the
simulator refers to them any more (no name, container, view, buffer, tensor or weak reference: unobservable),
instead of new memory.
``copy=False`` (as in Gymnasium's vector envs) hands out ``obs`` and the info arrays as views of the
simulator's buffers, overwritten by the next ``step``/``reset``; it saves the new buffers. ``final_obs`` and
``final_info`` are copies in either mode (the same-step reset rewrites the buffers they were read from).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np

from .auv_formation.auv_formation import MAX_SEED, REAL_KINDS, check_real, step_core
from .config import EnvConfig, channel_buffer_bytes, make_config
from .core.info import batched_infos
from .core.sim import FormationSim
from .task import Task, bind_task, task_obs_space_bounds

__all__ = ["MAX_VECTOR_BYTES", "AUVFormationVectorEnv"]

MAX_VECTOR_BYTES = 4 * 2**30  # simulator arrays of all copies together
_BYTES_PER_PAIR = 8 * (9 + 10 + 1 + 1)  # table, messages, age, valid per (receiver, sender) pair
_FLAG_KEYS = ("terminated", "truncated", "diverged", "nonfinite")


def simulator_bytes(cfg: EnvConfig, num_envs: int) -> float:
    """Approximate bytes of the simulator's arrays for ``num_envs`` copies (dominated by N^2 terms)."""
    per_copy = channel_buffer_bytes(cfg) + _BYTES_PER_PAIR * cfg.n_agents**2 + 2048 * cfg.n_agents
    return per_copy * num_envs


class AUVFormationVectorEnv:
    """B vectorised copies of the AUV formation environment (no PettingZoo dicts, arrays only)."""

    def __init__(self, num_envs: int = 1, config: EnvConfig | None = None, copy: bool = True,
                 task: Task | None = None, **kwargs: Any) -> None:
        if not isinstance(copy, (bool, np.bool_)):
            raise TypeError(f"copy must be True or False, got {type(copy).__name__} {copy!r}")
        self.copy = bool(copy)
        self.config = make_config(base=config, **kwargs)
        if self.config.render_mode is not None:
            raise ValueError("render_mode is not supported by the vector env; use the PettingZoo env")
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        size = simulator_bytes(self.config, int(num_envs))
        if size > MAX_VECTOR_BYTES:
            raise ValueError(
                f"num_envs = {num_envs} copies of n_agents = {self.config.n_agents} need about {size / 2**30:.1f} GiB "
                f"of simulator arrays (limit {MAX_VECTOR_BYTES / 2**30:g} GiB); lower num_envs to at most "
                f"{int(MAX_VECTOR_BYTES // (size / num_envs))} or n_agents"
            )
        self.task = task
        self.sim = FormationSim(self.config, int(num_envs), task=bind_task(task, self.config))
        self.num_envs = self.sim.B
        self.n_agents = self.config.n_agents
        self.agents = [f"auv_{i}" for i in range(self.n_agents)]
        bound, dim = task_obs_space_bounds(task, self.config)
        self.single_observation_space = gymnasium.spaces.Box(-bound, bound, (dim,), np.float32)
        self.single_action_space = gymnasium.spaces.Box(-1.0, 1.0, (self.config.action_dim,), np.float32)
        self.action_shape = (self.num_envs, self.n_agents, self.config.action_dim)

    def reset(self, seed: int | list[int] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every copy; an int seed s gives copy b the seed s + b, a list gives one per copy."""
        seeds = None if seed is None else self._seeds(seed)
        if self.copy:  # the obs and infos of the last step were handed out as the simulator's arrays
            self.sim.renew_outputs(keep=np.ones(self.num_envs, dtype=bool))
        out = self.sim.reset(seeds=seeds)
        return out["obs"], self._infos(out)

    def _seeds(self, seed: int | list[int]) -> np.ndarray:
        allowed = f"a non-negative int or {self.num_envs} non-negative ints, each <= 2**64 - 1"
        values = [seed] if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool) else seed
        try:
            items = list(values)  # type: ignore[arg-type]
        except TypeError:
            raise TypeError(f"seed must be {allowed}, got {type(seed).__name__} {seed!r}") from None
        if any(isinstance(v, bool) or not isinstance(v, (int, np.integer)) for v in items):
            raise TypeError(f"seed must be {allowed}, got {seed!r}")
        ints = [int(v) for v in items]
        if len(ints) == 1 and not isinstance(seed, (list, tuple, np.ndarray)):
            ints = [ints[0] + b for b in range(self.num_envs)]
        if len(ints) != self.num_envs or any(not 0 <= v <= MAX_SEED for v in ints):
            raise ValueError(f"seed must be {allowed}, got {seed!r}")
        return np.array(ints, dtype=np.uint64)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        if type(actions) is not np.ndarray or actions.dtype.kind not in REAL_KINDS:
            check_real(actions, "actions", str(self.action_shape))
        try:
            a = np.asarray(actions, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"actions must be a numeric array of shape {self.action_shape}, got {actions!r}") from exc
        if a.shape != self.action_shape:
            raise ValueError(f"actions must have shape {self.action_shape} (copies, agents, action), got {a.shape}")
        # copy=True: the step writes its obs and infos into arrays nothing else holds (new ones, or the spares of
        # FormationSim.renew_outputs), handed out as they are (no copy); a NaN or inf action: refused by the core
        # before any change, each copy and agent named
        out = step_core(self.sim, a, self.agents, renew_outputs=self.copy)
        rewards = out["reward"].copy()
        term = _per_agent(out["terminated"], self.n_agents)
        trunc = _per_agent(out["truncated"], self.n_agents)
        infos = self._infos(out)
        done = out["terminated"] | out["truncated"]  # a fresh array: the reset below changes out in place
        infos["_final"] = done
        if done.any():
            final_obs = out["obs"] if self.copy else out["obs"].copy()
            # copy=False: the info arrays are views of buffers that the reset below rewrites
            final_info = {k: v if self.copy else np.array(v) for k, v in infos.items() if k != "_final"}
            if self.copy:  # other arrays with the continuing copies' rows; the reset fills the others
                self.sim.renew_outputs(keep=~done)
            infos = _merge(self._infos(self.sim.reset(mask=done)), infos, done)
            infos.update(_final=done, final_obs=final_obs, final_info=final_info)
            obs = self.sim.out["obs"] if self.copy else np.where(done[:, None, None], self.sim.out["obs"], final_obs)
        else:
            obs = out["obs"]
        return obs, rewards, term, trunc, infos

    def _infos(self, out: dict[str, Any]) -> dict[str, Any]:
        """The infos of ``out``: with ``copy=True`` views of arrays the simulator renewed before writing them
        (``FormationSim.renew_outputs``: it never writes them again), else views of its buffers. The integer
        and boolean fields are new arrays from the simulator's own (contiguous) arrays: converting the packed
        columns gathered one value from every 384-byte row (the infos took 250 us per step at B = 4096, now 120)."""
        typed = {"n_heard": np.array(out["n_heard"]), "collision": np.array(out["collision"]),
                 "leader_access": self.sim.state.cons[..., 0] > 0.0}
        infos = batched_infos(out["info"], out["messages"], self.config.privileged_info, copy=False, typed=typed)
        for k in _FLAG_KEYS:
            infos[k] = np.array(out[k], copy=True)
        infos.update(self.sim.task_info)  # a task's extra infos: new arrays every call
        return infos

    def close(self) -> None:
        """Nothing to release; present for API symmetry."""


def _per_agent(flags: np.ndarray, n_agents: int) -> np.ndarray:
    """(B, N) copies of the per-copy ``flags`` (B,): a flat repeat, reshaped (at B = 4096 half the time of a
    repeat along axis 1, 10 against 23 us)."""
    return np.repeat(flags, n_agents).reshape(flags.shape[0], n_agents)


def _merge(fresh: dict, old: dict, done: np.ndarray) -> dict:
    """Per-copy merge: copies in ``done`` take ``fresh`` (the new episode), the others keep ``old``."""
    return {k: np.where(_expand(done, np.ndim(v)), v, old[k]) for k, v in fresh.items()}


def _expand(mask: np.ndarray, ndim: int) -> np.ndarray:
    return mask.reshape(mask.shape + (1,) * (ndim - 1))
