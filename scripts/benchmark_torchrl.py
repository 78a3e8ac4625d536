"""Same-run benchmark rows of the TorchRL/BenchMARL door (issue 21 targets), all timed in one process:

1. random rollout, agent-steps/s: the native ``AUVFormationTorchRLEnv`` at B copies against TorchRL's
   ``PettingZooWrapper`` on the parallel env (one copy; the route a new user takes) and against the raw
   ``AUVFormationVectorEnv`` at the same B (NumPy actions, no tensors);
2. BenchMARL MAPPO training frames/s: ``auv_formation/default`` against VMAS ``navigation``, the same BenchMARL
   experiment config (algorithm, model, batch, copies, iterations) for both.

    python scripts/benchmark_torchrl.py                 # B = 1024, 2 MAPPO iterations of 3000 frames (10 copies)
    python scripts/benchmark_torchrl.py --quick         # smaller, for a smoke run
    python scripts/benchmark_torchrl.py --json rows.json

Timings on a shared machine are noisy: read the ratios (same run), and the load printed with them. torch
runs on one thread.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np


def _native_rate(num_envs: int, steps: int) -> float:
    from auv_formation_env.torchrl import AUVFormationTorchRLEnv

    env = AUVFormationTorchRLEnv(num_envs=num_envs, max_cycles=steps + 10, seed=0)
    td = env.reset()
    actions = [env.action_spec.rand() for _ in range(4)]
    start = time.perf_counter()
    for k in range(steps):
        td.update(actions[k % 4])
        td = env.step(td)["next"]
    return num_envs * env.n_agents * steps / (time.perf_counter() - start)


def _vector_rate(num_envs: int, steps: int) -> float:
    from auv_formation_env.vector import AUVFormationVectorEnv

    venv = AUVFormationVectorEnv(num_envs=num_envs, max_cycles=steps + 10)
    venv.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = [rng.uniform(-1, 1, venv.action_shape) for _ in range(4)]
    start = time.perf_counter()
    for k in range(steps):
        venv.step(actions[k % 4])
    return num_envs * venv.n_agents * steps / (time.perf_counter() - start)


def _pettingzoo_wrapper_rate(steps: int) -> float:
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    from auv_formation_env import auv_formation_v0

    env = PettingZooWrapper(auv_formation_v0.parallel_env(max_cycles=steps + 10), use_mask=False,
                            categorical_actions=False, seed=0, device="cpu")
    env.rollout(3)
    start = time.perf_counter()
    env.rollout(steps)
    return 3 * steps / (time.perf_counter() - start)


def rollout_rows(num_envs: int, steps: int, pz_steps: int) -> dict[str, Any]:
    native = _native_rate(num_envs, steps)
    raw = _vector_rate(num_envs, steps)
    pz = _pettingzoo_wrapper_rate(pz_steps)
    return {"num_envs": num_envs, "native_agent_steps_s": native, "vector_agent_steps_s": raw,
            "pettingzoo_wrapper_agent_steps_s": pz, "native_over_pettingzoo_wrapper": native / pz,
            "native_over_vector": native / raw}


def _mappo_rate(task: Any, frames_per_batch: int, n_envs: int, iters: int) -> float:
    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment
    from benchmarl.models.mlp import MlpConfig

    from auv_formation_env.benchmarl import experiment_config

    config = experiment_config(max_n_iters=iters, max_n_frames=None, on_policy_n_envs_per_worker=n_envs,
                               on_policy_collected_frames_per_batch=frames_per_batch, evaluation=False, render=False,
                               loggers=[], create_json=False, save_folder=tempfile.mkdtemp(), checkpoint_interval=0)
    experiment = Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(),
                            model_config=MlpConfig.get_from_yaml(), critic_model_config=MlpConfig.get_from_yaml(),
                            seed=0, config=config)
    experiment.run()
    return experiment.total_frames / experiment.total_time


def training_rows(frames_per_batch: int, n_envs: int, iters: int) -> dict[str, Any]:
    from benchmarl.environments import VmasTask

    from auv_formation_env.benchmarl import AUVFormationTask

    ours = _mappo_rate(AUVFormationTask.DEFAULT.get_task(config={"max_cycles": 600, "render_mode": None}),
                       frames_per_batch, n_envs, iters)
    vmas = _mappo_rate(VmasTask.NAVIGATION.get_from_yaml(), frames_per_batch, n_envs, iters)
    return {"frames_per_batch": frames_per_batch, "n_envs": n_envs, "iterations": iters,
            "auv_default_frames_s": ours, "vmas_navigation_frames_s": vmas, "auv_over_vmas": ours / vmas}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--skip-training", action="store_true")
    args = p.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    B, steps, pz_steps = (256, 20, 30) if args.quick else (1024, 50, 100)
    batch, envs, iters = (1200, 10, 1) if args.quick else (3000, 10, 2)
    rows: dict[str, Any] = {"load_before": os.getloadavg(), "rollout": rollout_rows(B, steps, pz_steps)}
    print(json.dumps(rows["rollout"], indent=1), flush=True)
    if not args.skip_training:
        rows["training"] = training_rows(batch, envs, iters)
        print(json.dumps(rows["training"], indent=1), flush=True)
    rows["load_after"] = os.getloadavg()
    print(f"load {rows['load_before']} -> {rows['load_after']}")
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
