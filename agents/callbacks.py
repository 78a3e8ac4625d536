"""The SB3 callbacks of :mod:`.train`: progress bar, training statistics, evaluation and checkpoints, critic
warm-up.

Each is a module-level ``BaseCallback`` subclass that receives what it needs in its constructor (the run's
:class:`~.train.TrainConfig`, its folder, the checkpoint metadata, the evaluation config); none shares
state through module globals. Stable-Baselines3 is imported with this module, so :mod:`.train` imports it
only when a run starts.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from .evaluate import DEFAULT_EVAL_SEEDS, evaluate_model, evaluate_named
from .sb3_policy import save_model
from .vec_env import STEP_INFO_KEYS

if TYPE_CHECKING:
    from .train import TrainConfig

__all__ = ["CriticWarmup", "Evaluator", "TqdmBar", "TrainingStats", "training_callbacks"]


class TqdmBar(BaseCallback):
    """A tqdm progress bar over the steps still to run."""

    def __init__(self, desc: str) -> None:
        super().__init__()
        self.desc = desc

    def _on_training_start(self) -> None:
        from tqdm import tqdm

        total = self.locals["total_timesteps"] - self.model.num_timesteps
        self.bar = tqdm(total=total, unit="step", unit_scale=True, dynamic_ncols=True, desc=self.desc)

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()


class TrainingStats(BaseCallback):
    """Reward-term breakdown means, errors, steps/s per rollout; keeps the training curve for curve.json."""

    def __init__(self) -> None:
        super().__init__()
        self.curve: list[dict[str, float]] = []

    def _on_training_start(self) -> None:
        self.sums: dict[str, float] = {}
        self.count = 0
        self.t0, self.n0 = time.perf_counter(), self.model.num_timesteps

    def _on_step(self) -> bool:
        infos = self.locals.get("infos") or []
        if infos and all(k in infos[0] for k in STEP_INFO_KEYS):
            for k in STEP_INFO_KEYS:  # logged as reward_terms/<term> and errors/<name>
                name = k.removeprefix("reward_")
                self.sums[name] = self.sums.get(name, 0.0) + sum(inf[k] for inf in infos)
            self.count += len(infos)
        return True

    def _on_rollout_end(self) -> None:
        if self.count:
            for k, v in self.sums.items():
                group = "errors" if k.endswith("error") else "reward_terms"
                self.logger.record(f"{group}/{k}", v / self.count)
        now = time.perf_counter()
        if now > self.t0:
            self.logger.record("time/steps_per_s", (self.model.num_timesteps - self.n0) / (now - self.t0))
        buf = self.model.ep_info_buffer
        if buf:
            self.curve.append({
                "timesteps": int(self.model.num_timesteps),
                "ep_rew_mean": float(np.mean([e["r"] for e in buf])),
                "ep_len_mean": float(np.mean([e["l"] for e in buf])),
                "reward_per_step": sum(v for k, v in self.sums.items() if not k.endswith("error"))
                / max(self.count, 1),
            })
        self.sums, self.count = {}, 0
        self.t0, self.n0 = now, self.model.num_timesteps


def evaluation_seeds(n: int) -> list[int]:
    """The fixed evaluation seeds: 10000, 10001, ... (the first ten are :data:`.evaluate.DEFAULT_EVAL_SEEDS`)."""
    return list(DEFAULT_EVAL_SEEDS[:n]) if n <= 10 else list(range(10_000, 10_000 + n))


class Evaluator(BaseCallback):
    """Periodic fixed-seed evaluation, baseline comparison, best model and periodic checkpoints.

    Checkpoints of an on-policy algorithm (PPO) are written at the start of a rollout, after the update
    of the previous one: the saved step count is then a whole number of rollouts, and a run resumed from
    it (``--resume``) ends at the step count the uninterrupted run ends at. Off-policy algorithms collect
    one step per rollout, so every step is such a boundary.
    """

    def __init__(self, cfg: TrainConfig, run_dir: Path, meta: dict[str, Any], eval_config: Any) -> None:
        super().__init__()
        self.cfg, self.run_dir, self.meta, self.eval_config = cfg, run_dir, meta, eval_config
        self.history: list[dict[str, Any]] = []
        self.best = -np.inf
        self.best_path: Path | None = None
        self.seeds = evaluation_seeds(cfg.eval_episodes)
        self.baseline: dict[str, Any] | None = None
        self.t0 = time.perf_counter()

    def _on_training_start(self) -> None:
        cfg = self.cfg
        self.t0 = time.perf_counter()
        if cfg.eval_baseline and cfg.eval_baseline != "none" and cfg.eval_freq > 0:
            try:
                self.baseline = evaluate_named(cfg.eval_baseline, self.eval_config, self.seeds)
            except (ImportError, AttributeError, ValueError) as exc:
                print(f"[train] baseline {cfg.eval_baseline!r} not evaluated: {exc}", file=sys.stderr)
        n = self.model.num_timesteps
        self.next_eval = (n // cfg.eval_freq + 1) * cfg.eval_freq if cfg.eval_freq > 0 else np.inf
        self.next_ckpt = (n // cfg.checkpoint_freq + 1) * cfg.checkpoint_freq if cfg.checkpoint_freq else np.inf

    def evaluate(self) -> dict[str, Any]:
        cfg = self.cfg
        res = evaluate_model(self.model, self.eval_config, self.seeds, base=cfg.residual,
                             residual_scale=cfg.residual_scale, base_preset=cfg.base_preset, features=cfg.features)
        entry = {"timesteps": int(self.model.num_timesteps), "wall_s": time.perf_counter() - self.t0, **res}
        if self.baseline is not None:
            entry["baseline"] = cfg.eval_baseline
            entry["baseline_mean_return"] = self.baseline["mean_return"]
        self.history.append(entry)
        self.logger.record("eval/mean_return", res["mean_return"])
        self.logger.record("eval/mean_pos_error_m", res["mean_pos_error_m"])
        self.logger.record("eval/terminated_fraction", res["terminated_fraction"])
        if self.baseline is not None:
            self.logger.record(f"eval/baseline_{cfg.eval_baseline}_mean_return", self.baseline["mean_return"])
        if res["mean_return"] > self.best:
            self.best = res["mean_return"]
            self.best_path = self._save("best.zip")
        (self.run_dir / "evaluations.json").write_text(json.dumps(
            {"baseline": self.baseline, "history": self.history}, indent=1))
        return entry

    def _save(self, name: str) -> Path:
        return save_model(self.model, self.run_dir / name, {**self.meta, "steps": int(self.model.num_timesteps)})

    def _checkpoint_if_due(self) -> None:
        n = self.model.num_timesteps
        if n >= self.next_ckpt:
            self.next_ckpt = (n // self.cfg.checkpoint_freq + 1) * self.cfg.checkpoint_freq
            self._save(f"checkpoints/step_{n}.zip")

    def _on_rollout_start(self) -> None:
        if self.cfg.algo == "ppo":
            self._checkpoint_if_due()

    def _on_step(self) -> bool:
        n = self.model.num_timesteps
        if n >= self.next_eval:
            self.next_eval = (n // self.cfg.eval_freq + 1) * self.cfg.eval_freq
            self.evaluate()
            self.logger.dump(n)
        if self.cfg.algo != "ppo":
            self._checkpoint_if_due()
        return True


class CriticWarmup(BaseCallback):
    """PPO: freeze the actor for the first ``critic_warmup`` steps so the value net learns the base
    controller's returns before policy-gradient steps (a random critic pushes the residual off ~0)."""

    def __init__(self, critic_warmup: int) -> None:
        super().__init__()
        self.critic_warmup = critic_warmup

    def _actor_params(self) -> list[Any]:
        pol = self.model.policy
        return [*pol.action_net.parameters(), *pol.mlp_extractor.policy_net.parameters(), pol.log_std]

    def _set(self, trainable: bool) -> None:
        for p in self._actor_params():
            p.requires_grad_(trainable)

    def _on_training_start(self) -> None:
        self._set(self.model.num_timesteps >= self.critic_warmup)

    def _on_rollout_end(self) -> None:  # PPO trains right after this
        self._set(self.model.num_timesteps >= self.critic_warmup)

    def _on_step(self) -> bool:
        return True


def training_callbacks(cfg: TrainConfig, run_dir: Path, stats: TrainingStats, evaluator: Evaluator) -> list:
    """The run's callbacks in SB3 call order: [progress bar], [critic warm-up], statistics, evaluator."""
    cbs: list[BaseCallback] = [stats, evaluator]
    if cfg.critic_warmup > 0 and cfg.algo == "ppo":
        cbs.insert(0, CriticWarmup(cfg.critic_warmup))
    if cfg.progress_bar:
        cbs.insert(0, TqdmBar(run_dir.name))
    return cbs
