"""``auv-formation`` command line: one entry point for the project's jobs.

    auv-formation demo [--steps N] [--gif PATH]   one episode of the default scenario, summary table
    auv-formation benchmark [--train] ...          simulation / training throughput (scripts/benchmark.py)
    auv-formation reproduce ...                    the paper's runs and report (scripts/reproduce_paper.py)
    auv-formation train ...                        SB3 training (agents/train.py)
    auv-formation leaderboard ...                  every policy on the seeded scenario suite
    auv-formation reward-report ...                per-term reward breakdown (scripts/reward_report.py)

Every subcommand forwards its remaining arguments to the module's ``main(argv)``; ``--help`` works on each.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable

import numpy as np

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "benchmark": ("scripts.benchmark", "simulation (and with --train, SB3 training) throughput"),
    "reproduce": ("scripts.reproduce_paper", "reproduce the paper's runs, Table 7 and figures"),
    "train": ("agents.train", "train an SB3 agent (PPO/SAC/TD3, optionally residual over a baseline)"),
    "leaderboard": ("scripts.leaderboard", "benchmark every policy on the seeded scenario suite"),
    "reward-report": ("scripts.reward_report", "per-term breakdown of the reward for a policy and scenario"),
}


def _load_main(module: str) -> Callable[[list[str]], int]:
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:
        hint = "is the package installed with its [rl] extra?"
        raise SystemExit(f"auv-formation: {module} is not available ({exc}); {hint}") from exc
    return mod.main


def demo(argv: list[str]) -> int:
    """Run one episode of the default scenario with a classical controller and print a summary."""
    parser = argparse.ArgumentParser(prog="auv-formation demo", description=demo.__doc__)
    parser.add_argument("--steps", type=int, default=400, help="control steps (0.5 s each)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--controller", default="pd", help="a baselines.REGISTRY name, or 'zero'")
    parser.add_argument("--gif", default=None, help="also write an animation of the episode (.gif or .mp4)")
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error("--steps must be >= 1")
    from auv_formation_env import auv_formation_v0

    env = auv_formation_v0.parallel_env(max_cycles=args.steps, render_mode="rgb_array" if args.gif else None)
    policy = _demo_policy(args.controller, env)
    if args.gif:
        from auv_formation_env.video import record_episode

        path = record_episode(env, policy, args.gif, seed=args.seed)
        print(f"wrote {path}")
        return 0
    obs, infos = env.reset(seed=args.seed)
    errors = []
    while env.agents:
        obs, rewards, terms, truncs, infos = env.step(policy(obs, infos))
        errors.append([infos[a]["pos_error"] for a in env.possible_agents])
    err = np.array(errors)
    print(f"controller={args.controller} steps={len(err)} t={infos['auv_0']['t']:.1f} s")
    print(f"{'agent':<8}{'final error (m)':>17}{'mean error (m)':>16}")
    for i, a in enumerate(env.possible_agents):
        print(f"{a:<8}{err[-1, i]:>17.2f}{err[:, i].mean():>16.2f}")
    return 0


def _demo_policy(name: str, env) -> Callable:
    if name == "zero":
        return lambda obs, infos: {a: np.zeros(env.action_space(a).shape, np.float32) for a in env.agents}
    try:
        from baselines import make_controller
    except ImportError as exc:
        raise SystemExit(f"auv-formation demo: baselines not available ({exc}); use --controller zero") from exc
    controller = make_controller(name, env.config)
    controller.reset()
    return controller


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    names = ["demo", *SUBCOMMANDS]
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if argv else 2
    cmd, rest = argv[0], argv[1:]
    if cmd == "demo":
        return demo(rest)
    if cmd not in SUBCOMMANDS:
        print(f"auv-formation: unknown command {cmd!r}; choose from {', '.join(names)}", file=sys.stderr)
        return 2
    return int(_load_main(SUBCOMMANDS[cmd][0])(rest) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
