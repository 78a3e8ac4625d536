"""Selection evaluation of a BenchMARL policy on the native env: return and the leaderboard's RMS metric.

The selection seeds (``SELECTION_SEED_BASE + k``) are disjoint from every leaderboard scenario's seeds (all
below 1000), so choosing a checkpoint on them never looks at the leaderboard's episodes. Episodes run the
leaderboard's horizon with deterministic actions (the policy's mode); the RMS metric is the leaderboard's
``rms_error`` (``leaderboard.metrics``: RMS slot error after each AUV's convergence time, the last half of
the episode for an AUV that never converged; a terminated episode counts as never converged).

:class:`SelectionEval` is a BenchMARL callback that runs it every ``every`` frames and hands each row to
``sink`` (the ladder driver appends them to its curve CSV).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from benchmarl.experiment.callback import Callback
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from ..leaderboard.metrics import rms_metric
from ..leaderboard.scenarios import SELECTION_SEED_BASE
from ..leaderboard.store import write_atomically
from ..torchrl import AUVFormationTorchRLEnv

__all__ = ["CURVE_FIELDS", "SELECTION_SEED_BASE", "SelectionEval", "append_curve_row", "evaluate_policy", "read_curve",
           "write_atomic", "write_curve"]

INFO_KEYS = ("pos_error", "t")
CURVE_FIELDS = ("frames", "wall_s", "return", "rms_error", "rms_error_median")


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (``leaderboard.store.write_atomically``: never a half-written file)."""
    write_atomically(path, text.encode())


def read_curve(path: Path) -> list[dict[str, float]]:
    if not path.exists():
        return []
    with path.open() as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def write_curve(path: Path, rows: list[dict[str, float]]) -> None:
    lines = [",".join(CURVE_FIELDS)] + [",".join(repr(float(r[k])) for k in CURVE_FIELDS) for r in rows]
    write_atomic(path, "\n".join(lines) + "\n")


def append_curve_row(path: Path, row: dict[str, Any]) -> None:
    """Add one evaluation row (the sink of :class:`SelectionEval`); prints it too."""
    rows = [r for r in read_curve(path) if r["frames"] < row["frames"]] + [row]
    write_curve(path, rows)
    print(f"[ladder] {path.parent}: frames {row['frames']:.0f} return {row['return']:.1f} "
          f"rms {row['rms_error']:.3f} m", flush=True)


def _copy_metrics(td: TensorDictBase, b: int) -> tuple[float, float]:
    """(return, rms_error) of copy b's first episode in a rollout ``td`` (B, T)."""
    done = td["next", "done"][b, :, 0].numpy()
    k = int(np.argmax(done)) + 1 if done.any() else done.shape[0]
    terminated = bool(td["next", "terminated"][b, k - 1, 0])
    first = td["auv", "info"][b, :1]
    after = td["next", "auv", "info"][b, :k]
    t = np.concatenate([first["t"][:, 0].numpy(), after["t"][:, 0].numpy()])
    err = np.concatenate([first["pos_error"].numpy(), after["pos_error"].numpy()])
    ret = float(td["next", "auv", "reward"][b, :k, :, 0].sum(0).mean())
    rms = rms_metric(t, err, terminated)
    finite = rms[np.isfinite(rms)]
    return ret, float(finite.mean()) if finite.size else math.nan


def evaluate_policy(policy: Any, env_kwargs: dict[str, Any], n_seeds: int, horizon: int) -> dict[str, float]:
    """Mean return and mean RMS metric of ``policy`` over ``n_seeds`` selection seeds (one batched rollout)."""
    kw = {k: v for k, v in env_kwargs.items() if k not in ("render_mode", "max_cycles")}
    env = AUVFormationTorchRLEnv(num_envs=n_seeds, seed=SELECTION_SEED_BASE, info_keys=INFO_KEYS, state=True,
                                 max_cycles=horizon, **kw)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.rollout(horizon, policy=policy, break_when_any_done=False)
    rows = [_copy_metrics(td, b) for b in range(n_seeds)]
    rets, rms = np.array([r[0] for r in rows]), np.array([r[1] for r in rows])
    env.close()
    return {"return": float(rets.mean()), "rms_error": float(np.nanmean(rms)) if np.isfinite(rms).any() else math.nan,
            "rms_error_median": float(np.nanmedian(rms)) if np.isfinite(rms).any() else math.nan}


class SelectionEval(Callback):
    """Every ``every`` frames (and at the first batch), :func:`evaluate_policy` on the selection seeds."""

    def __init__(self, env_kwargs: dict[str, Any], every: int, n_seeds: int, horizon: int,
                 sink: Callable[[dict[str, Any]], None]) -> None:
        super().__init__()
        self.env_kwargs, self.every, self.n_seeds, self.horizon, self.sink = env_kwargs, every, n_seeds, horizon, sink

    def on_batch_collected(self, batch: TensorDictBase) -> None:
        frames = int(self.experiment.total_frames)
        before = frames - int(batch.numel())  # stateless: a resumed run goes on at the next multiple
        if before > 0 and frames // self.every == before // self.every:
            return
        row = evaluate_policy(self.experiment.policy, self.env_kwargs, self.n_seeds, self.horizon)
        self.sink({"frames": frames, "wall_s": float(self.experiment.total_time), **row})
