"""Simulation throughput of auv_formation_v0 against PettingZoo MPE2's simple_spread, in the same run.

    python scripts/benchmark.py                 # env stepping (parallel API and batched core)
    python scripts/benchmark.py --train         # SB3 PPO timesteps/s: our adapter vs mpe2 + SuperSuit

For each case the step loop is timed ``--repeats`` times (median reported) with pre-drawn random actions
(``terminate_on_collision=False`` for ours, since MPE2 never terminates; an episode that still ends inside
the timed window is reset, and the reset counts). Prints a table and writes JSON (``--out``). Torch is not used
here; numpy's BLAS threads are limited to 1 so both peers get the same single core.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

STEPS_PARALLEL = 400
# Default scenario (acoustic comms, actuator limits), but random actions must not end episodes inside the
# timed window: MPE2 has no termination either. Collisions are still detected and reported.
THROUGHPUT_KW = {"max_cycles": 10**9, "terminate_on_collision": False, "divergence_bound": 1e9}
STEPS_BATCHED = {1: 400, 64: 200, 1024: 40, 4096: 12}


def _time_loop(step, n_steps: int, repeats: int) -> float:
    """Median seconds per step over ``repeats`` timed loops of ``n_steps`` (after one warm-up loop)."""
    step(min(n_steps, 20))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        step(n_steps)
        times.append((time.perf_counter() - t0) / n_steps)
    return statistics.median(times)


def _parallel_case(make_env, n_agents: int, repeats: int) -> dict:
    env = make_env()
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    spaces = {a: env.action_space(a) for a in env.agents}
    pool = [
        {a: rng.uniform(s.low, s.high).astype(s.dtype) for a, s in spaces.items()} for _ in range(64)
    ]

    def run(n: int) -> None:
        for k in range(n):
            if not env.agents:  # an episode that ended (e.g. a collision under random actions) restarts
                env.reset()
            env.step(pool[k % 64])

    sec = _time_loop(run, STEPS_PARALLEL, repeats)
    return {"steps_per_s": 1.0 / sec, "agent_steps_per_s": n_agents / sec, "us_per_agent_step": 1e6 * sec / n_agents}


def bench_ours_parallel(n_agents: int, repeats: int) -> dict:
    from auv_formation_env import auv_formation_v0

    make = lambda: auv_formation_v0.parallel_env(n_agents=n_agents, **THROUGHPUT_KW)  # noqa: E731
    return _parallel_case(make, n_agents, repeats)


def bench_mpe2(n_agents: int, repeats: int) -> dict | None:
    try:
        from mpe2 import simple_spread_v3
    except ImportError:
        return None
    make = lambda: simple_spread_v3.parallel_env(N=n_agents, continuous_actions=True, max_cycles=10**9)  # noqa: E731
    return _parallel_case(make, n_agents, repeats)


def bench_batched(n_batch: int, n_agents: int, repeats: int) -> dict:
    from auv_formation_env.vector import AUVFormationVectorEnv

    venv = AUVFormationVectorEnv(num_envs=n_batch, n_agents=n_agents, **THROUGHPUT_KW)
    venv.reset(seed=0)
    rng = np.random.default_rng(0)
    pool = rng.uniform(-1, 1, (4, n_batch, n_agents, 3)).astype(np.float32)

    def run(n: int) -> None:
        for k in range(n):
            venv.step(pool[k % 4])

    sec = _time_loop(run, STEPS_BATCHED.get(n_batch, 20), repeats)
    return {
        "steps_per_s": 1.0 / sec,
        "agent_steps_per_s": n_batch * n_agents / sec,
        "us_per_agent_step": 1e6 * sec / (n_batch * n_agents),
    }


def run_env_benchmark(repeats: int) -> dict:
    rows = []
    for n in (3, 10):
        rows.append({"case": f"auv_formation_v0 parallel N={n}", **bench_ours_parallel(n, repeats)})
        peer = bench_mpe2(n, repeats)
        if peer is not None:
            rows.append({"case": f"mpe2 simple_spread_v3 parallel N={n}", **peer})
    for b in (1, 64, 1024, 4096):
        rows.append({"case": f"auv_formation_v0 batched B={b} N=3", **bench_batched(b, 3, repeats)})
    by_case = {r["case"]: r for r in rows}
    ratios = {}
    for n in (3, 10):
        ours = by_case.get(f"auv_formation_v0 parallel N={n}")
        peer = by_case.get(f"mpe2 simple_spread_v3 parallel N={n}")
        if ours and peer:
            ratios[f"parallel N={n}: ours / mpe2 agent-steps/s"] = ours["agent_steps_per_s"] / peer["agent_steps_per_s"]
    return {"rows": rows, "ratios": ratios}


def _machine() -> dict:
    return {"python": sys.version.split()[0], "platform": platform.platform(), "cpus": os.cpu_count(),
            "numpy": np.__version__}


def print_table(result: dict) -> None:
    print(f"{'case':<42} {'steps/s':>12} {'agent-steps/s':>15} {'us/agent-step':>14}")
    for r in result["rows"]:
        rate, agent_rate, cost = r["steps_per_s"], r["agent_steps_per_s"], r["us_per_agent_step"]
        print(f"{r['case']:<42} {rate:>12.0f} {agent_rate:>15.0f} {cost:>14.2f}")
    for k, v in result["ratios"].items():
        print(f"{k}: {v:.2f}x")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5, help="timed loops per case (median reported)")
    parser.add_argument("--out", type=Path, default=Path("outputs/benchmark.json"), help="JSON output path")
    parser.add_argument("--train", action="store_true", help="benchmark SB3 PPO training throughput instead")
    args, rest = parser.parse_known_args(argv)
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")
    if args.train:
        from scripts.benchmark_train import main as train_main

        return train_main(rest)
    if rest:
        parser.error(f"unrecognised arguments: {' '.join(rest)}")
    result = {"machine": _machine(), **run_env_benchmark(args.repeats)}
    print_table(result)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=2))
    os.replace(tmp, args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    raise SystemExit(main())
