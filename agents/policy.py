"""Saving SB3 models with their environment metadata, and loading them as baseline-style policies.

A model saved by :func:`save_model` is a normal SB3 ``.zip`` with one extra member, ``auv_meta.json``
(SB3 ignores it): the algorithm, the environment keywords it was trained for (scenario, ``n_agents``),
the observation / action sizes and the residual setup (base controller, scale, preset) if any.
:class:`SB3Policy` wraps a loaded model in the interface of the classical baselines.
"""

from __future__ import annotations

import difflib
import json
import math
import zipfile
import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from auv_formation_env.config import EnvConfig, make_config
from auv_formation_env.core.task import observation_dim
from auv_formation_env.policy import FleetPolicy

__all__ = [
    "ALGOS",
    "META_KEYS",
    "META_NAME",
    "CheckpointError",
    "CheckpointNotFoundError",
    "SB3Policy",
    "algo_class",
    "load_model",
    "read_meta",
    "save_model",
    "validate_meta",
]

META_NAME = "auv_meta.json"
META_FORMAT = 1
ALGOS = ("ppo", "sac", "td3")
#: every key ``auv_meta.json`` may hold (``agents.train`` writes them; ``name`` is optional)
META_KEYS = ("format", "algo", "env", "train_env", "residual", "net_arch", "train_config", "obs_dim", "action_dim",
             "steps", "name")
RESIDUAL_KEYS = ("base", "scale", "preset")
# the module of the SB3 policy class each algorithm saves (PPO's ActorCriticPolicy lives in common.policies)
_POLICY_MODULES = {
    "stable_baselines3.common.policies": "ppo",
    "stable_baselines3.ppo.policies": "ppo",
    "stable_baselines3.sac.policies": "sac",
    "stable_baselines3.td3.policies": "td3",
}
_ALGO_LIST = ", ".join(a.upper() for a in ALGOS)


class CheckpointError(ValueError):
    """A checkpoint that cannot be loaded; the message names the file, what is wrong and the allowed values."""


class CheckpointNotFoundError(CheckpointError, FileNotFoundError):
    """No checkpoint file at the given path (also a ``FileNotFoundError``)."""


def did_you_mean(value: Any, allowed: Sequence[str]) -> str:
    """``"; did you mean 'x'?"`` for the allowed spelling closest to ``value`` (case-insensitive), or ``""``."""
    if not isinstance(value, str):
        return ""
    lowered = {a.lower(): a for a in allowed}
    match = lowered.get(value.lower()) or next(iter(difflib.get_close_matches(value, list(allowed), n=1, cutoff=0.6)),
                                               None)
    return f"; did you mean {match!r}?" if match is not None and match != value else ""


def algo_class(name: str):
    """The SB3 class of ``"ppo"``, ``"sac"`` or ``"td3"`` (any case)."""
    import stable_baselines3 as sb3

    key = name.lower() if isinstance(name, str) else name
    if key not in ALGOS:
        raise ValueError(f"algorithm must be one of {_ALGO_LIST}, got {name!r}{did_you_mean(name, ALGOS)}")
    return {"ppo": sb3.PPO, "sac": sb3.SAC, "td3": sb3.TD3}[key]


def save_model(model: Any, path: str | Path, meta: dict[str, Any]) -> Path:
    """``model.save(path)`` and add ``auv_meta.json``; returns the ``.zip`` path."""
    path = Path(path)
    if path.suffix != ".zip":
        path = path.with_name(path.name + ".zip")
    path.parent.mkdir(parents=True, exist_ok=True)
    model.save(path)
    with zipfile.ZipFile(path, "a") as z:
        z.writestr(META_NAME, json.dumps({"format": META_FORMAT, **meta}, indent=1))
    return path


# ---------------------------------------------------------------------------------------------------
# reading and checking a checkpoint file


def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _config_problem(value: Any, key: str) -> str | None:
    """Why ``value`` (the ``env`` / ``train_env`` entry) is not a valid ``make_config`` keyword set."""
    if not isinstance(value, dict):
        return f"{key!r} must be an object of environment keywords, got {type(value).__name__}"
    try:
        make_config(**value)
    except (TypeError, ValueError) as exc:
        return f"{key!r} is not a valid environment configuration: {exc}"
    return None


def _residual_problem(res: Any) -> str | None:
    """Why ``res`` (the ``residual`` entry) is not ``null`` or ``{base, scale, preset}`` of a known controller."""
    if res is None:
        return None
    if not isinstance(res, dict):
        return f"'residual' must be null or an object with keys {', '.join(RESIDUAL_KEYS)}, got {type(res).__name__}"
    unknown = [k for k in res if k not in RESIDUAL_KEYS]
    if unknown:
        return (f"unknown key {unknown[0]!r} in 'residual'; allowed: {', '.join(RESIDUAL_KEYS)}"
                f"{did_you_mean(unknown[0], RESIDUAL_KEYS)}")
    scale = res.get("scale")
    if not (isinstance(scale, (int, float)) and not isinstance(scale, bool) and math.isfinite(scale) and scale > 0):
        return f"'residual.scale' must be a positive finite number, got {scale!r}"
    import baselines

    base, preset = res.get("base"), res.get("preset", "tuned")
    if base not in baselines.REGISTRY:
        names = sorted(baselines.REGISTRY)
        return f"'residual.base' must be one of {', '.join(names)}, got {base!r}{did_you_mean(base, names)}"
    presets = list(getattr(baselines.REGISTRY[base], "PRESETS", None) or ("tuned",))
    if preset not in presets:
        return f"'residual.preset' must be one of {', '.join(presets)}, got {preset!r}{did_you_mean(preset, presets)}"
    return None


def _meta_problem(meta: Any) -> str | None:
    """The first thing wrong with a parsed ``auv_meta.json``, or None."""
    if not isinstance(meta, dict):
        return f"must be a JSON object, got {type(meta).__name__}"
    unknown = [k for k in meta if k not in META_KEYS]
    if unknown:
        return f"unknown key {unknown[0]!r}; allowed: {', '.join(META_KEYS)}{did_you_mean(unknown[0], META_KEYS)}"
    if meta.get("format", META_FORMAT) != META_FORMAT or not _is_int(meta.get("format", META_FORMAT)):
        return f"'format' must be {META_FORMAT} (this version of agents), got {meta['format']!r}"
    algo = meta.get("algo")
    if algo not in ALGOS:
        got = "no 'algo'" if "algo" not in meta else f"got {algo!r}{did_you_mean(algo, ALGOS)}"
        return f"'algo' (the algorithm) must be one of {', '.join(ALGOS)} ({_ALGO_LIST}); {got}"
    for key in ("env", "train_env"):
        problem = _config_problem(meta[key], key) if key in meta else None
        if problem:
            return problem
    for key in ("obs_dim", "action_dim", "steps"):
        if key in meta and not (_is_int(meta[key]) and meta[key] >= (0 if key == "steps" else 1)):
            return f"{key!r} must be a {'non-negative' if key == 'steps' else 'positive'} integer, got {meta[key]!r}"
    arch = meta.get("net_arch")
    if arch is not None and not (isinstance(arch, list) and all(_is_int(n) and n > 0 for n in arch)):
        return f"'net_arch' must be a list of positive integers, got {arch!r}"
    for key, kind in (("train_config", dict), ("name", str)):
        if key in meta and not isinstance(meta[key], kind):
            return f"{key!r} must be a{'n object' if kind is dict else ' string'}, got {type(meta[key]).__name__}"
    return _residual_problem(meta.get("residual"))


def validate_meta(meta: Any, path: str | Path) -> dict[str, Any]:
    """``meta`` if it is a valid ``auv_meta.json`` (known keys, types, algorithm, environment keywords,
    residual setup); else :class:`CheckpointError` naming ``path``, the key and the allowed values."""
    problem = _meta_problem(meta)
    if problem:
        raise CheckpointError(f"{str(path)!r}: {META_NAME} is invalid: {problem}")
    return meta


def _saved_algo(data: Any) -> str | None:
    """The algorithm a model's ``data`` entry was saved by, from its policy class's module (None: unknown)."""
    policy_class = data.get("policy_class") if isinstance(data, dict) else None
    module = policy_class.get("__module__") if isinstance(policy_class, dict) else None
    return _POLICY_MODULES.get(module)


def _zip_members(path: Path) -> tuple[list[str], str | None, dict[str, bytes]]:
    """The member names, the first member failing its CRC check (None: all good) and the bytes of the
    ``auv_meta.json`` and ``data`` members."""
    with zipfile.ZipFile(path) as z:
        names = z.namelist()
        bad = z.testzip()
        return names, bad, {n: z.read(n) for n in (META_NAME, "data") if n in names}


def _parse_json(raw: bytes) -> Any:
    return json.loads(raw.decode("utf-8"))


def _read_archive(path: Path) -> tuple[dict[str, Any], Any]:
    """``(meta, data)`` of a checkpoint: the parsed ``auv_meta.json`` and SB3 ``data`` entries, after a CRC
    check of every member."""
    not_sb3 = f"{str(path)!r} is not a valid SB3 checkpoint"
    try:
        names, bad, members = _zip_members(path)
    except PermissionError as exc:
        raise CheckpointError(f"cannot read the checkpoint {str(path)!r}: {exc.strerror}") from exc
    except (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError, ValueError, OSError) as exc:
        raise CheckpointError(f"{not_sb3} (not a valid model file: not a zip archive, or corrupt or truncated: "
                              f"{exc})") from exc
    if "data" not in names or "policy.pth" not in names:
        missing = "data" if "data" not in names else "policy.pth"
        raise CheckpointError(f"{not_sb3}: a zip archive without the {missing!r} entry, so not a "
                              "stable-baselines3 model (or a truncated file)")
    if bad is not None:
        raise CheckpointError(f"{not_sb3}: its member {bad!r} is corrupt (CRC mismatch)")
    if META_NAME not in names:
        raise CheckpointError(
            f"{str(path)!r} is an SB3 model without {META_NAME}: it was not saved by agents.train "
            "(save it with agents.policy.save_model to attach the environment metadata)"
        )
    try:
        meta = _parse_json(members[META_NAME])
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{str(path)!r}: {META_NAME} is corrupt (not UTF-8 JSON: {exc})") from exc
    try:
        data = _parse_json(members["data"])
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{not_sb3}: its 'data' entry is not UTF-8 JSON ({exc})") from exc
    return meta, data


def _check_file(path: Path) -> None:
    if not path.exists():
        hint = f"; did you mean {str(path) + '.zip'!r}?" if path.suffix != ".zip" and Path(f"{path}.zip").is_file() \
            else ""
        raise CheckpointNotFoundError(f"no checkpoint file at {str(path)!r}{hint}")
    if not path.is_file():
        raise CheckpointError(f"{str(path)!r} is a folder, not a checkpoint file (give the path of a .zip)")


def read_meta(path: str | Path) -> dict[str, Any]:
    """The validated ``auv_meta.json`` of a saved model; :class:`CheckpointError` (a ``ValueError``) for a
    corrupt, truncated or foreign file or invalid metadata, :class:`CheckpointNotFoundError` (also a
    ``FileNotFoundError``) for a missing one."""
    path = Path(path)
    _check_file(path)
    meta, data = _read_archive(path)
    validate_meta(meta, path)
    saved = _saved_algo(data)
    if saved is not None and saved != meta["algo"]:
        raise CheckpointError(
            f"{str(path)!r}: {META_NAME} says algo={meta['algo']!r} but the model in the file is a "
            f"{saved.upper()} model (policy class from {data['policy_class']['__module__']}); set 'algo' to "
            f"{saved!r} (allowed: {', '.join(ALGOS)})"
        )
    return meta


def _check_sizes(model: Any, meta: dict[str, Any], path: Path) -> None:
    for key, space in (("obs_dim", model.observation_space), ("action_dim", model.action_space)):
        got = int(space.shape[0]) if getattr(space, "shape", None) else None
        if key in meta and got != meta[key]:
            raise CheckpointError(f"{str(path)!r}: {META_NAME} says {key}={meta[key]} but the model's "
                                  f"{'observation' if key == 'obs_dim' else 'action'} space has size {got}")


def load_model(path: str | Path, env: Any = None, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
    """Load ``(model, meta)`` from a ``.zip`` saved by :func:`save_model` (CPU).

    Everything is checked before the model is returned (the archive, the metadata, the algorithm against
    the saved policy class, the network against the metadata's sizes), so a failure leaves nothing loaded:
    :class:`CheckpointError` names the file and what is wrong.
    """
    path = Path(path)
    meta = read_meta(path)
    cls = algo_class(meta["algo"])
    try:
        model = cls.load(str(path), env=env, device="cpu", **kwargs)
    except (ValueError, KeyError, AttributeError) as exc:
        if env is not None and isinstance(exc, ValueError):
            raise CheckpointError(f"the {meta['algo'].upper()} model in {str(path)!r} does not fit the env "
                                  f"given: {exc}") from exc
        raise CheckpointError(f"{str(path)!r} is not a valid SB3 checkpoint: loading it as {meta['algo'].upper()} "
                              f"failed ({type(exc).__name__}: {exc})") from exc
    except Exception as exc:  # noqa: BLE001 - torch / pickle errors of a corrupt policy.pth or variables file
        raise CheckpointError(f"{str(path)!r} is not a valid SB3 checkpoint: its weights cannot be read "
                              f"({type(exc).__name__}: {_first_line(exc)})") from exc
    _check_sizes(model, meta, path)
    return model, meta


def _first_line(exc: BaseException, limit: int = 160) -> str:
    text = str(exc).strip()
    line = text.splitlines()[0] if text else ""
    return line if len(line) <= limit else line[: limit - 3] + "..."


def env_config_from_meta(meta: dict[str, Any]) -> EnvConfig:
    """The evaluation config a model was trained for (its scenario and keywords, default horizon)."""
    return make_config(**meta.get("env", {}))


def _check_action_units(name: str, trained: EnvConfig, target: EnvConfig) -> None:
    """A normalised action means tau = a * tau_max (or -tau_min): refuse a config where that unit differs
    (e.g. the paper presets' 1e6 N "unlimited" scale), since the policy would command other forces."""
    got, want = np.stack(target.tau_scale()), np.stack(trained.tau_scale())
    if not np.allclose(got, want):
        raise ValueError(
            f"model {name!r} was trained with action units tau_max={want[0].tolist()}, -tau_min={want[1].tolist()} "
            f"(N, N, N m); this config gives {got[0].tolist()}, {got[1].tolist()} "
            f"(actuator_limits={target.actuator_limits}); an action would mean a different force"
        )


class SB3Policy(FleetPolicy):
    """A trained SB3 model with the classical baselines' interface.

    ``reset(seed)``; ``policy(observations, infos) -> {agent: action}`` for a PettingZoo parallel env;
    ``predict(observation, state=None, episode_start=None, deterministic=True, info=None)`` SB3-style, with
    ``observation`` a dict (returns a dict) or an ``(N, D)`` array (returns ``(N, A)``). Residual models need
    the env's ``infos`` (their base controller reads ``eta``, ``nu``, ``eta_d``, ``messages``, ...).
    """

    def __init__(self, model: Any, meta: dict[str, Any], config: EnvConfig | None = None, name: str = "") -> None:
        self.model = model
        self.meta = meta
        self.name = name or meta.get("name", meta["algo"])
        self.config = env_config_from_meta(meta) if config is None else config
        c = self.config
        self.agents = [f"auv_{i}" for i in range(c.n_agents)]
        residual = meta.get("residual")
        self.residual_scale = float(residual["scale"]) if residual else 0.0
        self.base_name = residual["base"] if residual else None
        d_env = observation_dim(c.n_neighbors_observed)
        d_model = int(model.observation_space.shape[0])
        want = d_env + (c.action_dim if residual else 0)
        if d_model != want or int(model.action_space.shape[0]) != c.action_dim:
            raise ValueError(
                f"model {self.name!r} expects observations of size {d_model} and actions of size "
                f"{model.action_space.shape[0]} (trained for {meta.get('env')}), but this config gives "
                f"{want} and {c.action_dim} (n_agents={c.n_agents}, n_neighbors={c.n_neighbors}, "
                f"action_mode={c.action_mode!r})"
            )
        _check_action_units(self.name, env_config_from_meta(meta), c)
        self.base = None
        if residual:
            import baselines

            self.base = baselines.make_controller(residual["base"], c, preset=residual.get("preset", "tuned"))

    def reset(self, seed: int | None = None) -> None:
        if self.base is not None:
            self.base.reset(seed)

    def act(self, observation: np.ndarray | None, infos: dict | None, deterministic: bool = True) -> np.ndarray:
        """Actions (N, A) from the stacked observations (N, D); residual models also read ``infos``."""
        if observation is None:
            raise ValueError(f"policy {self.name!r} needs the observations")
        obs = np.asarray(observation, dtype=np.float32).reshape(len(self.agents), -1)
        if self.base is None:
            a, _ = self.model.predict(obs, deterministic=deterministic)
            return np.clip(a, -1.0, 1.0).astype(np.float32)
        if not infos:
            raise ValueError(f"residual policy {self.name!r} needs the env's infos dict (info=infos)")
        base = np.clip(self.base.act(None, infos).astype(np.float64), -1.0, 1.0)
        a, _ = self.model.predict(np.concatenate([obs, base], axis=1).astype(np.float32), deterministic=deterministic)
        return np.clip(base + self.residual_scale * np.clip(a, -1.0, 1.0), -1.0, 1.0).astype(np.float32)

    def __repr__(self) -> str:
        base = f", residual over {self.base_name!r} x {self.residual_scale}" if self.base_name else ""
        return f"SB3Policy({self.name!r}, {self.meta['algo'].upper()}{base})"
