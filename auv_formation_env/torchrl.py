"""Native batched TorchRL env: ``AUVFormationTorchRLEnv(num_envs=B, **env_kwargs)``, an ``EnvBase`` over the
compiled core (``FormationSim`` through :class:`~auv_formation_env.vector.AUVFormationVectorEnv`), laid out as
VMAS's TorchRL env: batch size ``[B]`` and one agent group ``"auv"`` with the agents stacked on a group dim::

    from auv_formation_env.torchrl import AUVFormationTorchRLEnv

    env = AUVFormationTorchRLEnv(num_envs=64, max_cycles=200, seed=0)
    td = env.rollout(200)                          # random actions from the action spec
    td["auv", "observation"].shape                 # (64, 200, 3, 42): (copies, time, agents, obs)
    td["next", "auv", "reward"].shape              # (64, 200, 3, 1)
    td["next", "done"].shape                       # (64, 200, 1): one episode flag per copy

Keys (shapes for one step, B copies, N agents): ``("auv", "observation")`` (B, N, D) float32 in [-10, 10],
``("auv", "action")`` (B, N, A) in [-1, 1], ``("auv", "reward")`` (B, N, 1), ``("auv", "done" | "terminated"
| "truncated")`` (B, N, 1) and the root ``"done" | "terminated" | "truncated"`` (B, 1) (the whole fleet ends
together, so the group flags repeat the root's). D comes from the underlying env's observation space.

* **Resets**: no hidden auto-reset. A finished copy stays finished until ``reset`` is called with a ``"_reset"``
  mask (B, 1) (or ``("auv", "_reset")`` (B, N, 1)); the other copies keep their state. TorchRL's collectors and
  ``step_and_maybe_reset`` pass that mask themselves.
* **Seeding**: ``set_seed(s)`` (or ``seed=s``) makes the next reset give copy b the seed s + b, exactly as
  ``AUVFormationVectorEnv.reset(seed=s)``: the same seed gives the same numbers (episodes after the first
  continue each copy's seed like the vector env's auto-resets). Without a seed, copies draw OS entropy.
* **State**: ``state=True`` adds the centralised-critic ``"state"`` (B, N (18 + 3) + 3), the PettingZoo
  env's ``state()`` per copy.
* **Infos**: off by default (they cost time). ``info_keys=("pos_error", ...)`` adds the named fields of
  ``core.info.INFO_FIELDS`` under ``("auv", "info", key)`` (B, N, ...); per-copy fields (``t``,
  ``truth_current``) are repeated per agent. Privileged fields need ``privileged_info=True``. Without
  ``info_keys``, ``render_mode`` and ``task``, the core does not compute them at all (since 0.6.4:
  ``FormationSim.step(..., infos=False)``; the same observations, rewards, flags and state, bit for bit).
* **Rendering**: ``render_mode="rgb_array"`` makes ``env.render()`` return copy 0 as an (H, W, 3) uint8 array
  (the PettingZoo env's renderer, with its trails).
* **Config**: every other keyword is an ``auv_formation_v0`` keyword, validated by ``config.make_config``;
  ``task=`` (a user task) is forwarded to the vector env when given.

Observations are handed out as ``torch.from_numpy`` views of arrays the simulator never writes again (the
vector env's ``copy=True`` outputs, renewed before each step); reward and flags are copied (the simulator
reuses those buffers).
"""

from __future__ import annotations

import dataclasses
from collections import deque
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from .auv_formation.auv_formation import TRAIL_LENGTH, step_core
from .config import _suggest, make_config
from .core.info import INFO_FIELDS
from .core.task import OWN_DIM
from .vector import AUVFormationVectorEnv

__all__ = ["GROUP", "AUVFormationTorchRLEnv", "fleet_state"]

GROUP = "auv"
DONE_KEYS = ("done", "terminated", "truncated")
PER_COPY_INFO = ("t", "truth_current")  # infos the vector env gives per copy (B, ...), not per agent
OBS_BOUND = 10.0


def fleet_state(out: dict[str, Any], step_count: np.ndarray, max_cycles: int) -> np.ndarray:
    """(B, N (OWN_DIM + 3) + 3) float32: the PettingZoo env's ``state()`` for every copy (own observation,
    position error / 20 m and payload / 100 kg per agent, then the current (2,) and the elapsed fraction)."""
    own = out["obs"][:, :, :OWN_DIM]
    b, n = own.shape[:2]
    state = np.empty((b, n * (OWN_DIM + 3) + 3), dtype=np.float32)
    per_agent = state[:, :-3].reshape(b, n, OWN_DIM + 3)  # a view: each part is cast once as it is stored, the
    per_agent[..., :OWN_DIM] = own  # same floats as concatenating in float64 and casting (0.6.4: half the time)
    eta, eta_d, rel = out["eta"], out["eta_d"], np.empty((b, n))
    for k in range(2):  # a component at a time: NumPy's loops over (B, N, 2) views ran 3x slower
        np.subtract(eta[..., k], eta_d[..., k], out=rel)
        np.divide(rel, 20.0, out=per_agent[..., OWN_DIM + k], casting="same_kind")
    np.divide(out["truth_payload"], 100.0, out=per_agent[..., OWN_DIM + 2], casting="same_kind")
    state[:, -3:-1] = out["truth_current"]
    state[:, -1] = step_count / max_cycles
    return state


def _info_fields(privileged: bool) -> dict[str, Any]:
    return {f.name: f for f in INFO_FIELDS if privileged or not f.privileged}


def _check_info_keys(info_keys: Any, privileged: bool) -> tuple[str, ...]:
    """The validated ``info_keys`` (a sequence of field names); a misspelling gets the closest names."""
    if isinstance(info_keys, str) or not isinstance(info_keys, (list, tuple)):
        raise TypeError(f"info_keys must be a tuple of info field names, e.g. ('pos_error',), got {info_keys!r}")
    allowed = tuple(_info_fields(privileged))
    for key in info_keys:
        if key not in allowed:
            hint = _suggest(key, tuple(_info_fields(True)))
            if key in _info_fields(True):
                hint = " (a privileged field: pass privileged_info=True)"
            raise ValueError(f"info_keys: {key!r} is not an info field; allowed: {allowed}{hint}")
    if len(set(info_keys)) != len(info_keys):
        raise ValueError(f"info_keys must not repeat a name, got {info_keys!r}")
    return tuple(info_keys)


def _check_flag(name: str, value: Any) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be True or False, got {type(value).__name__} {value!r}")
    return bool(value)


class _RenderView:
    """What the PettingZoo env's ``Renderer`` reads (``config``, ``_sim``, ``_out``, ``_trails``), on copy 0."""

    def __init__(self, venv: AUVFormationVectorEnv, config: Any) -> None:
        self.config = config
        self._sim = venv.sim
        self._trails: deque = deque(maxlen=TRAIL_LENGTH)

    @property
    def _out(self) -> dict[str, Any]:
        return self._sim.out

    def record(self) -> None:
        self._trails.append(self._sim.out["eta"][0, :, :2].copy())


class AUVFormationTorchRLEnv(EnvBase):
    """B copies of ``auv_formation_v0`` as one batched TorchRL env (group ``"auv"``; see the module docs)."""

    batch_locked = True

    def __init__(self, num_envs: int = 1, device: str | torch.device = "cpu", *, state: bool = False,
                 info_keys: tuple[str, ...] = (), seed: int | None = None, task: Any = None,
                 **env_kwargs: Any) -> None:
        config = make_config(**env_kwargs)
        self.return_state = _check_flag("state", state)
        self.info_keys = _check_info_keys(info_keys, config.privileged_info)
        self.render_mode = config.render_mode
        extra = {} if task is None else {"task": task}
        self._venv = AUVFormationVectorEnv(num_envs, config=dataclasses.replace(config, render_mode=None), **extra)
        self.config = config
        self.num_envs = self._venv.num_envs
        self.n_agents = self._venv.n_agents
        self.agents = list(self._venv.agents)
        self.group_map = {GROUP: self.agents}
        super().__init__(device=device, batch_size=torch.Size([self.num_envs]))
        self._pending_seed: int | None = None
        self._view = None if self.render_mode is None else _RenderView(self._venv, config)
        # a step that hands out no infos (and no frame or user task that could read them) skips them in the core
        # (FormationSim.step's infos=False: the same observations, rewards and flags, bit for bit); the state
        # takes the true current from the simulator's state (FormationSim.true_current), not from the info rows
        self._infos = bool(self.info_keys) or self._view is not None or task is not None
        self._renderer: Any = None
        self._make_specs()
        if seed is not None:
            self.set_seed(seed)

    # ------------------------------------------------------------------ specs
    @property
    def observation_dim(self) -> int:
        return int(self._venv.single_observation_space.shape[0])

    def _make_specs(self) -> None:
        B, N, A = self.num_envs, self.n_agents, self._venv.single_action_space.shape[0]
        dev = self.device
        group_obs = {"observation": Bounded(low=-OBS_BOUND, high=OBS_BOUND, shape=(B, N, self.observation_dim),
                                           dtype=torch.float32, device=dev)}
        if self.info_keys:
            group_obs["info"] = Composite(self._info_specs(), shape=(B, N), device=dev)
        obs = {GROUP: Composite(group_obs, shape=(B, N), device=dev)}
        if self.return_state:
            width = N * (OWN_DIM + 3) + 3
            obs["state"] = Unbounded(shape=(B, width), dtype=torch.float32, device=dev)
        self.observation_spec = Composite(obs, shape=(B,), device=dev)
        action = Bounded(low=-1.0, high=1.0, shape=(B, N, A), dtype=torch.float32, device=dev)
        self.action_spec = Composite({GROUP: Composite({"action": action}, shape=(B, N))}, shape=(B,), device=dev)
        self.reward_spec = Composite(
            {GROUP: Composite({"reward": Unbounded(shape=(B, N, 1), dtype=torch.float32, device=dev)}, shape=(B, N))},
            shape=(B,), device=dev)
        flags = {k: Categorical(n=2, shape=(B, 1), dtype=torch.bool, device=dev) for k in DONE_KEYS}
        group_flags = {k: Categorical(n=2, shape=(B, N, 1), dtype=torch.bool, device=dev) for k in DONE_KEYS}
        self.done_spec = Composite({**flags, GROUP: Composite(group_flags, shape=(B, N))}, shape=(B,), device=dev)

    def _info_specs(self) -> dict[str, Unbounded]:
        """Shapes and dtypes of the selected infos, read from the vector env's own info arrays."""
        infos = self._venv._infos(self._venv.sim.out)
        selected = self._select_infos(infos)
        return {k: Unbounded(shape=v.shape, dtype=v.dtype, device=self.device) for k, v in selected.items()}

    def _select_infos(self, infos: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
        B, N = self.num_envs, self.n_agents
        out = {}
        for key in self.info_keys:
            value = np.asarray(infos[key])
            if key in PER_COPY_INFO:
                value = np.broadcast_to(value.reshape(B, 1, *value.shape[1:]), (B, N, *value.shape[1:]))
            dtype = torch.bool if value.dtype == np.bool_ else None
            out[key] = torch.as_tensor(np.ascontiguousarray(value), dtype=dtype)
        return out

    # ------------------------------------------------------------------ seeding
    def _set_seed(self, seed: int | None) -> None:
        """The next reset seeds copy b with ``seed + b`` (checked now, as the vector env checks it)."""
        if seed is None:
            self._pending_seed = None
            return
        self._venv._seeds(seed)  # raises naming the allowed values
        self._pending_seed = int(seed)

    # ------------------------------------------------------------------ reset / step
    def _reset_mask(self, tensordict: TensorDictBase | None) -> np.ndarray:
        B = self.num_envs
        if tensordict is None:
            return np.ones(B, dtype=bool)
        root = tensordict.get("_reset", None)
        if root is not None:
            return root.reshape(B, -1).any(-1).cpu().numpy()
        group = tensordict.get((GROUP, "_reset"), None)
        if group is not None:
            return group.reshape(B, -1).any(-1).cpu().numpy()
        return np.ones(B, dtype=bool)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        mask = self._reset_mask(tensordict)
        sim = self._venv.sim
        seeds = None if self._pending_seed is None else self._venv._seeds(self._pending_seed)
        self._pending_seed = None
        if mask.any():
            sim.renew_outputs(keep=~mask)  # the observations handed out before stay as they were
            sim.reset(mask=mask, seeds=seeds)
        if self._view is not None and mask[0]:
            self._view._trails.clear()
            self._view.record()
        false = np.zeros(self.num_envs, dtype=bool)
        return self._output(sim.out, false, false, with_reward=False)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get((GROUP, "action"))
        a = action.detach().to("cpu", torch.float64).numpy()
        if a.shape != self._venv.action_shape:
            raise ValueError(f"('auv', 'action') must have shape {self._venv.action_shape} (copies, agents, action), "
                             f"got {tuple(a.shape)}")
        out = step_core(self._venv.sim, a, self.agents, renew_outputs=True, infos=self._infos)  # NaN, inf: refused
        if self._view is not None:
            self._view.record()
        return self._output(out, out["terminated"].copy(), out["truncated"].copy(), with_reward=True)

    def _output(self, out: dict[str, Any], terminated: np.ndarray, truncated: np.ndarray,
                with_reward: bool) -> TensorDictBase:
        B, N = self.num_envs, self.n_agents
        term = torch.from_numpy(terminated).reshape(B, 1)
        trunc = torch.from_numpy(truncated).reshape(B, 1)
        done = term | trunc
        group: dict[str, Any] = {"observation": torch.from_numpy(out["obs"])}
        for key, flag in zip(DONE_KEYS, (done, term, trunc), strict=True):
            group[key] = flag[:, None, :].expand(B, N, 1).clone()
        if with_reward:
            group["reward"] = torch.from_numpy(out["reward"].astype(np.float32)).unsqueeze(-1)
        if self.info_keys:
            group["info"] = TensorDict(self._select_infos(self._venv._infos(out)), batch_size=(B, N))
        source: dict[str, Any] = {GROUP: TensorDict(group, batch_size=(B, N)), "done": done, "terminated": term,
                                  "truncated": trunc}
        if self.return_state:
            sim = self._venv.sim
            state = fleet_state({**out, "truth_current": sim.true_current()}, sim.step_count, self.config.max_cycles)
            source["state"] = torch.from_numpy(state)
        td = TensorDict(source, batch_size=(B,))
        return td if self.device == torch.device("cpu") else td.to(self.device)

    # ------------------------------------------------------------------ rendering
    def render(self, mode: str | None = None) -> np.ndarray | None:
        """Copy 0 as an (H, W, 3) uint8 array (``render_mode="rgb_array"``); ``mode`` must match if given."""
        if self.render_mode is None:
            raise RuntimeError("render() needs AUVFormationTorchRLEnv(..., render_mode='rgb_array')")
        if mode is not None and mode != self.render_mode:
            raise ValueError(f"render(mode={mode!r}) on an env created with render_mode={self.render_mode!r}")
        from .auv_formation.rendering import Renderer

        if self._renderer is None:
            self._renderer = Renderer(self._view, self.render_mode)
        return self._renderer.draw()

    def close(self, *, raise_if_closed: bool = True) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close(raise_if_closed=raise_if_closed)
