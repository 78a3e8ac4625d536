"""Reinforcement-learning agents for ``auv_formation_v0`` (stable-baselines3, parameter sharing).

* :func:`load` turns a shipped checkpoint name (``"ppo"``, ``"residual_ppo_asmc"``; see
  :func:`available`) or a ``.zip`` saved by ``agents.train`` into a policy with the classical baselines'
  interface: ``reset(seed)``, ``policy(observations, infos) -> {agent: action}`` and SB3-style
  ``predict(observation, state=None, episode_start=None, deterministic=True, info=None)``.
* ``agents.train`` (``auv-formation train``): PPO / SAC / TD3 training, residual RL over a baseline.
* ``agents.vec_env.AUVFormationSB3VecEnv``: the SB3 ``VecEnv`` over the batched env.
* ``agents.centralized.CentralizedAUVFormationEnv``: the whole fleet as one Gymnasium agent.

Each shipped checkpoint ``agents/checkpoints/<name>.zip`` has a card ``<name>.json`` (command, steps,
wall time, machine, evaluation) and a training curve ``<name>.png``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["CHECKPOINT_DIR", "available", "load"]

CHECKPOINT_DIR = Path(__file__).resolve().parent / "checkpoints"


def available() -> list[str]:
    """Names of the shipped checkpoints."""
    return sorted(p.stem for p in CHECKPOINT_DIR.glob("*.zip"))


def load(name_or_path: str | Path, config: Any = None):
    """A trained policy from a shipped checkpoint name or a ``.zip`` path.

    ``config``: the :class:`~auv_formation_env.config.EnvConfig` the policy will act in (``env.config``);
    None uses the one the checkpoint was trained for. Its observation / action sizes must match the
    model's (``n_agents``, ``n_neighbors``, ``action_mode``). Raises ``ValueError`` for an unknown name,
    a corrupt file or a mismatching config and ``FileNotFoundError`` for a missing path.
    """
    from .policy import SB3Policy, load_model

    if isinstance(name_or_path, Path) or (
        isinstance(name_or_path, str) and (name_or_path.endswith(".zip") or "/" in name_or_path or "\\" in name_or_path)
    ):
        path, name = Path(name_or_path), Path(name_or_path).stem
        if not path.is_file():
            raise FileNotFoundError(f"no model file at {str(path)!r}")
    elif isinstance(name_or_path, str):
        name = name_or_path
        path = CHECKPOINT_DIR / f"{name}.zip"
        if not path.is_file():
            raise ValueError(f"unknown checkpoint {name!r}; shipped: {available()} (or pass a path to a .zip)")
    else:
        raise TypeError(f"load() takes a checkpoint name or a path, got {type(name_or_path).__name__}")
    model, meta = load_model(path)
    return SB3Policy(model, meta, config=config, name=name)
