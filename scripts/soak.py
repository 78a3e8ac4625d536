"""Soak: step the env for a long time and watch its memory: ``python -m auv_formation_env.scripts.soak``.

Counts **agent-steps** (one agent's transition; an env step of N agents is N agent-steps; a vector-env step of B
copies is B N). Episodes end and reset as they come (``max_cycles`` or termination), under random actions, and
the infos of every step are read (they are built lazily, so a loop that never reads them tests less). The
resident set size (RSS, from ``/proc/self/status``; the peak RSS from ``getrusage`` elsewhere) is printed at
``--reports`` even intervals; memory is flat when the RSS after the first interval (the warm-up: caches,
allocator pools) grows by less than ``--tolerance-mb`` to the end. Exit status 1 if it does not stay flat.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np


def rss_mb() -> float:
    """Resident set size of this process (MiB): current where /proc is available, else the peak."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024.0 * 1024.0) if sys.platform == "darwin" else peak / 1024.0


def parallel_stepper(n_agents: int, max_cycles: int, seed: int) -> tuple[Callable[[], int], int]:
    """A function doing one parallel-API step (resetting ended episodes) and the agent-steps it counts."""
    from auv_formation_env import auv_formation_v0

    env = auv_formation_v0.parallel_env(n_agents=n_agents, max_cycles=max_cycles)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)

    def step() -> int:
        if not env.agents:
            env.reset()
        _, rewards, _, _, infos = env.step({a: rng.uniform(-1.0, 1.0, 3) for a in env.agents})
        return len(infos) if all(len(i) for i in infos.values()) else 0  # reads every agent's infos

    return step, n_agents


def vector_stepper(n_agents: int, max_cycles: int, seed: int, batch: int) -> tuple[Callable[[], int], int]:
    from auv_formation_env.vector import AUVFormationVectorEnv

    venv = AUVFormationVectorEnv(num_envs=batch, n_agents=n_agents, max_cycles=max_cycles)
    rng = np.random.default_rng(seed)
    venv.reset(seed=seed)

    def step() -> int:
        _, _, _, _, infos = venv.step(rng.uniform(-1.0, 1.0, venv.action_shape))
        return batch * n_agents if infos["eta"].shape[0] == batch else 0

    return step, batch * n_agents


def soak(api: str, agent_steps: int, n_agents: int = 3, max_cycles: int = 200, batch: int = 1024, seed: int = 0,
         reports: int = 10, tolerance_mb: float = 16.0, echo: bool = True) -> dict[str, Any]:
    """Run ``agent_steps`` agent-steps through ``api`` ("parallel" or "vector"); the RSS at each report."""
    if api == "parallel":
        step, per_step = parallel_stepper(n_agents, max_cycles, seed)
    else:
        step, per_step = vector_stepper(n_agents, max_cycles, seed, batch)
    n_steps = max(1, -(-agent_steps // per_step))
    every = max(1, n_steps // reports)
    samples: list[dict[str, float]] = []
    start = time.perf_counter()
    done = 0
    for k in range(1, n_steps + 1):
        if step() != per_step:
            raise RuntimeError("a step returned fewer agent transitions than it should")
        done += per_step
        if k % every == 0 or k == n_steps:
            samples.append({"agent_steps": done, "seconds": round(time.perf_counter() - start, 2),
                            "rss_mb": round(rss_mb(), 1)})
            if echo:
                print(f"{done:>10} agent-steps  {samples[-1]['seconds']:>8.1f} s  RSS {samples[-1]['rss_mb']:8.1f} MiB",
                      flush=True)
    growth = samples[-1]["rss_mb"] - samples[0]["rss_mb"]
    return {"api": api, "n_agents": n_agents, "batch": batch if api == "vector" else 1, "agent_steps": done,
            "env_steps": n_steps, "seconds": samples[-1]["seconds"], "samples": samples,
            "rss_growth_after_warmup_mb": round(growth, 1), "tolerance_mb": tolerance_mb,
            "flat": growth < tolerance_mb}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="auv_formation_env.scripts.soak", description=__doc__.splitlines()[0])
    parser.add_argument("--api", choices=["parallel", "vector"], default="parallel")
    parser.add_argument("--agent-steps", type=float, default=1e6, help="agent-steps to run (default 1e6)")
    parser.add_argument("--n-agents", type=int, default=3)
    parser.add_argument("--batch", type=int, default=1024, help="copies of the vector env (--api vector)")
    parser.add_argument("--max-cycles", type=int, default=200, help="episode length (episodes reset as they end)")
    parser.add_argument("--reports", type=int, default=10)
    parser.add_argument("--tolerance-mb", type=float, default=16.0)
    parser.add_argument("--json", default=None, help="also write the result here")
    args = parser.parse_args(argv)
    result = soak(args.api, int(args.agent_steps), args.n_agents, args.max_cycles, args.batch,
                  reports=args.reports, tolerance_mb=args.tolerance_mb)
    print(f"RSS growth after the first interval: {result['rss_growth_after_warmup_mb']} MiB "
          f"({'flat' if result['flat'] else 'NOT flat'}; tolerance {args.tolerance_mb} MiB)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)
    return 0 if result["flat"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
