"""Saving SB3 models with their environment metadata, and loading them as baseline-style policies.

A model saved by :func:`save_model` is a normal SB3 ``.zip`` with one extra member, ``auv_meta.json``
(SB3 ignores it): the algorithm, the environment keywords it was trained for (scenario, ``n_agents``),
the observation / action sizes and the residual setup (base controller, scale, preset) if any.
:class:`SB3Policy` wraps a loaded model in the interface of the classical baselines.
"""

from __future__ import annotations

import json
import math
import os
import zipfile
import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from auv_formation_env.config import EnvConfig, make_config
from auv_formation_env.core.task import OWN_DIM, PER_NEIGHBOR, observation_dim
from auv_formation_env.errors import did_you_mean
from auv_formation_env.policy import FleetPolicy, capabilities_allow

from .features import FEATURE_SETS, extra_dim, policy_input

__all__ = [
    "ALGOS",
    "META_KEYS",
    "META_NAME",
    "CheckpointError",
    "CheckpointNotFoundError",
    "SB3Policy",
    "algo_class",
    "ActionConverter",
    "load_model",
    "obs_slots",
    "read_meta",
    "save_model",
    "validate_meta",
]

META_NAME = "auv_meta.json"
META_FORMAT = 1
ALGOS = ("ppo", "sac", "td3")
#: every key ``auv_meta.json`` may hold (``agents.train`` writes them; ``name`` is optional)
META_KEYS = ("format", "algo", "env", "train_env", "residual", "net_arch", "train_config", "obs_dim", "action_dim",
             "obs_slots", "steps", "name", "features", "mixture")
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


def algo_class(name: str):
    """The SB3 class of ``"ppo"``, ``"sac"`` or ``"td3"`` (any case)."""
    import stable_baselines3 as sb3

    key = name.lower() if isinstance(name, str) else name
    if key not in ALGOS:
        raise ValueError(f"algorithm must be one of {_ALGO_LIST}, got {name!r}{did_you_mean(name, ALGOS)}")
    return {"ppo": sb3.PPO, "sac": sb3.SAC, "td3": sb3.TD3}[key]


def save_model(model: Any, path: str | Path, meta: dict[str, Any]) -> Path:
    """``model.save(path)`` with ``auv_meta.json`` added, written to a temporary file and renamed into place
    (atomic: ``path`` is either the old file or the complete new one); returns the ``.zip`` path."""
    path = Path(path)
    if path.suffix != ".zip":
        path = path.with_name(path.name + ".zip")
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = dict(meta)
    if "obs_slots" not in meta:
        meta["obs_slots"] = obs_slots(int(model.observation_space.shape[0]), meta)
    tmp = path.with_name(f"{path.name}.tmp{os.getpid()}")  # killed mid-save: no torn .zip, nothing a glob finds
    try:
        model.save(tmp)
        with zipfile.ZipFile(tmp, "a") as z:
            z.writestr(META_NAME, json.dumps({"format": META_FORMAT, **meta}, indent=1))
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def obs_slots(model_obs_dim: int, meta: dict[str, Any]) -> int:
    """The neighbour slots k a model reads: its observation is ``18 + 8 k`` floats (a residual model's also
    carries the base action, ``action_dim`` more). Uses ``meta["obs_slots"]`` when recorded."""
    if "obs_slots" in meta:
        return int(meta["obs_slots"])
    extra = (int(meta.get("action_dim", 0)) if meta.get("residual") else 0) + extra_dim(meta.get("features", "none"))
    k, rest = divmod(model_obs_dim - extra - OWN_DIM, PER_NEIGHBOR)
    if rest or k < 0:
        raise CheckpointError(f"a model observation of size {model_obs_dim} is not {OWN_DIM} + {PER_NEIGHBOR} k"
                              f"{f' + {extra} (base action)' if extra else ''}: not an auv_formation_v0 model")
    return k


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
    from auv_formation_env import baselines

    base, preset = res.get("base"), res.get("preset", "tuned")
    if base not in baselines.REGISTRY:
        names = sorted(baselines.REGISTRY)
        return f"'residual.base' must be one of {', '.join(names)}, got {base!r}{did_you_mean(base, names)}"
    presets = list(getattr(baselines.REGISTRY[base], "PRESETS", None) or ("tuned",))
    if preset not in presets:
        return f"'residual.preset' must be one of {', '.join(presets)}, got {preset!r}{did_you_mean(preset, presets)}"
    return None


def object_problem(meta: Any, allowed: Sequence[str]) -> str | None:
    """Why a parsed metadata file is not a JSON object holding only the ``allowed`` keys, or None."""
    if not isinstance(meta, dict):
        return f"must be a JSON object, got {type(meta).__name__}"
    unknown = [k for k in meta if k not in allowed]
    if unknown:
        return f"unknown key {unknown[0]!r}; allowed: {', '.join(allowed)}{did_you_mean(unknown[0], allowed)}"
    return None


def _meta_problem(meta: Any) -> str | None:
    """The first thing wrong with a parsed ``auv_meta.json``, or None."""
    problem = object_problem(meta, META_KEYS)
    if problem:
        return problem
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
    for key in ("obs_dim", "action_dim", "obs_slots", "steps"):
        floor = 0 if key in ("steps", "obs_slots") else 1
        if key in meta and not (_is_int(meta[key]) and meta[key] >= floor):
            return f"{key!r} must be a {'non-negative' if floor == 0 else 'positive'} integer, got {meta[key]!r}"
    arch = meta.get("net_arch")
    if arch is not None and not (isinstance(arch, list) and all(_is_int(n) and n > 0 for n in arch)):
        return f"'net_arch' must be a list of positive integers, got {arch!r}"
    if meta.get("features", "none") not in FEATURE_SETS:
        return (f"'features' must be one of {', '.join(FEATURE_SETS)}, got {meta['features']!r}"
                f"{did_you_mean(meta['features'], tuple(FEATURE_SETS))}")
    for key, kind in (("train_config", dict), ("name", str), ("mixture", dict)):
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
            f"{str(path)!r} is an SB3 model without {META_NAME}: it was not saved by auv-formation train "
            "(save it with auv_formation_env.agents.sb3_policy.save_model to attach the environment metadata)"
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


def _force3(a: np.ndarray, mode: str) -> np.ndarray:
    """(N, 3) normalised (X, Y, N) from an action of ``mode`` (``thrust_yaw``'s (X, N) gets Y = 0)."""
    a = np.asarray(a, dtype=np.float64)
    if mode == "force":
        return a
    return np.stack([a[:, 0], np.zeros(len(a)), a[:, 1]], axis=1)


def _in_mode(a3: np.ndarray, mode: str) -> np.ndarray:
    """An (N, 3) normalised force as an action of ``mode`` (``thrust_yaw`` drops Y)."""
    return a3 if mode == "force" else a3[:, [0, 2]]


Scales = tuple[np.ndarray, np.ndarray]  # EnvConfig.tau_scale(): force per unit action for a >= 0 and a < 0


def _rescale(a3: np.ndarray, source: Scales, target: Scales, clip: bool = True) -> np.ndarray:
    """Normalised force under the scales ``source`` -> tau (N, N, N m) -> normalised under ``target``
    (clipped to the box unless ``clip=False``)."""
    tau = np.where(a3 >= 0.0, a3 * source[0], a3 * source[1])
    out = np.where(tau >= 0.0, tau / target[0], tau / target[1])
    return np.clip(out, -1.0, 1.0) if clip else out


class ActionConverter:
    """Actions that mean the same force under two configs: the policy's normalised action -> the physical
    tau with the TRAINING config's ``tau_scale()`` -> the target's normalised action with ITS ``tau_scale()``
    (clipped to the box); a ``force`` policy on a ``thrust_yaw`` env drops Y, a ``thrust_yaw`` policy on a
    ``force`` env sets Y = 0. :meth:`to_trained` maps the other way (the last applied action the observation
    carries, a residual's base action), so the policy sees its own units."""

    def __init__(self, trained: EnvConfig, target: EnvConfig) -> None:
        self.trained_mode, self.target_mode = trained.action_mode, target.action_mode
        self.trained_scale, self.target_scale = trained.tau_scale(), target.tau_scale()
        self.identity = self.trained_mode == self.target_mode and all(
            np.allclose(a, b) for a, b in zip(self.trained_scale, self.target_scale, strict=True))

    def to_target(self, a: np.ndarray) -> np.ndarray:
        """(N, A_trained) policy action -> (N, A_target) env action."""
        if self.identity:
            return np.clip(a, -1.0, 1.0)
        a3 = _rescale(_force3(a, self.trained_mode), self.trained_scale, self.target_scale)
        return _in_mode(a3, self.target_mode)

    def correction_to_target(self, r: np.ndarray) -> np.ndarray:
        """(N, A_trained) force correction in training units -> the same force in the target's units, not
        clipped (a residual's correction, added to a base action before the final clip)."""
        if self.identity:
            return np.asarray(r, dtype=np.float64)
        a3 = _rescale(_force3(r, self.trained_mode), self.trained_scale, self.target_scale, clip=False)
        return _in_mode(a3, self.target_mode)

    def to_trained3(self, a3: np.ndarray) -> np.ndarray:
        """(N, 3) normalised (X, Y, N) in the target's units -> the training units (Y = 0 for a thrust_yaw one)."""
        if self.identity:
            return a3
        out = _rescale(np.asarray(a3, dtype=np.float64), self.target_scale, self.trained_scale)
        if self.trained_mode == "thrust_yaw":
            out[:, 1] = 0.0
        return out

    def to_trained(self, a: np.ndarray) -> np.ndarray:
        """(N, A_target) env action -> (N, A_trained) in the training units."""
        return _in_mode(self.to_trained3(_force3(a, self.target_mode)), self.trained_mode)


#: observation entries of the last applied normalised action (X, Y, N)
_LAST_ACTION = slice(15, 18)


class SB3Policy(FleetPolicy):
    """A trained SB3 model with the classical baselines' interface.

    ``reset(seed)``; ``policy(observations, infos) -> {agent: action}`` for a PettingZoo parallel env;
    ``predict(observation, state=None, episode_start=None, deterministic=True, info=None)`` SB3-style, with
    ``observation`` a dict (returns a dict) or an ``(N, D)`` array (returns ``(N, A)``). Residual models need
    the env's ``infos`` (their base controller reads ``eta``, ``nu``, ``eta_d``, ``messages``, ...).

    The policy travels: a model trained on ``18 + 8 k`` features acts on an env with ``18 + 8 K`` (K >= k)
    through the first ``18 + 8 k`` entries (the k nearest neighbour slots; the layout is nearest-first), and
    under any actuator envelope and action mode through :class:`ActionConverter`. :meth:`can_run` says why
    not where it cannot (fewer slots than the model reads, a residual base that cannot run there).

    A residual model's base controller runs on the target config itself (its action mode, its actuator
    envelope: unlimited on the paper presets); the model sees that base action converted into its training
    units (clipped to the box, as in training) and adds its correction ``residual_scale * a`` as the force it
    meant in training (:meth:`ActionConverter.correction_to_target`), then the sum is clipped to the target's
    box. Under the training envelope this is exactly the training rule ``clip(base + scale a, -1, 1)``.
    """

    def __init__(self, model: Any, meta: dict[str, Any], config: EnvConfig | None = None, name: str = "") -> None:
        self.model = model
        self.meta = meta
        self.name = name or meta.get("name", meta["algo"])
        self.trained = env_config_from_meta(meta)
        self.config = self.trained if config is None else config
        residual = meta.get("residual")
        self.residual_scale = float(residual["scale"]) if residual else 0.0
        self.base_name = residual["base"] if residual else None
        self.features = meta.get("features", "none")
        self.action_dim = int(model.action_space.shape[0])
        if self.action_dim != self.trained.action_dim:
            raise ValueError(f"model {self.name!r} has actions of size {self.action_dim} but was trained for "
                             f"action_mode={self.trained.action_mode!r} ({self.trained.action_dim} entries)")
        self.slots = obs_slots(int(model.observation_space.shape[0]), meta)
        self.capabilities = {"action_modes": ("force", "thrust_yaw"), "min_neighbor_slots": self.slots,
                             "actuator_envelopes": "any (converted through tau)", "fleet_sizes": (1, None)}
        ok, why = self.can_run(self.config)
        if not ok:
            raise ValueError(f"model {self.name!r} cannot run this config: {why}")
        self.agents = [f"auv_{i}" for i in range(self.config.n_agents)]
        self.obs_width = observation_dim(self.slots)
        self.converter = ActionConverter(self.trained, self.config)
        self.base = self._make_base(residual) if residual else None

    def _make_base(self, residual: dict[str, Any]) -> Any:
        """The residual's base controller on the target config itself (its own action mode and envelope)."""
        from auv_formation_env import baselines

        return baselines.make_controller(residual["base"], self.config, preset=residual.get("preset", "tuned"))

    def can_run(self, config: Any) -> tuple[bool, str]:
        """``(ok, reason)``: the observation must offer at least the model's neighbour slots; any action mode
        and actuator envelope is converted; a residual's base must accept the config too."""
        ok, why = capabilities_allow(self.capabilities, config)
        if not ok:
            return ok, why
        if self.meta.get("residual"):
            from auv_formation_env import baselines

            base_cls = baselines.REGISTRY[self.meta["residual"]["base"]]
            caps = getattr(base_cls, "capabilities", None)
            if caps:
                ok, why = capabilities_allow(caps, config)
                if not ok:
                    return False, f"its base controller {self.base_name!r}: {why}"
        return True, ""

    def reset(self, seed: int | None = None) -> None:
        if self.base is not None:
            self.base.reset(seed)

    def adapt_observation(self, obs: np.ndarray) -> np.ndarray:
        """(N, D_env) env observations -> (N, 18 + 8 k) model features: the first k (nearest) neighbour slots,
        and the last applied action expressed in the training units."""
        if obs.shape[1] < self.obs_width:
            raise ValueError(f"policy {self.name!r} reads {self.obs_width} observation entries ({self.slots} "
                             f"neighbour slots); got {obs.shape[1]}")
        out = np.array(obs[:, : self.obs_width], dtype=np.float32)
        if not self.converter.identity:
            out[:, _LAST_ACTION] = self.converter.to_trained3(out[:, _LAST_ACTION])
        return out

    def act(self, observation: np.ndarray | None, infos: dict | None, deterministic: bool = True) -> np.ndarray:
        """Actions (N, A_env) from the stacked observations (N, D_env); residual models also read ``infos``."""
        if observation is None:
            raise ValueError(f"policy {self.name!r} needs the observations")
        if self.base is not None and not infos:
            raise ValueError(f"residual policy {self.name!r} needs the env's infos dict (info=infos)")
        obs = self.adapt_observation(np.asarray(observation, dtype=np.float32).reshape(len(self.agents), -1))
        if self.base is None:
            a, _ = self.model.predict(policy_input(obs, None, self.features), deterministic=deterministic)
            return self.converter.to_target(np.clip(a, -1.0, 1.0)).astype(np.float32)
        base = np.clip(self.base.act(None, infos).astype(np.float64), -1.0, 1.0)  # target units
        seen = self.converter.to_trained(base)  # the base action as the model saw it in training
        a, _ = self.model.predict(policy_input(obs, seen, self.features), deterministic=deterministic)
        correction = self.converter.correction_to_target(self.residual_scale * np.clip(a, -1.0, 1.0))
        return np.clip(base + correction, -1.0, 1.0).astype(np.float32)

    def __repr__(self) -> str:
        base = f", residual over {self.base_name!r} x {self.residual_scale}" if self.base_name else ""
        return f"SB3Policy({self.name!r}, {self.meta['algo'].upper()}{base})"
