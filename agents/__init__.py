"""Reinforcement-learning agents for ``auv_formation_v0`` (stable-baselines3, parameter sharing).

* :func:`load` turns a shipped checkpoint name (``"ppo"``, ``"residual_ppo_asmc"``; see
  :func:`available`) or a ``.zip`` saved by ``agents.train`` into a policy with the classical baselines'
  interface: ``reset(seed)``, ``policy(observations, infos) -> {agent: action}`` and SB3-style
  ``predict(observation, state=None, episode_start=None, deterministic=True, info=None)``.
* ``agents.train`` (``auv-formation train``): PPO / SAC / TD3 training, residual RL over a baseline; its
  SB3 callbacks are :mod:`agents.callbacks`, and what it shares with ``agents.rllib`` (flag checks,
  training scenario names, the machine description) is :mod:`agents.common`.
* ``agents.sb3_policy``: the SB3 checkpoint format (save, load, validate) and the policy over a checkpoint.
* ``agents.selection`` (``python -m auv_formation_env.agents.selection``; the old ``agents.select`` path
  still runs it): pick a run's checkpoint on the leaderboard's metric.
* ``agents.vec_env.AUVFormationSB3VecEnv``: the SB3 ``VecEnv`` over the batched env.
* ``agents.centralized.CentralizedAUVFormationEnv``: the whole fleet as one Gymnasium agent.
* ``agents.rllib`` (``auv-formation train --backend rllib``): shared-policy PPO on RLlib / Ray; its exported
  ``policy.pt`` (with ``policy.json``) loads with :func:`load` too (:mod:`agents.rllib_policy`).
* ``agents.mlp_policy``: the one torch-only export format of MLP policies (``<name>.pt`` + ``<name>.json``:
  network, env, card); :func:`load` dispatches a ``.pt`` on its ``kind`` (``rllib-ppo-actor``: the RLlib
  loader; ``benchmarl``, ``es``: :func:`~agents.mlp_policy.load_mlp_policy`). ``agents.torchrl_policy`` writes
  BenchMARL policies in it.

Each shipped SB3 checkpoint ``agents/checkpoints/<name>.zip`` has a card ``<name>.json`` (command, steps,
wall time, machine, evaluation) and a training curve ``<name>.png``; each shipped export
``agents/checkpoints/<name>.pt`` has its ``<name>.json`` (network, env and card) and ``<name>.png`` (its curve).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["CHECKPOINT_DIR", "CheckpointError", "CheckpointNotFoundError", "available", "load"]

CHECKPOINT_DIR = Path(__file__).resolve().parent / "checkpoints"


def __getattr__(name: str) -> Any:
    """``agents.CheckpointError`` and ``agents.CheckpointNotFoundError`` without importing the env at
    ``import agents`` (they live in :mod:`agents.sb3_policy`)."""
    if name in ("CheckpointError", "CheckpointNotFoundError"):
        from . import sb3_policy

        return getattr(sb3_policy, name)
    raise AttributeError(f"module 'agents' has no attribute {name!r}")


#: the files a shipped name may be: an SB3 checkpoint, or a torch-only policy export (agents.mlp_policy)
SUFFIXES = (".zip", ".pt")


def available(suffix: str | None = None) -> list[str]:
    """Names of the shipped checkpoints: SB3 ``.zip`` models and torch-only ``.pt`` exports (``suffix``: only
    those of one kind, ``".zip"`` or ``".pt"``)."""
    from auv_formation_env.errors import did_you_mean

    if suffix is not None and suffix not in SUFFIXES:
        raise ValueError(f"suffix must be one of {', '.join(SUFFIXES)} or None, got {suffix!r}"
                         f"{did_you_mean(suffix, SUFFIXES)}")
    return sorted({p.stem for s in ((suffix,) if suffix else SUFFIXES) for p in CHECKPOINT_DIR.glob(f"*{s}")})


def _is_path(name_or_path: str | Path) -> bool:
    if isinstance(name_or_path, Path):
        return True
    return name_or_path.endswith((".zip", ".pt")) or any(sep in name_or_path for sep in ("/", "\\"))


def _resolve(name_or_path: Any) -> tuple[Path, str]:
    """``(path, name)`` of a shipped checkpoint name or a path; clear errors for anything else."""
    from auv_formation_env.errors import did_you_mean

    from .sb3_policy import CheckpointError

    if not isinstance(name_or_path, (str, Path)):
        raise TypeError(f"load() takes a checkpoint name (one of {available()}) or a path to a .zip, got "
                        f"{type(name_or_path).__name__} {name_or_path!r:.60}")
    if _is_path(name_or_path):
        return Path(name_or_path), Path(name_or_path).stem
    found = [p for p in (CHECKPOINT_DIR / f"{name_or_path}{s}" for s in SUFFIXES) if p.is_file()]
    if not found:
        shipped = available()
        raise CheckpointError(f"unknown checkpoint {name_or_path!r}; shipped: {', '.join(shipped) or 'none'}"
                              f"{did_you_mean(name_or_path, shipped)} (or pass the path of a .zip or .pt)")
    return found[0], name_or_path


def _load_export(path: Path, config: Any, name: str):
    """An RLlib export through its own loader; every other kind through ``load_mlp_policy``."""
    from .mlp_policy import RLLIB_KIND, export_kind, load_mlp_policy

    if export_kind(path) == RLLIB_KIND:
        from .rllib_policy import load_rllib_policy

        return load_rllib_policy(path, config, name=name)
    return load_mlp_policy(path, config, name=name)


def load(name_or_path: str | Path, config: Any = None):
    """A trained policy from a shipped checkpoint name, a ``.zip`` path or a policy export's ``.pt`` path (an
    RLlib, BenchMARL or ES export: :mod:`agents.mlp_policy`, dispatched on the ``kind`` its ``.json`` records).

    ``config``: the :class:`~auv_formation_env.config.EnvConfig` the policy will act in (``env.config``);
    None uses the one the checkpoint was trained for. Its observation / action sizes must match the
    model's (``n_agents``, ``n_neighbors``, ``action_mode``).

    Errors: :class:`CheckpointError` (a ``ValueError``) names the file and what is wrong: an unknown name
    (with the closest shipped one), a corrupt, truncated or foreign file ("not a valid SB3 checkpoint"),
    invalid metadata (the key, the allowed values, the closest spelling), an algorithm that does not match
    the saved model, or a config the model cannot act in; :class:`CheckpointNotFoundError` (also a
    ``FileNotFoundError``) a missing file; ``TypeError`` a name or config of the wrong type. Nothing is
    returned half-built: the policy exists only once every check has passed.
    """
    from auv_formation_env.config import EnvConfig

    from .sb3_policy import CheckpointError, SB3Policy, load_model

    path, name = _resolve(name_or_path)
    if config is not None and not isinstance(config, EnvConfig):
        raise TypeError(f"config must be an EnvConfig (env.config) or None, got {type(config).__name__}")
    if path.suffix == ".pt":  # a policy export (.pt + .json, torch only), dispatched on its kind
        return _load_export(path, config, "" if _is_path(name_or_path) else name)
    model, meta = load_model(path)
    try:
        return SB3Policy(model, meta, config=config, name=name)
    except CheckpointError:
        raise
    except ValueError as exc:  # the config does not fit the model: the message names the model, not a path
        raise CheckpointError(str(exc)) from exc
