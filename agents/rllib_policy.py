"""RLlib-trained policies exported to a small torch file, loaded as a :class:`~auv_formation_env.policy.FleetPolicy`.

``agents.rllib`` (``auv-formation train --backend rllib``) ends by exporting the shared policy's actor (the
PPO RLModule's actor encoder and its ``pi`` head: a plain MLP) to two files side by side:

* ``policy.pt``: the ``state_dict`` of a ``torch.nn.Sequential`` (``Linear``, activation, ..., ``Linear``),
  loaded with ``torch.load(weights_only=True)``;
* ``policy.json``: what the network is and what it was trained for (:data:`META_KEYS`): the environment
  keywords, the observation / action sizes, the neighbour slots it reads, the hidden sizes and activation,
  how the output is read (``mean_log_std``: the Gaussian's means then log standard deviations, RLlib's
  default; ``mean``: the means, with a state-independent ``log_std`` list), and the training run.

:func:`load_rllib_policy` rebuilds the network from these files alone (torch, no ray), so
``agents.load("runs/<run>/policy.pt")``, the leaderboard (``--policies runs/<run>/policy.pt``) and any
FleetPolicy loop run it like a shipped agent; the deterministic action is the Gaussian's mean, clipped to
[-1, 1], as RLlib's own inference. It travels as an SB3 agent does (more neighbour slots, other actuator
envelopes and action modes; :class:`~agents.sb3_policy.SB3Policy`).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from auv_formation_env.config import EnvConfig, make_config
from auv_formation_env.errors import did_you_mean

from .sb3_policy import CheckpointError, CheckpointNotFoundError, SB3Policy, object_problem, obs_slots

__all__ = ["ACTIVATIONS", "EXPORT_FORMAT", "META_KEYS", "OUTPUTS", "RLlibPolicy", "TorchActor", "build_actor",
           "export_actor", "load_rllib_policy", "meta_path", "read_rllib_meta"]

EXPORT_FORMAT = 1
KIND = "rllib-ppo-actor"
WEIGHTS_SUFFIX = ".pt"
OUTPUTS = ("mean_log_std", "mean")
#: every key ``policy.json`` may hold (the first group is required)
REQUIRED_KEYS = ("format", "kind", "algo", "env", "obs_dim", "action_dim", "obs_slots", "hidden", "activation",
                 "output")
META_KEYS = REQUIRED_KEYS + ("log_std", "name", "iterations", "env_steps", "ray_version", "checkpoint",
                             "train_config")
#: activation name (RLlib's ``fcnet_activation`` spelling) -> torch module class name
ACTIVATIONS = {"tanh": "Tanh", "relu": "ReLU", "silu": "SiLU", "swish": "SiLU", "elu": "ELU", "linear": None}


def meta_path(path: str | Path) -> Path:
    """The ``policy.json`` beside a ``policy.pt``."""
    return Path(path).with_suffix(".json")


def build_actor(obs_dim: int, hidden: list[int], activation: str, out_dim: int):
    """The exported network: ``Linear`` + activation per hidden size, then a ``Linear`` to ``out_dim``."""
    import torch.nn as nn

    layers: list[nn.Module] = []
    width = obs_dim
    act = ACTIVATIONS[activation]
    for size in hidden:
        layers.append(nn.Linear(width, size))
        if act is not None:
            layers.append(getattr(nn, act)())
        width = size
    layers.append(nn.Linear(width, out_dim))
    return nn.Sequential(*layers)


# ---------------------------------------------------------------------------------------------------
# export (from an RLlib RLModule; needs torch only)


def _actor_parts(module: Any) -> list[Any]:
    """The actor's torch modules of an RLlib PPO RLModule: its actor (or shared) encoder and ``pi`` head."""
    encoder = getattr(module, "encoder", None)
    actor = getattr(encoder, "actor_encoder", None) or getattr(encoder, "encoder", None)
    pi = getattr(module, "pi", None)
    if actor is None or pi is None:
        raise ValueError(f"cannot export {type(module).__name__}: expected a PPO RLModule with an actor encoder "
                         "and a 'pi' head (RLlib's DefaultPPOTorchRLModule)")
    return [actor, pi]


def _layers(module: Any) -> tuple[list[Any], list[str]]:
    """The ``Linear`` layers of the actor in order and the activation between them (one name, or 'linear')."""
    import torch.nn as nn

    names = {cls: name for name, cls in ACTIVATIONS.items() if cls is not None and name != "swish"}
    linears, acts = [], []
    for part in _actor_parts(module):
        for m in part.modules():
            if isinstance(m, nn.Linear):
                linears.append(m)
            elif type(m).__name__ in names:
                acts.append(names[type(m).__name__])
            elif not list(m.children()) and any(True for _ in m.parameters(recurse=False)):
                raise ValueError(f"cannot export a {type(m).__name__} layer (only Linear layers and the activations "
                                 f"{', '.join(ACTIVATIONS)}); train without layer norm")
    if len(set(acts)) > 1 or (acts and len(acts) != len(linears) - 1):
        raise ValueError(f"cannot export an actor with activations {acts} between {len(linears)} Linear layers")
    return linears, acts


def export_actor(module: Any, path: str | Path, meta: dict[str, Any]) -> Path:
    """Write an RLlib PPO RLModule's actor to ``path`` (``.pt``) and ``policy.json`` beside it; returns the
    ``.pt`` path. ``meta`` gives the environment keywords (``env``) and the run's keys of :data:`META_KEYS`;
    the network's keys (sizes, activation, output) are filled in here."""
    import torch

    linears, acts = _layers(module)
    obs_dim, out_dim = linears[0].in_features, linears[-1].out_features
    action_dim = int(meta["action_dim"])
    output = "mean_log_std" if out_dim == 2 * action_dim else "mean"
    if output == "mean" and out_dim != action_dim:
        raise ValueError(f"the actor's output has {out_dim} entries; actions have {action_dim}")
    hidden = [m.out_features for m in linears[:-1]]
    activation = acts[0] if acts else "linear"
    net = build_actor(obs_dim, hidden, activation, out_dim)
    with torch.no_grad():
        for target, source in zip([m for m in net if isinstance(m, torch.nn.Linear)], linears, strict=True):
            target.weight.copy_(source.weight)
            target.bias.copy_(source.bias)
    full = {"format": EXPORT_FORMAT, "kind": KIND, "algo": "ppo", **meta, "obs_dim": obs_dim, "hidden": hidden,
            "activation": activation, "output": output}
    if output == "mean":
        log_std = getattr(module, "log_std", None)
        full["log_std"] = [float(x) for x in np.broadcast_to(
            np.asarray(log_std.detach().cpu() if log_std is not None else 0.0, dtype=float), (action_dim,))]
    full.setdefault("obs_slots", obs_slots(obs_dim, {}))
    _check_meta(full, path)
    path = Path(path).with_suffix(WEIGHTS_SUFFIX)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(net.state_dict(), path)
    meta_path(path).write_text(json.dumps(full, indent=1))
    return path


# ---------------------------------------------------------------------------------------------------
# loading


def _int_problem(meta: dict[str, Any], key: str, floor: int) -> str | None:
    value = meta[key]
    if isinstance(value, bool) or not isinstance(value, int) or value < floor:
        return f"{key!r} must be an integer >= {floor}, got {value!r}"
    return None


def _network_problem(meta: dict[str, Any]) -> str | None:
    hidden = meta["hidden"]
    if not (isinstance(hidden, list) and all(isinstance(n, int) and not isinstance(n, bool) and n > 0
                                             for n in hidden)):
        return f"'hidden' must be a list of positive integers, got {hidden!r}"
    if meta["activation"] not in ACTIVATIONS:
        return (f"'activation' must be one of {', '.join(ACTIVATIONS)}, got {meta['activation']!r}"
                f"{did_you_mean(meta['activation'], tuple(ACTIVATIONS))}")
    if meta["output"] not in OUTPUTS:
        return (f"'output' must be one of {', '.join(OUTPUTS)}, got {meta['output']!r}"
                f"{did_you_mean(meta['output'], OUTPUTS)}")
    log_std = meta.get("log_std")
    if meta["output"] == "mean" and not (isinstance(log_std, list) and len(log_std) == meta["action_dim"]
                                         and all(isinstance(x, (int, float)) and math.isfinite(x) for x in log_std)):
        return f"output 'mean' needs 'log_std': a list of {meta['action_dim']} finite numbers, got {log_std!r}"
    return None


def _meta_problem(meta: Any) -> str | None:
    """The first thing wrong with a parsed ``policy.json``, or None."""
    problem = object_problem(meta, META_KEYS)
    if problem:
        return problem
    missing = [k for k in REQUIRED_KEYS if k not in meta]
    if missing:
        return f"missing key(s) {', '.join(map(repr, missing))} (an RLlib export has {', '.join(REQUIRED_KEYS)})"
    if meta["format"] != EXPORT_FORMAT or meta["kind"] != KIND or meta["algo"] != "ppo":
        return (f"'format', 'kind', 'algo' must be {EXPORT_FORMAT}, {KIND!r}, 'ppo' (this version of agents), got "
                f"{meta['format']!r}, {meta['kind']!r}, {meta['algo']!r}")
    if not isinstance(meta["env"], dict):
        return f"'env' must be an object of environment keywords, got {type(meta['env']).__name__}"
    try:
        make_config(**meta["env"])
    except (TypeError, ValueError) as exc:
        return f"'env' is not a valid environment configuration: {exc}"
    for key, floor in (("obs_dim", 1), ("action_dim", 1), ("obs_slots", 0)):
        problem = _int_problem(meta, key, floor)
        if problem:
            return problem
    return _network_problem(meta)


def _check_meta(meta: Any, path: str | Path) -> dict[str, Any]:
    problem = _meta_problem(meta)
    if problem:
        raise CheckpointError(f"{str(meta_path(path))!r} is not a valid RLlib policy export: {problem}")
    return meta


def read_rllib_meta(path: str | Path) -> dict[str, Any]:
    """The validated ``policy.json`` beside ``path`` (the ``.pt``); :class:`CheckpointError` naming the file and
    the key otherwise, :class:`CheckpointNotFoundError` when a file is missing."""
    path = Path(path)
    for p in (path, meta_path(path)):
        if not p.is_file():
            raise CheckpointNotFoundError(f"no {'policy file' if p == path else 'metadata file'} at {str(p)!r} "
                                          f"(an RLlib export is a {WEIGHTS_SUFFIX} file with its .json beside it)")
    try:
        meta = json.loads(meta_path(path).read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{str(meta_path(path))!r} is corrupt (not UTF-8 JSON: {exc})") from exc
    return _check_meta(meta, path)


def _load_network(path: Path, meta: dict[str, Any]):
    import torch

    out_dim = meta["action_dim"] * (2 if meta["output"] == "mean_log_std" else 1)
    net = build_actor(meta["obs_dim"], meta["hidden"], meta["activation"], out_dim)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
        net.load_state_dict(state)
    except Exception as exc:  # noqa: BLE001 - pickle / zip / shape errors of a corrupt or foreign file
        text = " ".join(str(exc).split())[:300]
        raise CheckpointError(f"{str(path)!r} does not hold the network its {meta_path(path).name} describes "
                              f"({type(exc).__name__}: {text})") from exc
    net.eval()
    return net


class TorchActor:
    """The exported network with the two things :class:`~agents.sb3_policy.SB3Policy` reads of a model: its
    ``observation_space`` / ``action_space`` and ``predict(obs, deterministic) -> (actions, None)``."""

    def __init__(self, net: Any, meta: dict[str, Any]) -> None:
        import gymnasium

        self.net = net
        self.action_dim = int(meta["action_dim"])
        self.output = meta["output"]
        self.log_std = np.asarray(meta.get("log_std", np.zeros(self.action_dim)), dtype=np.float64)
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (int(meta["obs_dim"]),), np.float32)
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (self.action_dim,), np.float32)
        self.rng = np.random.default_rng()

    def forward(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Gaussian means and log standard deviations, (N, A) each."""
        import torch

        with torch.no_grad():
            out = self.net(torch.as_tensor(np.asarray(obs, dtype=np.float32))).numpy().astype(np.float64)
        mean = out[:, : self.action_dim]
        log_std = out[:, self.action_dim:] if self.output == "mean_log_std" else np.broadcast_to(self.log_std,
                                                                                                  mean.shape)
        return mean, log_std

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, None]:
        mean, log_std = self.forward(obs)
        if deterministic:
            return mean, None
        return mean + np.exp(log_std) * self.rng.standard_normal(mean.shape), None


class RLlibPolicy(SB3Policy):
    """An exported RLlib policy with the baselines' interface (``reset``, ``policy(obs, infos)``, ``predict``,
    ``can_run``); ``reset(seed)`` also seeds the sampling of ``deterministic=False`` actions."""

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self.model.rng = np.random.default_rng(seed)

    def __repr__(self) -> str:
        return f"RLlibPolicy({self.name!r}, PPO (RLlib), {self.meta['hidden']} {self.meta['activation']})"


def load_rllib_policy(path: str | Path, config: EnvConfig | None = None, name: str = "") -> RLlibPolicy:
    """The policy exported to ``path`` (``policy.pt``, with ``policy.json`` beside it), acting in ``config``
    (None: the config it was trained for). Errors: :class:`CheckpointNotFoundError` for a missing file,
    :class:`CheckpointError` (a ``ValueError``) naming the file for invalid metadata, weights that do not
    match it, or a config the policy cannot act in; ``TypeError`` for a config of the wrong type."""
    if config is not None and not isinstance(config, EnvConfig):
        raise TypeError(f"config must be an EnvConfig (env.config) or None, got {type(config).__name__}")
    path = Path(path)
    if path.suffix != WEIGHTS_SUFFIX:
        raise CheckpointError(f"{str(path)!r}: an RLlib policy export is a {WEIGHTS_SUFFIX} file "
                              f"(with its .json beside it), got {path.suffix or 'no extension'!r}")
    meta = read_rllib_meta(path)
    net = _load_network(path, meta)
    policy_meta = {"algo": "ppo", "env": meta["env"], "obs_slots": meta["obs_slots"], "name": meta.get("name", ""),
                   "hidden": meta["hidden"], "activation": meta["activation"]}
    try:
        return RLlibPolicy(TorchActor(net, meta), policy_meta, config=config,
                           name=name or meta.get("name") or path.parent.name)
    except ValueError as exc:
        raise CheckpointError(f"{str(path)!r}: {exc}") from exc
