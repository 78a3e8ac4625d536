"""SB3 ``VecEnv`` over one batched :class:`~auv_formation_env.vector.AUVFormationVectorEnv`.

Every (copy, agent) pair of a ``B``-copy, ``N``-agent vector env is one SB3 sub-environment, so one
policy is shared by all agents (parameter sharing) and ``num_envs = B * N``; sub-env ``i`` is agent
``i % N`` of copy ``i // N``. Observations are ``(B * N, D)`` float32, actions ``(B * N, A)``.

Auto-reset follows SB3: when copy ``b`` ends, its ``N`` sub-envs return ``done=True``, the returned
observation is the first one of the next episode, ``infos[i]["terminal_observation"]`` holds the
finished episode's last observation and ``infos[i]["TimeLimit.truncated"]`` is ``truncated and not
terminated``. Every step's ``infos[i]`` also carries the weighted reward terms of that agent as flat floats
under the env's own info keys (``reward_tracking``, ``reward_heading``, ... : ``core.info.INFO_FIELDS``;
until 0.3.0 nested in a ``reward_terms`` dict), ``pos_error`` and ``formation_error`` (m), for logging.

Seeding follows SB3 2.x: ``seed(s)`` stores ``s + i`` for every sub-env, used by the next ``reset()``
only; copy ``b`` is seeded with the seed of its first sub-env (``s + b * N``). Copies without a seed
continue their own seed sequence (a never-seeded copy draws one from OS entropy).

Residual mode (``base=...``): one classical controller per copy (``baselines`` interface: ``reset(seed)``
and ``__call__(observations, infos) -> {agent: action}``) computes a base action from PettingZoo-style
per-copy dicts; the applied action is ``clip(base + residual_scale * policy_action, -1, 1)`` and the
policy observes ``[obs, clip(base, -1, 1)]`` (``D + A`` entries), then the ``features`` set's entries
(``agents.features``; none by default). The per-copy dicts are built from the
batched arrays (``core.info.copy_infos``, the one info schema): ``observations = {agent: obs (D,)}`` and
``infos[agent]`` holds exactly the PettingZoo env's fields (``final_info`` for a finished episode's last
state).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from auv_formation_env.config import EnvConfig
from auv_formation_env.core.info import copy_infos
from auv_formation_env.core.task import REWARD_TERMS
from auv_formation_env.vector import AUVFormationVectorEnv

from .features import extra_dim, policy_input

__all__ = ["STEP_INFO_KEYS", "AUVFormationSB3VecEnv", "SharedVecEnv", "batched_messages", "copy_dicts", "rows_action",
           "step_info_list"]

def batched_messages(venv: AUVFormationVectorEnv) -> np.ndarray:
    """(B, N receiver, N sender, 10) of the vector env's current state (the ``infos["messages"]`` layout)."""
    return np.array(venv.sim.messages(), copy=True)


def copy_dicts(
    venv: AUVFormationVectorEnv, obs: np.ndarray, infos: dict[str, Any], b: int, messages: np.ndarray | None = None
) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
    """PettingZoo-style ``(observations, infos)`` dicts of copy ``b`` from batched vector-env outputs
    (``core.info.copy_infos``); ``messages`` (B, N, N, 10) overrides ``infos["messages"]``."""
    if messages is not None:
        infos = {**infos, "messages": messages}
    observations = {name: obs[b, i] for i, name in enumerate(venv.agents)}
    return observations, copy_infos(infos, venv.agents, b)


class SharedVecEnv(VecEnv):
    """SB3 plumbing of a ``VecEnv`` whose sub-envs are one shared simulation: ``get_attr`` reads the first of
    :meth:`_attr_owners` that has the attribute, ``set_attr`` / ``env_method`` act on :meth:`_shared` once
    (whatever ``indices``) and repeat the result per index; no sub-env is wrapped or renders."""

    def _attr_owners(self) -> tuple[Any, ...]:
        return (self,)

    def _shared(self) -> Any:
        return self

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        n = len(self._get_indices(indices))
        if attr_name == "render_mode":
            return [None] * n
        for owner in self._attr_owners():
            if hasattr(owner, attr_name):
                return [getattr(owner, attr_name)] * n
        raise AttributeError(f"{type(self).__name__} sub-envs have no attribute {attr_name!r}")

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set an attribute of the shared simulation (it applies to every sub-env, whatever ``indices``)."""
        setattr(self._shared(), attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        """Call a method of the shared simulation once; its result is repeated for each index."""
        n = len(self._get_indices(indices))
        return [getattr(self._shared(), method_name)(*method_args, **method_kwargs)] * n

    def env_is_wrapped(self, wrapper_class: type[gymnasium.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False] * len(self._get_indices(indices))

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None] * self.num_envs

    def _get_indices(self, indices: VecEnvIndices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, (int, np.integer)):
            return [int(indices)]
        return list(indices)


class AUVFormationSB3VecEnv(SharedVecEnv):
    """``B`` copies x ``N`` agents of the AUV formation env as ``B * N`` parameter-sharing SB3 sub-envs.

    :param num_copies: ``B``, fleet copies simulated together.
    :param config: an :class:`EnvConfig` (keywords in ``env_kwargs`` override it).
    :param base: residual mode: a controller *name* for ``baselines.make_controller``, or a factory
        ``config -> controller`` (called once per copy); None (default) for plain RL.
    :param residual_scale: scale of the policy action added to the base action.
    :param base_preset: preset passed to ``baselines.make_controller`` for a named base.
    """

    def __init__(
        self,
        num_copies: int = 16,
        config: EnvConfig | None = None,
        base: str | Callable[[EnvConfig], Any] | None = None,
        residual_scale: float = 0.3,
        base_preset: str = "tuned",
        features: str = "none",
        **env_kwargs: Any,
    ) -> None:
        self.features = features
        self.venv = AUVFormationVectorEnv(num_envs=num_copies, config=config, **env_kwargs)
        self.config = self.venv.config
        self.n_copies = self.venv.num_envs
        self.n_agents = self.venv.n_agents
        self.render_mode = None
        self.base_name = base if isinstance(base, str) else None
        self.residual_scale = float(residual_scale)
        self.controllers: list[Any] | None = None
        if base is not None:
            if not 0.0 < self.residual_scale <= 2.0:
                raise ValueError(f"residual_scale must be in (0, 2], got {residual_scale!r}")
            factory = _controller_factory(base, base_preset)
            self.controllers = [factory(self.config) for _ in range(self.n_copies)]
        a_dim = self.config.action_dim
        d = self.venv.single_observation_space.shape[0] + (a_dim if self.residual else 0) + extra_dim(features)
        obs_space = gymnasium.spaces.Box(-10.0, 10.0, (d,), np.float32)
        act_space = gymnasium.spaces.Box(-1.0, 1.0, (a_dim,), np.float32)
        super().__init__(self.n_copies * self.n_agents, obs_space, act_space)
        self._actions: np.ndarray | None = None
        self._base = np.zeros((self.n_copies, self.n_agents, a_dim))
        self.last_infos: dict[str, Any] = {}
        self._needs_reset = True

    # ------------------------------------------------------------------ properties
    @property
    def residual(self) -> bool:
        return self.controllers is not None

    @property
    def per_vehicle(self) -> bool:
        """The base law is per vehicle (``BaseController.per_vehicle``): one call serves all copies."""
        return bool(self.controllers) and bool(getattr(self.controllers[0], "per_vehicle", False))

    # ------------------------------------------------------------------ core API
    def reset(self) -> np.ndarray:
        seeds = [self._seeds[b * self.n_agents] for b in range(self.n_copies)]
        given = [s is not None for s in seeds]
        if all(given):
            obs, infos = self.venv.reset(seed=[int(s) for s in seeds])
        elif not any(given):
            obs, infos = self.venv.reset(seed=None)
        else:  # some copies seeded, the others continue their own sequence
            sim = self.venv.sim
            mask = np.asarray(given)
            sim.reset(mask=~mask)
            out = sim.reset(mask=mask, seeds=np.array([s or 0 for s in seeds], dtype=np.uint64))
            obs, infos = out["obs"], self.venv._infos(out)
        self._reset_seeds()
        self._reset_options()
        self.last_infos = infos
        if self.residual and self.per_vehicle:
            self._base[:] = rows_action(self.controllers[0], infos, self.n_copies, self.n_agents)
        elif self.residual:
            messages = np.asarray(infos["messages"])
            for b, ctrl in enumerate(self.controllers):
                ctrl.reset(None if seeds[b] is None else int(seeds[b]))
                self._base[b] = self._base_action(ctrl, obs, infos, b, messages)
        self.reset_infos = [{} for _ in range(self.num_envs)]
        self._needs_reset = False
        return self._policy_obs(obs)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        if self._needs_reset:
            raise RuntimeError("step() called before reset()")
        b_, n_ = self.n_copies, self.n_agents
        a = np.asarray(self._actions, dtype=np.float64).reshape(b_, n_, -1)
        if self.residual:
            a = np.clip(self._base + self.residual_scale * np.clip(a, -1.0, 1.0), -1.0, 1.0)
        obs, rew, term, trunc, infos = self.venv.step(a)
        self.last_infos = infos
        final = infos["_final"]
        done = np.repeat(final, n_)
        term_f, trunc_f = term.reshape(-1), trunc.reshape(-1)
        info_list = step_info_list(infos, final, n_)
        final_base = None
        if self.residual and self.per_vehicle:  # one call for every vehicle of every copy
            self._base[:] = rows_action(self.controllers[0], infos, b_, n_)
            if final.any():
                final_base = rows_action(self.controllers[0], infos["final_info"], b_, n_)
        elif self.residual:
            messages = np.asarray(infos["messages"])
            if final.any():
                final_base = np.zeros_like(self._base)
                final_msgs = np.asarray(infos["final_info"]["messages"])
                for b in np.flatnonzero(final):
                    ctrl = self.controllers[b]
                    final_base[b] = self._base_action(ctrl, infos["final_obs"], infos["final_info"], b, final_msgs)
                    ctrl.reset(None)
            for b, ctrl in enumerate(self.controllers):
                self._base[b] = self._base_action(ctrl, obs, infos, b, messages)
        if final.any():
            final_obs = infos["final_obs"]
            final_obs = policy_input(final_obs, final_base, self.features).reshape(b_ * n_, -1)
            for i in np.flatnonzero(done):
                info_list[i]["terminal_observation"] = final_obs[i]
                info_list[i]["TimeLimit.truncated"] = bool(trunc_f[i] and not term_f[i])
        return self._policy_obs(obs), rew.reshape(-1).astype(np.float32), done, info_list

    # ------------------------------------------------------------------ helpers
    def _base_action(self, ctrl: Any, obs: np.ndarray, infos: dict, b: int, messages: np.ndarray) -> np.ndarray:
        o, inf = copy_dicts(self.venv, obs, infos, b, messages)
        act = ctrl(o, inf)
        return np.stack([np.asarray(act[name], dtype=np.float64) for name in self.venv.agents])

    def _policy_obs(self, obs: np.ndarray) -> np.ndarray:
        return policy_input(obs, self._base if self.residual else None, self.features).reshape(self.num_envs, -1)

    def set_copy_seeds(self, seeds: Sequence[int]) -> None:
        """Seed copy ``b`` with ``seeds[b]`` at the next ``reset()`` (all its agents' sub-envs)."""
        if len(seeds) != self.n_copies:
            raise ValueError(f"need {self.n_copies} seeds, got {len(seeds)}")
        self._seeds = [int(s) for s in seeds for _ in range(self.n_agents)]

    def close(self) -> None:
        self.venv.close()

    # ------------------------------------------------------------------ SB3 plumbing (SharedVecEnv)
    def _attr_owners(self) -> tuple[Any, ...]:
        return (self.venv, self.config)

    def _shared(self) -> Any:
        return self.venv


def rows_action(ctrl: Any, infos: dict[str, Any], n_copies: int, n_agents: int) -> np.ndarray:
    """(B, N, A) actions of a ``per_vehicle`` controller for every vehicle of a vector env's (B, N) infos."""
    from auv_formation_env.baselines.base import PUBLIC_INFO_KEYS

    m = n_copies * n_agents
    fields = {k: np.asarray(infos[k]).reshape(m, *np.shape(infos[k])[2:]) for k in PUBLIC_INFO_KEYS}
    return ctrl.act_rows(fields).reshape(n_copies, n_agents, -1)


STEP_INFO_KEYS = (*(f"reward_{k}" for k in REWARD_TERMS), "pos_error", "formation_error")  # step_info_list


def step_info_list(infos: dict[str, Any], final: np.ndarray, n_agents: int) -> list[dict[str, Any]]:
    """SB3's per-sub-env ``infos`` of one vector-env step: the fields of :data:`STEP_INFO_KEYS` (floats, the
    env's own keys: the weighted reward terms ``reward_<term>``, ``pos_error`` and ``formation_error`` (m)) of
    each (copy, agent), from the finished episode's last step for the copies that ended (``final`` (B,)) and
    from this step for the others."""
    cols = {k: infos[k].reshape(-1) for k in STEP_INFO_KEYS}
    if final.any():
        live = np.repeat(~final, n_agents)
        cols = {k: np.where(live, v, infos["final_info"][k].reshape(-1)) for k, v in cols.items()}
    rows = zip(*(v.tolist() for v in cols.values()), strict=True)
    return [dict(zip(STEP_INFO_KEYS, row, strict=True)) for row in rows]


def _controller_factory(base: str | Callable[[EnvConfig], Any], preset: str) -> Callable[[EnvConfig], Any]:
    if callable(base):
        return base
    if not isinstance(base, str):
        raise TypeError(f"base must be a baseline name, a factory or None, got {type(base).__name__}")
    try:
        from auv_formation_env import baselines
    except ImportError as exc:  # pragma: no cover - the package ships baselines
        raise ImportError("residual mode with a named base needs the 'baselines' package") from exc
    known = tuple(getattr(baselines, "REGISTRY", ()))
    if known and base not in known:
        raise ValueError(f"unknown baseline {base!r}; known: {known}")
    return lambda cfg: baselines.make_controller(base, cfg, preset=preset)

