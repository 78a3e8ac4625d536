"""SB3 PPO training throughput: our batched adapter vs the mpe2 + SuperSuit recipe, in one run.

Both sides train the same PPO (same hyper-parameters, MLP, 1 torch thread, CPU) on the same number of
parallel agent-envs:

* ``ours``: ``agents.vec_env.AUVFormationSB3VecEnv`` over one ``AUVFormationVectorEnv`` with ``copies``
  fleets of 3 AUVs (``3 * copies`` agent-envs, parameter sharing);
* ``supersuit``: mpe2 ``simple_spread_v3`` (N=3, continuous actions) through
  ``pettingzoo_env_to_vec_env_v1`` + ``concat_vec_envs_v1(..., num_cpus=0, base_class="stable_baselines3")``
  (``copies`` PettingZoo envs x 3 agents; PPO(seed=...) fails on SuperSuit's ConcatVecEnv, so the run is
  seeded with ``set_random_seed`` and ``env.reset(seed=...)`` instead).

Timesteps/s = SB3 timesteps (agent-env transitions, rollouts and PPO updates included) / wall time of
``model.learn``; the median of ``--repeats`` runs per side is reported, with the ratio ours / SuperSuit.
``python scripts/benchmark_train.py [--copies 16] [--steps 49152] [--repeats 3] [--out results.json]``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
import warnings
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as a file from anywhere in the repo

PPO_KWARGS: dict[str, Any] = {"n_steps": 128, "batch_size": 1024, "n_epochs": 5, "learning_rate": 3e-4,
                              "gamma": 0.99, "gae_lambda": 0.95}
NET_ARCH = [64, 64]


def _make_ours(copies: int):
    from agents.vec_env import AUVFormationSB3VecEnv

    return AUVFormationSB3VecEnv(copies, max_cycles=500)


def _make_supersuit(copies: int):
    import supersuit as ss
    from mpe2 import simple_spread_v3

    env = simple_spread_v3.parallel_env(N=3, continuous_actions=True, max_cycles=25)
    env = ss.pettingzoo_env_to_vec_env_v1(env)
    return ss.concat_vec_envs_v1(env, copies, num_cpus=0, base_class="stable_baselines3")


def time_ppo(side: str, copies: int, steps: int, seed: int) -> dict[str, float]:
    """One PPO training of ``steps`` timesteps on ``side`` ("ours" / "supersuit"); returns timesteps/s."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecMonitor

    torch.set_num_threads(1)
    warnings.filterwarnings("ignore", message="The `render_mode` attribute is not defined")  # SuperSuit's
    set_random_seed(seed)
    raw = _make_ours(copies) if side == "ours" else _make_supersuit(copies)
    if side == "ours":
        raw.seed(seed)
    else:  # ConcatVecEnv has no seed(): seed its reset (SB3's learn() resets again, unseeded)
        raw.venv.reset(seed=seed)  # (its SB3 wrapper's reset(seed) calls the missing seed() too)
    env = VecMonitor(raw)
    model = PPO("MlpPolicy", env, policy_kwargs={"net_arch": NET_ARCH}, device="cpu", verbose=0, **PPO_KWARGS)
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    wall = time.perf_counter() - t0
    env.close()
    return {"timesteps": int(model.num_timesteps), "wall_s": wall, "steps_per_s": model.num_timesteps / wall,
            "n_envs": int(env.num_envs)}


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--copies", type=int, default=16, help="fleet copies / PettingZoo envs (x 3 agents)")
    parser.add_argument("--steps", type=int, default=48 * 128 * 8, help="PPO timesteps per run")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=str, default="outputs/benchmark_train.json")
    args = parser.parse_args(argv)
    runs: dict[str, list[dict[str, float]]] = {"ours": [], "supersuit": []}
    for r in range(args.repeats):  # interleaved, so load changes on a shared machine hit both sides
        for side in runs:
            runs[side].append(time_ppo(side, args.copies, args.steps, args.seed + r))
    med = {side: statistics.median(x["steps_per_s"] for x in v) for side, v in runs.items()}
    ratio = med["ours"] / med["supersuit"]
    import stable_baselines3
    import supersuit
    import torch

    result = {
        "copies": args.copies,
        "agent_envs": runs["ours"][0]["n_envs"],
        "steps_per_run": args.steps,
        "repeats": args.repeats,
        "ppo": {**PPO_KWARGS, "net_arch": NET_ARCH},
        "median_steps_per_s": {k: round(v, 1) for k, v in med.items()},
        "ratio_ours_over_supersuit": round(ratio, 3),
        "target_ratio": 1.5,
        "runs": runs,
        "machine": f"{platform.machine()} {platform.system()} python {platform.python_version()}, torch "
                   f"{torch.__version__} (1 thread), SB3 {stable_baselines3.__version__}, SuperSuit "
                   f"{supersuit.__version__}",
    }
    print(f"{'env':<34} {'agent-envs':>10} {'median steps/s':>15}  runs")
    labels = {"ours": "auv_formation (agents.vec_env)", "supersuit": "simple_spread_v3 (SuperSuit)"}
    for side in runs:
        each = ", ".join(f"{x['steps_per_s']:.0f}" for x in runs[side])
        print(f"{labels[side]:<34} {runs[side][0]['n_envs']:>10} {med[side]:>15.0f}  [{each}]")
    print(f"ratio ours / SuperSuit: {ratio:.2f}x (target >= 1.5x)")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    print(f"wrote {out}")
    return result


if __name__ == "__main__":
    main(sys.argv[1:])
    sys.exit(0)
