"""Saving SB3 models with their environment metadata, and loading them as baseline-style policies.

A model saved by :func:`save_model` is a normal SB3 ``.zip`` with one extra member, ``auv_meta.json``
(SB3 ignores it): the algorithm, the environment keywords it was trained for (scenario, ``n_agents``),
the observation / action sizes and the residual setup (base controller, scale, preset) if any.
:class:`SB3Policy` wraps a loaded model in the interface of the classical baselines.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from auv_formation_env.config import EnvConfig, make_config
from auv_formation_env.core.observation import observation_dim
from auv_formation_env.policy import FleetPolicy

__all__ = ["ALGOS", "META_NAME", "SB3Policy", "algo_class", "load_model", "read_meta", "save_model"]

META_NAME = "auv_meta.json"
META_FORMAT = 1
ALGOS = ("ppo", "sac", "td3")


def algo_class(name: str):
    """The SB3 class of ``"ppo"``, ``"sac"`` or ``"td3"``."""
    import stable_baselines3 as sb3

    key = str(name).lower()
    if key not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {name!r}")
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


def read_meta(path: str | Path) -> dict[str, Any]:
    """The ``auv_meta.json`` of a saved model; clear errors for missing, corrupt or foreign files."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no model file at {str(path)!r}")
    try:
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
            if "data" not in names:
                raise ValueError(f"{str(path)!r} is a zip file but not a stable-baselines3 model (no 'data' entry)")
            if META_NAME not in names:
                raise ValueError(
                    f"{str(path)!r} is an SB3 model without {META_NAME}: it was not saved by agents.train "
                    "(save it with agents.policy.save_model to attach the environment metadata)"
                )
            meta = json.loads(z.read(META_NAME).decode("utf-8"))
    except zipfile.BadZipFile as exc:
        raise ValueError(f"{str(path)!r} is not a valid model file (not a zip archive; corrupt or truncated?)") from exc
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{str(path)!r}: {META_NAME} is corrupt") from exc
    if not isinstance(meta, dict) or meta.get("algo") not in ALGOS:
        raise ValueError(f"{str(path)!r}: {META_NAME} lacks a valid 'algo' (one of {ALGOS})")
    return meta


def load_model(path: str | Path, env: Any = None, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
    """Load ``(model, meta)`` from a ``.zip`` saved by :func:`save_model` (CPU)."""
    meta = read_meta(path)
    cls = algo_class(meta["algo"])
    try:
        model = cls.load(str(path), env=env, device="cpu", **kwargs)
    except (zipfile.BadZipFile, KeyError, RuntimeError, EOFError, ValueError) as exc:
        raise ValueError(f"could not load the {meta['algo'].upper()} model in {str(path)!r}: {exc}") from exc
    return model, meta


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
