"""One torch-only format for the MLP policies on the board: RLlib PPO actors, BenchMARL policies, ES policies.

An export is two files side by side:

* ``<name>.pt``: the ``state_dict`` of a ``torch.nn.Sequential`` (``Linear``, activation, ..., ``Linear``),
  loaded with ``torch.load(weights_only=True)``;
* ``<name>.json``: the network, the env it was trained for and its card (:data:`META_KEYS`):

  - network: ``obs_dim``, ``action_dim``, ``hidden`` (the hidden sizes), ``activation`` (:data:`ACTIVATIONS`),
    ``output`` (``mean``: the last layer gives the action's A entries; ``mean_log_std``: A means, then A log
    standard deviations, RLlib's default), ``head`` (:data:`HEADS`: how the means become the action:
    ``clip`` to [-1, 1], RLlib's Gaussian mean, the default, so exports written before the key load
    unchanged; ``tanh``, BenchMARL's TanhNormal / TanhDelta mode and the ES policies), ``log_std`` (optional:
    a state-independent log standard deviation per action entry, for ``deterministic=False``), ``skip``
    (optional, default false: a bias-free ``Linear(obs_dim, out)`` of the observation added to the last
    layer's output; the ``state_dict`` keys are then ``body.*`` and ``skip.weight``);
  - env: ``env`` (the ``make_config`` keywords it was trained for) and ``obs_slots`` (the neighbour slots k
    its ``18 + 8 k`` observation reads);
  - card: ``kind`` (:data:`KINDS`), ``algo``, ``name``, ``library`` (its name, with its version or with
    ``library_version`` beside it), ``residual`` (``"none"``: no classical controller inside the policy),
    ``budget`` (:data:`BUDGET_KEYS`: frames, env or agent steps, iterations or generations; wall time),
    ``seeds`` (the training seeds), ``selection_seeds`` (the seeds that chose this policy; disjoint from every
    leaderboard scenario's, checked at export and at load), ``curve`` (the training curve: a list of rows, or
    the name of a CSV file beside the export), ``selected`` (how the policy was picked: text or an object),
    ``train_config`` (an object), ``stages`` (optional: a curriculum's configurations, first stage first, a
    list of objects) and ``extras`` (free-form).
    RLlib exports written before the card (``kind`` ``rllib-ppo-actor``) may lack the card keys and carry
    their own (:data:`RLLIB_KEYS`).

The deterministic action is the network's first A outputs through the head. :func:`export_mlp_policy` writes
an export from plain arrays (``[(W (out, in), b (out,)), ...]``); :func:`load_mlp_policy` rebuilds it with
torch alone and wraps it in :class:`~agents.sb3_policy.SB3Policy`, so it travels like a shipped SB3 agent
(fleet sizes, more neighbour slots, actuator envelopes, action modes). Both files together stay under
:data:`MAX_BYTES`. Every check runs before anything is returned: a bad file raises
:class:`~agents.sb3_policy.CheckpointError` naming the file, the key, the allowed values and the closest
spelling.
"""

from __future__ import annotations

import csv
import functools
import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from auv_formation_env.config import EnvConfig, make_config
from auv_formation_env.core.task import observation_dim
from auv_formation_env.errors import did_you_mean

from .sb3_policy import CheckpointError, CheckpointNotFoundError, SB3Policy, object_problem, obs_slots

__all__ = ["ACTIVATIONS", "BUDGET_KEYS", "CARD_KEYS", "EXPORT_FORMAT", "HEADS", "KINDS", "MAX_BYTES", "META_KEYS",
           "MLPPolicy", "OUTPUTS", "TorchActor", "build_actor", "evaluate_export", "export_kind", "export_mlp_policy",
           "export_arrays", "load_mlp_policy", "meta_path", "meta_problem", "plot_curve", "read_mlp_meta"]

EXPORT_FORMAT = 1
WEIGHTS_SUFFIX = ".pt"
MAX_BYTES = 2 * 2**20
RLLIB_KIND = "rllib-ppo-actor"
KINDS = (RLLIB_KIND, "benchmarl", "es")
HEADS = ("clip", "tanh")
OUTPUTS = ("mean_log_std", "mean")
RESIDUALS = ("none",)
#: activation name (RLlib's ``fcnet_activation`` spelling) -> torch module class name
ACTIVATIONS = {"tanh": "Tanh", "relu": "ReLU", "silu": "SiLU", "swish": "SiLU", "elu": "ELU", "linear": None}

NETWORK_KEYS = ("format", "obs_dim", "action_dim", "hidden", "activation", "output", "head", "log_std", "skip")
ENV_KEYS = ("env", "obs_slots")
#: the card: what the policy is, how it was trained and chosen (the keys ``export_mlp_policy(card=...)`` takes)
CARD_KEYS = ("kind", "algo", "name", "library", "library_version", "residual", "budget", "seeds", "selection_seeds",
             "curve", "selected", "train_config", "stages", "extras")
#: the run keys of the RLlib exports written before the card
RLLIB_KEYS = ("iterations", "env_steps", "ray_version", "checkpoint")
META_KEYS = NETWORK_KEYS + ENV_KEYS + CARD_KEYS + RLLIB_KEYS
#: what every export has (the RLlib ones written before the card included)
REQUIRED_KEYS = ("format", "kind", "algo", "env", "obs_dim", "action_dim", "obs_slots", "hidden", "activation",
                 "output")
#: what every export but a pre-card RLlib one has too
CARD_REQUIRED = ("library", "residual", "budget", "seeds", "selection_seeds", "curve")
BUDGET_KEYS = ("frames", "env_steps", "agent_steps", "iterations", "generations", "wall_s", "frames_per_s", "machine",
               "note")
_BUDGET_COUNTS = ("frames", "env_steps", "agent_steps", "iterations", "generations")


def meta_path(path: str | Path) -> Path:
    """The ``.json`` beside a ``.pt``."""
    return Path(path).with_suffix(".json")


def build_actor(obs_dim: int, hidden: list[int], activation: str, out_dim: int, skip: bool = False):
    """The exported network: ``Linear`` + activation per hidden size, then a ``Linear`` to ``out_dim``; with
    ``skip``, a ``SkipMLP`` that adds a bias-free ``Linear(obs_dim, out_dim)`` of the observation to it."""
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
    body = nn.Sequential(*layers)
    return _skip_mlp_class()(body, nn.Linear(obs_dim, out_dim, bias=False)) if skip else body


@functools.cache
def _skip_mlp_class() -> type:
    import torch.nn as nn

    class SkipMLP(nn.Module):
        """``body(x) + skip(x)``: an MLP with a linear map of its input added to its output (the ES policies'
        ``skip``, ``agents.es.MLPShapes``); its ``state_dict`` keys are ``body.*`` and ``skip.weight``."""

        def __init__(self, body: nn.Module, skip: nn.Module) -> None:
            super().__init__()
            self.body, self.skip = body, skip

        def forward(self, x):
            return self.body(x) + self.skip(x)

    return SkipMLP


def _linears(net: Any) -> list[Any]:
    """The ``Linear`` layers of a built actor's MLP, in order (its skip excluded)."""
    import torch.nn as nn

    body = net.body if hasattr(net, "body") else net
    return [m for m in body if isinstance(m, nn.Linear)]


# ---------------------------------------------------------------------------------------------------
# the metadata's checks (shared by the export and the loader)


def _is_int(x: Any, floor: int = 0) -> bool:
    return isinstance(x, int) and not isinstance(x, bool) and x >= floor


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _choice_problem(meta: dict[str, Any], key: str, allowed: Sequence[str]) -> str | None:
    value = meta[key]
    if value in allowed:
        return None
    return f"{key!r} must be one of {', '.join(allowed)}, got {value!r}{did_you_mean(value, allowed)}"


def _network_problem(meta: dict[str, Any]) -> str | None:
    for key, floor in (("obs_dim", 1), ("action_dim", 1), ("obs_slots", 0)):
        if not _is_int(meta[key], floor):
            return f"{key!r} must be an integer >= {floor}, got {meta[key]!r}"
    if observation_dim(meta["obs_slots"]) != meta["obs_dim"]:
        return (f"'obs_dim' {meta['obs_dim']} does not match 'obs_slots' {meta['obs_slots']} (an auv_formation_v0 "
                f"observation with k slots has {observation_dim(0)} + 8 k entries)")
    hidden = meta["hidden"]
    if not (isinstance(hidden, list) and all(_is_int(n, 1) for n in hidden)):
        return f"'hidden' must be a list of positive integers, got {hidden!r}"
    for key, allowed in (("activation", tuple(ACTIVATIONS)), ("output", OUTPUTS), ("head", HEADS)):
        problem = _choice_problem({"head": "clip", **meta}, key, allowed)
        if problem:
            return problem
    if not isinstance(meta.get("skip", False), bool):
        return f"'skip' must be true or false, got {meta['skip']!r}"
    log_std = meta.get("log_std")
    if log_std is not None and not (isinstance(log_std, list) and len(log_std) == meta["action_dim"]
                                    and all(_is_number(x) for x in log_std)):
        return f"'log_std' must be a list of {meta['action_dim']} finite numbers, got {log_std!r}"
    return None


def _env_problem(meta: dict[str, Any]) -> str | None:
    if not isinstance(meta["env"], dict):
        return f"'env' must be an object of environment keywords, got {type(meta['env']).__name__}"
    try:
        config = make_config(**meta["env"])
    except (TypeError, ValueError) as exc:
        return f"'env' is not a valid environment configuration: {exc}"
    if config.action_dim != meta["action_dim"]:
        return (f"'action_dim' is {meta['action_dim']!r} but 'env' has action_mode={config.action_mode!r} "
                f"({config.action_dim} entries)")
    return None


def _budget_problem(budget: Any) -> str | None:
    problem = object_problem(budget, BUDGET_KEYS)
    if problem:
        return f"'budget' {problem}"
    counts = [k for k in _BUDGET_COUNTS if k in budget]
    if not counts or "wall_s" not in budget:
        return (f"'budget' needs 'wall_s' and at least one of {', '.join(_BUDGET_COUNTS)}, got keys "
                f"{', '.join(budget) or 'none'}")
    bad = next((k for k in counts if not _is_int(budget[k])), None)
    if bad:
        return f"'budget.{bad}' must be a non-negative integer, got {budget[bad]!r}"
    for key in ("wall_s", "frames_per_s"):
        if key in budget and not (_is_number(budget[key]) and budget[key] >= 0):
            return f"'budget.{key}' must be a non-negative finite number, got {budget[key]!r}"
    return None


def _seeds_problem(meta: dict[str, Any], key: str) -> str | None:
    seeds = meta[key]
    if not (isinstance(seeds, list) and all(_is_int(s) for s in seeds)):
        return f"{key!r} must be a list of non-negative integers, got {seeds!r:.80}"
    if key == "seeds" and not seeds:
        return "'seeds' (the training seeds) must not be empty"
    return None


def leaderboard_seed_set() -> set[int]:
    """Every seed of every leaderboard scenario (the quick sets are their first seeds)."""
    from auv_formation_env.leaderboard.scenarios import LEADERBOARD_SCENARIOS

    return {int(x) for s in LEADERBOARD_SCENARIOS.values() for x in s.seeds}


def _selection_problem(meta: dict[str, Any]) -> str | None:
    problem = _seeds_problem(meta, "selection_seeds")
    if problem:
        return problem
    shared = sorted(set(meta["selection_seeds"]) & leaderboard_seed_set())
    if shared:
        return (f"'selection_seeds' must be disjoint from the leaderboard's seeds; {shared[:5]} are leaderboard "
                "seeds (choose the policy on seeds the leaderboard does not use, e.g. 50000 + k)")
    return None


def _curve_problem(curve: Any, folder: Path | None) -> str | None:
    if isinstance(curve, str):
        if not curve.endswith(".csv") or os.sep in curve or "/" in curve:
            return f"'curve' as a string must name a .csv file beside the export (no folder), got {curve!r}"
        if folder is not None and not (folder / curve).is_file():
            return f"'curve' names {curve!r}, but there is no such file beside the export in {str(folder)!r}"
        return None
    if not isinstance(curve, list):
        return f"'curve' must be a list of rows (objects of numbers) or a CSV file name, got {type(curve).__name__}"
    for i, row in enumerate(curve):
        if not (isinstance(row, dict) and row and all(isinstance(k, str) and (v is None or _is_number(v))
                                                      for k, v in row.items())):
            return f"'curve' row {i} must be an object of finite numbers (null for a missing value), got {row!r:.80}"
    return None


def _object_problem(meta: dict[str, Any], key: str) -> str | None:
    return None if isinstance(meta[key], dict) else f"{key!r} must be an object, got {type(meta[key]).__name__}"


def _card_problem(meta: dict[str, Any], folder: Path | None) -> str | None:
    """The card's checks; a pre-card RLlib export may lack the card keys (those it has are checked)."""
    legacy = meta["kind"] == RLLIB_KIND
    missing = [k for k in CARD_REQUIRED if k not in meta]
    if missing and not legacy:
        return (f"missing card key(s) {', '.join(map(repr, missing))} (a {meta['kind']} export has "
                f"{', '.join(CARD_REQUIRED)})")
    for key in ("algo", "name", "library", "library_version"):
        if key in meta and not (isinstance(meta[key], str) and (meta[key] or key == "name")):
            return f"{key!r} must be a non-empty string, got {meta[key]!r}"
    checks = (("residual", lambda: _choice_problem(meta, "residual", RESIDUALS)),
              ("budget", lambda: _budget_problem(meta["budget"])),
              ("seeds", lambda: _seeds_problem(meta, "seeds")),
              ("selection_seeds", lambda: _selection_problem(meta)),
              ("curve", lambda: _curve_problem(meta["curve"], folder)),
              ("selected", lambda: None if isinstance(meta["selected"], (str, dict)) else
               f"'selected' must be a string or an object, got {type(meta['selected']).__name__}"),
              ("stages", lambda: None if isinstance(meta["stages"], list) and all(
                  isinstance(stage, dict) for stage in meta["stages"]) else
               f"'stages' must be a list of objects (one configuration per stage), got {meta['stages']!r:.80}"),
              *((key, functools.partial(_object_problem, meta, key)) for key in ("train_config", "extras")))
    return next((p for key, check in checks if key in meta and (p := check())), None)


def meta_problem(meta: Any, folder: Path | None) -> str | None:
    """The first thing wrong with a parsed ``.json``, or None (``folder``: where a CSV curve must be)."""
    problem = object_problem(meta, META_KEYS)
    if problem:
        return problem
    missing = [k for k in REQUIRED_KEYS if k not in meta]
    if missing:
        return f"missing key(s) {', '.join(map(repr, missing))} (an export has {', '.join(REQUIRED_KEYS)})"
    if meta["format"] != EXPORT_FORMAT or not _is_int(meta["format"]):
        return f"'format' must be {EXPORT_FORMAT} (this version of agents), got {meta['format']!r}"
    problem = _choice_problem(meta, "kind", KINDS)
    if problem:
        return problem
    legacy_keys = [k for k in RLLIB_KEYS if k in meta]
    if legacy_keys and meta["kind"] != RLLIB_KIND:
        return f"key {legacy_keys[0]!r} belongs to {RLLIB_KIND} exports (put it in 'extras')"
    for check in (_network_problem, _env_problem):
        problem = check(meta)
        if problem:
            return problem
    return _card_problem(meta, folder)


def _check_meta(meta: Any, path: Path) -> dict[str, Any]:
    problem = meta_problem(meta, path.parent)
    if problem:
        raise CheckpointError(f"{str(meta_path(path))!r} is not a valid policy export: {problem}")
    return meta


def _check_files(path: Path) -> None:
    for p in (path, meta_path(path)):
        if not p.is_file():
            what = "policy file" if p == path else "metadata file"
            raise CheckpointNotFoundError(f"no {what} at {str(p)!r} (a policy export is a {WEIGHTS_SUFFIX} file with "
                                          "its .json beside it)")
    size = path.stat().st_size + meta_path(path).stat().st_size
    if size > MAX_BYTES:
        raise CheckpointError(f"{str(path)!r} and its .json are {size} bytes, over the limit of {MAX_BYTES} for a "
                              "policy export (a smaller network, or the curve in a CSV beside it)")


def _read_json(path: Path) -> Any:
    try:
        return json.loads(meta_path(path).read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{str(meta_path(path))!r} is corrupt (not UTF-8 JSON: {exc})") from exc


def export_kind(path: str | Path) -> Any:
    """The ``kind`` recorded in the ``.json`` beside ``path`` (not validated; :func:`read_mlp_meta` does)."""
    path = Path(path)
    _check_files(path)
    meta = _read_json(path)
    return meta.get("kind") if isinstance(meta, dict) else None


def read_mlp_meta(path: str | Path) -> dict[str, Any]:
    """The validated ``.json`` beside ``path`` (the ``.pt``); :class:`CheckpointError` naming the file and the
    key otherwise, :class:`CheckpointNotFoundError` when a file is missing."""
    path = Path(path)
    _check_files(path)
    return _check_meta(_read_json(path), path)


# ---------------------------------------------------------------------------------------------------
# export


def _layer_arrays(layers: Any) -> list[tuple[np.ndarray, np.ndarray]]:
    """``layers`` as float32 ``(W, b)`` pairs; ValueError for a chain whose shapes do not fit."""
    if not isinstance(layers, (list, tuple)) or not layers:
        raise ValueError(f"layers must be a non-empty list of (W (out, in), b (out,)) pairs, got "
                         f"{type(layers).__name__}")
    out: list[tuple[np.ndarray, np.ndarray]] = []
    width = None
    for i, pair in enumerate(layers):
        if not (isinstance(pair, (list, tuple)) and len(pair) == 2):
            raise ValueError(f"layers[{i}] must be a (W, b) pair, got {type(pair).__name__}")
        w, b = (np.asarray(x, dtype=np.float32) for x in pair)
        if w.ndim != 2 or b.shape != (w.shape[0],) or (width is not None and w.shape[1] != width):
            raise ValueError(f"layers[{i}] has W {w.shape} and b {b.shape}; W must be (out, in) with in = "
                             f"{width if width is not None else 'the observation width'} and b (out,)")
        if not (np.isfinite(w).all() and np.isfinite(b).all()):
            raise ValueError(f"layers[{i}] holds NaN or infinite weights")
        out.append((w, b))
        width = w.shape[0]
    return out


def _output_kind(out_dim: int, action_dim: int) -> str:
    if out_dim == action_dim:
        return "mean"
    if out_dim == 2 * action_dim:
        return "mean_log_std"
    raise ValueError(f"the last layer has {out_dim} outputs; the env's actions have {action_dim} (give {action_dim} "
                     f"means, or {2 * action_dim}: means then log standard deviations)")


def _json_safe(value: Any) -> Any:
    """NaN and infinities as null (strict JSON), recursively; numpy scalars as Python numbers."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _write_atomic(path: Path, write: Any) -> None:
    tmp = path.with_name(f"{path.name}.tmp{os.getpid()}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def export_mlp_policy(path: str | Path, layers: list[tuple[np.ndarray, np.ndarray]], *, activation: str, head: str,
                      env: dict[str, Any], card: dict[str, Any], log_std: Sequence[float] | None = None,
                      skip: np.ndarray | None = None) -> Path:
    """Write an MLP policy to ``path`` (``.pt``) and its ``.json`` beside it; returns the ``.pt`` path.

    ``layers``: ``[(W (out, in), b (out,)), ...]``, the activation between them; the last layer gives the
    action's A means (or A means then A log standard deviations). ``head``: ``"clip"`` or ``"tanh"``
    (:data:`HEADS`). ``env``: the ``make_config`` keywords it was trained for. ``card``: the keys of
    :data:`CARD_KEYS` (``kind``, ``algo``, ``library``, ``library_version``, ``residual``, ``budget``, ``seeds``,
    ``selection_seeds``, ``curve`` required; ``name``, ``extras`` optional). ``log_std``: an optional
    state-independent log standard deviation per action entry (for sampled actions). ``skip``: an optional
    ``(out, obs_dim)`` matrix whose product with the observation adds to the last layer's output (network key
    ``skip``: true).

    Everything is checked as the loader checks it (the selection seeds against the leaderboard's included)
    before a file is written; ValueError names the key. The files are written atomically and removed again if
    together they exceed :data:`MAX_BYTES`.
    """
    import torch

    path = Path(path).with_suffix(WEIGHTS_SUFFIX)
    arrays = _layer_arrays(layers)
    if not isinstance(card, dict):
        raise TypeError(f"card must be a dict with keys {', '.join(CARD_KEYS)}, got {type(card).__name__}")
    problem = object_problem(card, CARD_KEYS)
    if problem:
        raise ValueError(f"cannot export {str(path)!r}: the card {problem}")
    if not isinstance(env, dict):
        raise TypeError(f"env must be a dict of environment keywords, got {type(env).__name__}")
    try:
        action_dim = make_config(**env).action_dim
    except (TypeError, ValueError) as exc:
        raise ValueError(f"cannot export {str(path)!r}: 'env' is not a valid environment configuration: {exc}") from exc
    obs_dim = int(arrays[0][0].shape[1])
    meta: dict[str, Any] = {
        "format": EXPORT_FORMAT, **_json_safe(card), "env": dict(env), "obs_dim": obs_dim, "action_dim": action_dim,
        "obs_slots": obs_slots(obs_dim, {}), "hidden": [int(w.shape[0]) for w, _ in arrays[:-1]],
        "activation": activation, "output": _output_kind(int(arrays[-1][0].shape[0]), action_dim), "head": head}
    if log_std is not None:
        meta["log_std"] = [float(x) for x in log_std]
    skip_w = None if skip is None else _skip_array(skip, int(arrays[-1][0].shape[0]), obs_dim)
    if skip_w is not None:
        meta["skip"] = True
    problem = meta_problem(meta, path.parent if isinstance(card.get("curve"), str) else None)
    if problem:
        raise ValueError(f"cannot export {str(path)!r}: {problem}")
    net = build_actor(obs_dim, meta["hidden"], activation, int(arrays[-1][0].shape[0]), skip_w is not None)
    with torch.no_grad():
        for target, (w, b) in zip(_linears(net), arrays, strict=True):
            target.weight.copy_(torch.from_numpy(w))
            target.bias.copy_(torch.from_numpy(b))
        if skip_w is not None:
            net.skip.weight.copy_(torch.from_numpy(skip_w))
    return write_export(path, net, meta)


def _skip_array(skip: Any, out_dim: int, obs_dim: int) -> np.ndarray:
    w = np.asarray(skip, dtype=np.float32)
    if w.shape != (out_dim, obs_dim):
        raise ValueError(f"skip has shape {w.shape}; it must be (out, obs_dim) = ({out_dim}, {obs_dim})")
    if not np.isfinite(w).all():
        raise ValueError("skip holds NaN or infinite weights")
    return w


def write_export(path: Path, net: Any, meta: dict[str, Any]) -> Path:
    """Write a checked network and its metadata (atomically each); both removed again if over :data:`MAX_BYTES`."""
    import torch

    path.parent.mkdir(parents=True, exist_ok=True)
    _write_atomic(path, lambda p: torch.save(net.state_dict(), p))
    _write_atomic(meta_path(path), lambda p: p.write_text(json.dumps(meta, indent=1), encoding="utf-8"))
    size = path.stat().st_size + meta_path(path).stat().st_size
    if size > MAX_BYTES:
        path.unlink()
        meta_path(path).unlink()
        raise ValueError(f"the export {str(path)!r} would be {size} bytes, over the limit of {MAX_BYTES} (a smaller "
                         "network, or the curve as a CSV beside it)")
    return path


# ---------------------------------------------------------------------------------------------------
# loading


def _load_network(path: Path, meta: dict[str, Any]):
    import torch

    out_dim = meta["action_dim"] * (2 if meta["output"] == "mean_log_std" else 1)
    net = build_actor(meta["obs_dim"], meta["hidden"], meta["activation"], out_dim, meta.get("skip", False))
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
        net.load_state_dict(state)
    except Exception as exc:  # noqa: BLE001 - pickle / zip / shape errors of a corrupt or foreign file
        text = " ".join(str(exc).split())[:300]
        raise CheckpointError(f"{str(path)!r} does not hold the network its {meta_path(path).name} describes "
                              f"({type(exc).__name__}: {text})") from exc
    if not all(bool(torch.isfinite(p).all()) for p in net.parameters()):
        raise CheckpointError(f"{str(path)!r} holds NaN or infinite weights")
    net.eval()
    return net


def export_arrays(path: str | Path) -> tuple[dict[str, Any], list[tuple[np.ndarray, np.ndarray]], np.ndarray | None]:
    """An export's validated metadata, its MLP layers ``[(W (out, in), b (out,)), ...]`` and its skip
    (``(out, obs_dim)``, or None) as float32 arrays: what :func:`export_mlp_policy` was given (``agents.es``
    starts a run from them)."""
    path = Path(path)
    meta = read_mlp_meta(path)
    net = _load_network(path, meta)
    layers = [(m.weight.detach().numpy().copy(), m.bias.detach().numpy().copy()) for m in _linears(net)]
    skip = net.skip.weight.detach().numpy().copy() if meta.get("skip", False) else None
    return meta, layers, skip


def _head(x: np.ndarray, head: str) -> np.ndarray:
    return np.tanh(x) if head == "tanh" else np.clip(x, -1.0, 1.0)


class TorchActor:
    """The exported network with the two things :class:`~agents.sb3_policy.SB3Policy` reads of a model: its
    ``observation_space`` / ``action_space`` and ``predict(obs, deterministic) -> (actions, None)``; the
    deterministic action is the means through the head."""

    def __init__(self, net: Any, meta: dict[str, Any]) -> None:
        import gymnasium

        self.net = net
        self.action_dim = int(meta["action_dim"])
        self.output = meta["output"]
        self.head = meta.get("head", "clip")
        log_std = meta.get("log_std")
        self.log_std = None if log_std is None else np.asarray(log_std, dtype=np.float64)
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (int(meta["obs_dim"]),), np.float32)
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (self.action_dim,), np.float32)
        self.rng = np.random.default_rng()

    def forward(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Means (N, A) before the head, and log standard deviations (N, A) or None (no noise model)."""
        import torch

        with torch.no_grad():
            out = self.net(torch.as_tensor(np.asarray(obs, dtype=np.float32))).numpy().astype(np.float64)
        mean = out[:, : self.action_dim]
        if self.output == "mean_log_std":
            return mean, out[:, self.action_dim:]
        return mean, None if self.log_std is None else np.broadcast_to(self.log_std, mean.shape)

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, None]:
        mean, log_std = self.forward(obs)
        if deterministic:
            return _head(mean, self.head), None
        if log_std is None:
            raise ValueError("this export has no noise model (output 'mean' without 'log_std'): it gives "
                             "deterministic actions only")
        return _head(mean + np.exp(log_std) * self.rng.standard_normal(mean.shape), self.head), None


def card_of(meta: dict[str, Any]) -> dict[str, Any]:
    """The card keys (and the pre-card RLlib run keys) of a validated export's metadata."""
    return {k: meta[k] for k in (*CARD_KEYS, *RLLIB_KEYS) if k in meta}


class MLPPolicy(SB3Policy):
    """An exported MLP policy with the baselines' interface (``reset``, ``policy(obs, infos)``, ``predict``,
    ``can_run``); ``reset(seed)`` also seeds the sampling of ``deterministic=False`` actions; ``card`` is the
    export's card."""

    def __init__(self, model: TorchActor, meta: dict[str, Any], config: EnvConfig | None = None,
                 name: str = "") -> None:
        policy_meta = {"algo": meta["algo"], "env": meta["env"], "obs_slots": meta["obs_slots"],
                       "name": meta.get("name", ""), "hidden": meta["hidden"], "activation": meta["activation"],
                       "kind": meta["kind"], "head": meta.get("head", "clip")}
        super().__init__(model, policy_meta, config=config, name=name or meta.get("name") or meta["algo"])
        self.card = card_of(meta)

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self.model.rng = np.random.default_rng(seed)

    def __repr__(self) -> str:
        m = self.meta
        return f"MLPPolicy({self.name!r}, {m['algo']} ({m['kind']}), {m['hidden']} {m['activation']}, head {m['head']})"


def _default_name(meta: dict[str, Any], path: Path) -> str:
    """The card's ``name``; else an RLlib run's folder (its file is always ``policy.pt``) or the file's stem."""
    return meta.get("name") or (path.resolve().parent.name if meta["kind"] == RLLIB_KIND else path.stem)


def load_mlp_policy(path: str | Path, config: EnvConfig | None = None, name: str = "",
                    cls: type[MLPPolicy] = MLPPolicy) -> MLPPolicy:
    """The policy exported to ``path`` (the ``.pt``, its ``.json`` beside it), acting in ``config`` (None: the
    config it was trained for); ``name`` defaults to the card's, then the file's stem (an RLlib run's folder).
    Errors:
    :class:`CheckpointNotFoundError` for a missing file, :class:`CheckpointError` (a ``ValueError``) naming the
    file for invalid metadata, weights that do not match it, or a config the policy cannot act in;
    ``TypeError`` for a config of the wrong type. ``cls``: the policy class (a subclass of :class:`MLPPolicy`)."""
    if config is not None and not isinstance(config, EnvConfig):
        raise TypeError(f"config must be an EnvConfig (env.config) or None, got {type(config).__name__}")
    path = Path(path)
    if path.suffix != WEIGHTS_SUFFIX:
        raise CheckpointError(f"{str(path)!r}: a policy export is a {WEIGHTS_SUFFIX} file (with its .json beside it), "
                              f"got {path.suffix or 'no extension'!r}")
    meta = read_mlp_meta(path)
    net = _load_network(path, meta)
    try:
        return cls(TorchActor(net, meta), meta, config=config, name=name or _default_name(meta, path))
    except ValueError as exc:
        raise CheckpointError(f"{str(path)!r}: {exc}") from exc


# ---------------------------------------------------------------------------------------------------
# a held-out evaluation for the card, as the SB3 cards have


def evaluate_export(policy: MLPPolicy, seeds: Sequence[int], compare: Sequence[str] = ("zero", "pd")) -> dict[str, Any]:
    """The SB3 cards' evaluation (``agents.evaluate``: one episode per seed on the config the policy was trained
    for, at its own horizon, deterministic actions) of an export against ``compare`` (``zero``, ``random`` or a
    baseline controller, tuned): mean and per-seed episode returns, mean position error, terminated fraction."""
    from .evaluate import evaluate_actor, evaluate_named

    def act(obs: np.ndarray) -> np.ndarray:
        return policy.model.predict(policy.adapt_observation(obs))[0]

    config = policy.trained
    ev = {"export": evaluate_actor(act, config, seeds), **{k: evaluate_named(k, config, seeds) for k in compare}}
    return {
        "seeds": [int(s) for s in seeds],
        "metric": f"mean over the {len(seeds)} seeds of the episode return (sum over steps of the agents' mean "
                  "reward), deterministic policy, the training config at its own horizon",
        "mean_return": {k: round(v["mean_return"], 2) for k, v in ev.items()},
        "returns_per_seed": {k: v["returns"] for k, v in ev.items()},
        "mean_pos_error_m": {k: round(v["mean_pos_error_m"], 3) for k, v in ev.items()},
        "terminated_fraction": {k: v["terminated_fraction"] for k, v in ev.items()},
    }


# ---------------------------------------------------------------------------------------------------
# the card's curve as a figure


def curve_rows(path: str | Path) -> list[dict[str, float]]:
    """The training curve of a (validated) export: its rows, or those of the CSV it names (NaN for null)."""
    path = Path(path)
    curve = read_mlp_meta(path).get("curve", [])
    if isinstance(curve, str):
        with (path.parent / curve).open(newline="") as f:
            return [{k: float(v) if v not in ("", None) else math.nan for k, v in row.items()}
                    for row in csv.DictReader(f)]
    return [{k: math.nan if v is None else float(v) for k, v in row.items()} for row in curve]


#: the curve keys :func:`plot_curve` draws by default: the first of each group that the rows hold
DEFAULT_PANELS = ((("rms_error", "select_rms"), "RMS slot error (m)"), (("return", "select_return"), "episode return"))


def _panels(rows: list[dict[str, float]]) -> list[tuple[str, str]]:
    keys = {k for r in rows for k in r}
    return [(next((k for k in group if k in keys), group[0]), label) for group, label in DEFAULT_PANELS]


def plot_curve(path: str | Path, png: str | Path | None = None, x: str = "frames",
               panels: Sequence[tuple[str, str]] | None = None) -> Path:
    """Draw an export's training curve (its card's ``curve``: ``x`` against each panel's ``(key, label)``;
    default :data:`DEFAULT_PANELS`: the RMS metric and the return, BenchMARL's or ``agents.es``'s names) to
    ``png`` (default: the ``.png`` beside the export); returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import EngFormatter

    path = Path(path)
    meta = read_mlp_meta(path)
    rows = curve_rows(path)
    panels = _panels(rows) if panels is None else panels
    fig, axes = plt.subplots(1, len(panels), figsize=(4.5 * len(panels), 3.2), dpi=90)
    for ax, (key, label) in zip(np.atleast_1d(axes), panels, strict=True):
        pts = [(r[x], r[key]) for r in rows if x in r and key in r]
        if pts:
            ax.plot(*zip(*pts, strict=True), "o-")
        ax.set(xlabel=x.replace("_", " "), ylabel=label, title=f"{meta['algo']} ({meta['kind']})")
        ax.title.set_fontsize(9)
        if "rms" in key and pts and all(v > 0 for _, v in pts):  # errors span metres to centimetres
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))
    fig.suptitle(f"{meta.get('name') or path.stem}: selection seeds, deterministic policy", fontsize=9)
    fig.tight_layout()
    out = Path(png) if png is not None else path.with_suffix(".png")
    fig.savefig(out)
    plt.close(fig)
    return out
