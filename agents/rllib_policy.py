"""RLlib-trained policies exported to a small torch file, loaded as a :class:`~auv_formation_env.policy.FleetPolicy`.

``agents.rllib`` (``auv-formation train --backend rllib``) ends by exporting the shared policy's actor (the
PPO RLModule's actor encoder and its ``pi`` head: a plain MLP) to two files side by side:

* ``policy.pt``: the ``state_dict`` of a ``torch.nn.Sequential`` (``Linear``, activation, ..., ``Linear``),
  loaded with ``torch.load(weights_only=True)``;
* ``policy.json``: what the network is and what it was trained for (:data:`META_KEYS`): the environment
  keywords, the observation / action sizes, the neighbour slots it reads, the hidden sizes and activation,
  how the output is read (``mean_log_std``: the Gaussian's means then log standard deviations, RLlib's
  default; ``mean``: the means, with a state-independent ``log_std`` list), and the training run.

This is the one export format of :mod:`agents.mlp_policy` (``kind`` ``rllib-ppo-actor``, ``head`` ``clip``);
this module adds what is RLlib's: reading the actor out of an RLModule, and the RLlib-specific checks.

:func:`load_rllib_policy` rebuilds the network from these files alone (torch, no ray), so
``agents.load("runs/<run>/policy.pt")``, the leaderboard (``--policies runs/<run>/policy.pt``) and any
FleetPolicy loop run it like a shipped agent; the deterministic action is the Gaussian's mean, clipped to
[-1, 1], as RLlib's own inference. It travels as an SB3 agent does (more neighbour slots, other actuator
envelopes and action modes; :class:`~agents.sb3_policy.SB3Policy`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, cast

import numpy as np

from auv_formation_env.config import EnvConfig

from .mlp_policy import (
    ACTIVATIONS,
    EXPORT_FORMAT,
    META_KEYS,
    OUTPUTS,
    RLLIB_KIND,
    WEIGHTS_SUFFIX,
    MLPPolicy,
    TorchActor,
    build_actor,
    load_mlp_policy,
    meta_path,
    meta_problem,
    read_mlp_meta,
    write_export,
)
from .sb3_policy import CheckpointError, obs_slots

__all__ = ["ACTIVATIONS", "EXPORT_FORMAT", "META_KEYS", "OUTPUTS", "RLlibPolicy", "TorchActor", "build_actor",
           "export_actor", "load_rllib_policy", "meta_path", "read_rllib_meta"]

KIND = RLLIB_KIND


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
    the network's keys (sizes, activation, output, head ``clip``) are filled in here."""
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
            "activation": activation, "output": output, "head": "clip"}
    if output == "mean":
        log_std = getattr(module, "log_std", None)
        full["log_std"] = [float(x) for x in np.broadcast_to(
            np.asarray(log_std.detach().cpu() if log_std is not None else 0.0, dtype=float), (action_dim,))]
    full.setdefault("obs_slots", obs_slots(obs_dim, {}))
    path = Path(path).with_suffix(WEIGHTS_SUFFIX)
    _check_meta(full, path)
    return write_export(path, net, full)


# ---------------------------------------------------------------------------------------------------
# loading


def _rllib_problem(meta: dict[str, Any]) -> str | None:
    """What an RLlib export must be beyond the common format: kind ``rllib-ppo-actor``, algo ``ppo``, head
    ``clip``, and a ``log_std`` for output ``mean`` (RLlib samples from its Gaussian)."""
    if meta["kind"] != KIND or meta["algo"] != "ppo" or meta.get("head", "clip") != "clip":
        return (f"'kind', 'algo', 'head' must be {KIND!r}, 'ppo', 'clip' for an RLlib export, got {meta['kind']!r}, "
                f"{meta['algo']!r}, {meta.get('head', 'clip')!r} (agents.load reads other kinds)")
    if meta["output"] == "mean" and "log_std" not in meta:
        return f"output 'mean' needs 'log_std': a list of {meta['action_dim']} finite numbers"
    return None


def _check_meta(meta: Any, path: Path) -> dict[str, Any]:
    problem = meta_problem(meta, path.parent) or _rllib_problem(meta)
    if problem:
        raise CheckpointError(f"{str(meta_path(path))!r} is not a valid RLlib policy export: {problem}")
    return meta


def read_rllib_meta(path: str | Path) -> dict[str, Any]:
    """The validated ``policy.json`` beside ``path`` (the ``.pt``); :class:`CheckpointError` naming the file and
    the key otherwise, :class:`CheckpointNotFoundError` when a file is missing."""
    meta = read_mlp_meta(path)
    return _check_meta(meta, Path(path))


class RLlibPolicy(MLPPolicy):
    """An exported RLlib policy with the baselines' interface (``reset``, ``policy(obs, infos)``, ``predict``,
    ``can_run``); ``reset(seed)`` also seeds the sampling of ``deterministic=False`` actions."""

    def __repr__(self) -> str:
        return f"RLlibPolicy({self.name!r}, PPO (RLlib), {self.meta['hidden']} {self.meta['activation']})"


def load_rllib_policy(path: str | Path, config: EnvConfig | None = None, name: str = "") -> RLlibPolicy:
    """The policy exported to ``path`` (``policy.pt``, with ``policy.json`` beside it), acting in ``config``
    (None: the config it was trained for). Errors: :class:`CheckpointNotFoundError` for a missing file,
    :class:`CheckpointError` (a ``ValueError``) naming the file for invalid metadata, weights that do not
    match it, or a config the policy cannot act in; ``TypeError`` for a config of the wrong type."""
    path = Path(path)
    if path.suffix == WEIGHTS_SUFFIX:  # the RLlib checks first (another suffix: load_mlp_policy says what is wrong)
        read_rllib_meta(path)
    return cast(RLlibPolicy, load_mlp_policy(path, config, name=name, cls=RLlibPolicy))
