"""Fixed-seed evaluation of SB3 models, classical baselines, zero and random actions on the vector env.

Every evaluation runs ``len(seeds)`` copies of the fleet in one :class:`AUVFormationSB3VecEnv`, copy ``k``
seeded ``seeds[k]`` (the episode a PettingZoo env reset with that seed plays), until each copy has ended
once. The *episode return* of a copy is the sum over its steps of the mean of the agents' rewards (the
fleet-mean return, = each agent's return averaged over agents).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from auv_formation_env.config import EnvConfig
from auv_formation_env.core.task import REWARD_TERMS, observation_dim

from .features import extra_dim
from .vec_env import AUVFormationSB3VecEnv

__all__ = ["DEFAULT_EVAL_SEEDS", "evaluate_actor", "evaluate_checkpoint", "evaluate_model", "evaluate_named",
           "slot_features"]

#: the fixed evaluation seeds (10 episodes) used by training and by the checkpoint cards
DEFAULT_EVAL_SEEDS = tuple(range(10_000, 10_010))


def evaluate_actor(
    act: Callable[[np.ndarray], np.ndarray],
    config: EnvConfig,
    seeds: Sequence[int] = DEFAULT_EVAL_SEEDS,
    base: str | Callable | None = None,
    residual_scale: float = 0.3,
    base_preset: str = "tuned",
    features: str = "none",
) -> dict[str, Any]:
    """Run ``act(obs (B*N, D')) -> actions (B*N, A)`` on one episode per seed; returns summary figures.

    With ``base`` the actor's action is a residual added to that controller's action (as in training);
    ``features`` names the extra policy inputs (``agents.features``).
    """
    seeds = [int(s) for s in seeds]
    env = AUVFormationSB3VecEnv(len(seeds), config=config, base=base, residual_scale=residual_scale,
                                base_preset=base_preset, features=features)
    n = env.n_agents
    env.set_copy_seeds(seeds)
    obs = env.reset()
    b = len(seeds)
    active = np.ones(b, dtype=bool)
    returns = np.zeros(b)
    lengths = np.zeros(b, dtype=np.int64)
    terminated = np.zeros(b, dtype=bool)
    pos_err = np.zeros(b)
    form_err = np.zeros(b)
    term_sums: dict[str, np.ndarray] = {}
    while active.any():
        actions = np.asarray(act(obs), dtype=np.float32).reshape(b * n, -1)
        obs, rew, done, infos = env.step(actions)
        r = rew.reshape(b, n).mean(axis=1)
        returns[active] += r[active]
        lengths[active] += 1
        pe = np.array([inf["pos_error"] for inf in infos]).reshape(b, n).mean(axis=1)
        fe = np.array([inf["formation_error"] for inf in infos]).reshape(b, n).mean(axis=1)
        pos_err[active] += pe[active]
        form_err[active] += fe[active]
        for k in REWARD_TERMS:
            v = np.array([inf[f"reward_{k}"] for inf in infos]).reshape(b, n).mean(axis=1)
            term_sums.setdefault(k, np.zeros(b))[active] += v[active]
        ended = done.reshape(b, n)[:, 0] & active
        for i in np.flatnonzero(ended):
            terminated[i] = not infos[i * n]["TimeLimit.truncated"]
        active &= ~ended
    env.close()
    return {
        "mean_return": float(returns.mean()),
        "std_return": float(returns.std()),
        "returns": [round(float(x), 4) for x in returns],
        "mean_length": float(lengths.mean()),
        "terminated_fraction": float(terminated.mean()),
        "mean_pos_error_m": float((pos_err / lengths).mean()),
        "mean_formation_error_m": float((form_err / lengths).mean()),
        "reward_terms": {k: float(v.mean()) for k, v in term_sums.items()},
        "seeds": seeds,
    }


def evaluate_model(
    model: Any, config: EnvConfig, seeds: Sequence[int] = DEFAULT_EVAL_SEEDS, base: str | None = None,
    residual_scale: float = 0.3, base_preset: str = "tuned", features: str = "none",
) -> dict[str, Any]:
    """Deterministic evaluation of an SB3 model (residual over ``base`` if given, with the extra inputs
    ``features``); a model trained on fewer neighbour slots than ``config`` offers reads the first ones
    (:func:`slot_features`)."""
    extra = (config.action_dim if base else 0) + extra_dim(features)
    width = int(model.observation_space.shape[0]) - extra

    def act(obs: np.ndarray) -> np.ndarray:
        return model.predict(slot_features(obs, width, observation_dim(config.n_neighbors_observed)),
                             deterministic=True)[0]

    return evaluate_actor(act, config, seeds, base=base, residual_scale=residual_scale, base_preset=base_preset,
                          features=features)


def evaluate_checkpoint(model: Any, meta: dict[str, Any], config: EnvConfig, seeds: Sequence[int]) -> dict[str, Any]:
    """:func:`evaluate_model` with the residual setup and feature set recorded in the model's metadata."""
    res = meta.get("residual")
    return evaluate_model(model, config, seeds, base=res and res["base"], residual_scale=res["scale"] if res else 0.3,
                          base_preset=res.get("preset", "tuned") if res else "tuned",
                          features=meta.get("features", "none"))


def slot_features(obs: np.ndarray, width: int, env_width: int) -> np.ndarray:
    """(M, D) vector-env observations -> the model's features: the first ``width`` entries (own features
    and the nearest neighbour slots) of the ``env_width`` env entries, plus whatever follows them (a
    residual's base action). ``ValueError`` if the env offers fewer entries than the model reads."""
    obs = np.asarray(obs)
    if width > env_width:
        raise ValueError(f"the model reads {width} observation entries but the env offers {env_width}")
    if width == env_width:
        return obs
    return np.concatenate([obs[:, :width], obs[:, env_width:]], axis=1)


def evaluate_named(
    name: str, config: EnvConfig, seeds: Sequence[int] = DEFAULT_EVAL_SEEDS, preset: str = "tuned"
) -> dict[str, Any]:
    """``"zero"`` (all-zero actions), ``"random"`` (uniform, seeded) or a baseline controller's name."""
    a_dim = config.action_dim
    if name == "zero":
        return evaluate_actor(lambda o: np.zeros((o.shape[0], a_dim), np.float32), config, seeds)
    if name == "random":
        rng = np.random.default_rng(12345)
        return evaluate_actor(lambda o: rng.uniform(-1, 1, (o.shape[0], a_dim)).astype(np.float32), config, seeds)
    return evaluate_actor(lambda o: np.zeros((o.shape[0], a_dim), np.float32), config, seeds, base=name,
                          base_preset=preset)
