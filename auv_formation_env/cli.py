"""The auv-formation command line: one entry point for the project's jobs (run with --help for the list).

Each subcommand but demo is the ``main(argv)`` of a module (see :data:`SUBCOMMANDS`), run as the program
``auv-formation <command>``. A user mistake ends with exit status 2 and one line on stderr that says what
to fix (:mod:`auv_formation_env.errors`); ``auv-formation --debug <command> ...`` or
``AUV_FORMATION_DEBUG=1`` shows the traceback instead.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from .errors import (
    DEBUG_ENV,
    ArgumentParser,
    UserError,
    check_choice,
    check_suffix,
    check_writable_dir,
    debug_mode,
    run_cli,
)

PROG = "auv-formation"

# command -> (module whose main(argv) runs it, one-line description); demo is defined here
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("auv_formation_env.cli", "one episode of the default scenario with a classical controller, "
             "summary table (and --gif PATH)"),
    "benchmark": ("auv_formation_env.scripts.benchmark",
                  "throughput against MPE2 and VMAS (--train: SB3 training throughput)"),
    "reproduce": ("auv_formation_env.scripts.reproduce_paper",
                  "the paper's runs, Table 7 side by side, claim-by-claim verdicts"),
    "train": ("auv_formation_env.agents.train", "train an SB3 agent (PPO, SAC or TD3; optionally residual over a "
              "baseline, or domain-randomised); --backend rllib: shared-policy PPO on RLlib / Ray"),
    "leaderboard": ("auv_formation_env.scripts.leaderboard",
                    "every policy on the seeded scenario suite: tables and plots"),
    "reward-report": ("auv_formation_env.scripts.reward_report",
                      "per-term breakdown of the reward for a policy and scenario"),
}
# what each subcommand's --out names: a folder it writes into, or a file it writes (checked before it runs)
OUT_KINDS: dict[str, str] = {"benchmark": "file", "reproduce": "folder", "train": "folder", "leaderboard": "folder",
                             "reward-report": "file"}
_OUT_FLAGS = {"benchmark": ("--out",), "reproduce": ("--out",), "train": ("--out",),
              "leaderboard": ("--out", "-o"), "reward-report": ("--out", "-o")}
GLOBAL_OPTIONS = {"-h": "show this help and exit", "--help": "show this help and exit",
                  "--debug": f"show the full traceback of an error (or set {DEBUG_ENV}=1)"}


def top_level_help() -> str:
    """Plain-text help: usage, the subcommands with one-line descriptions, the global options."""
    width = max(len(c) for c in SUBCOMMANDS) + 2
    lines = [f"usage: {PROG} [--debug] <command> [options]", "",
             "AUV formation benchmark: environment demo, baselines, RL training, leaderboard and reports.", "",
             "commands:"]
    lines += [f"  {cmd:<{width}}{desc}" for cmd, (_, desc) in SUBCOMMANDS.items()]
    lines += ["", "global options:", f"  {'-h, --help':<{width}}{GLOBAL_OPTIONS['--help']}",
              f"  {'--debug':<{width}}{GLOBAL_OPTIONS['--debug']}", "",
              f"Run '{PROG} <command> --help' for the options of a command."]
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------ demo


def _demo_parser() -> ArgumentParser:
    parser = ArgumentParser(prog=f"{PROG} demo",
                            description="Run one episode of the default scenario with a classical controller "
                                        "and print each agent's final and mean position error.")
    parser.add_argument("--steps", type=int, default=400, help="control steps (0.5 s each; default 400)")
    parser.add_argument("--seed", type=int, default=0, help="reset seed (default 0)")
    parser.add_argument("--controller", default="pd",
                        help="'zero' or a baselines controller NAME[:PRESET], e.g. pd, asmc:paper (default pd)")
    parser.add_argument("--gif", default=None, help="also write an animation of the episode (.gif or .mp4)")
    return parser


def _controller_spec(spec: str) -> tuple[str, str]:
    """``"asmc:paper"`` -> ("asmc", "paper"), validated against the baselines registry and its presets."""
    name, _, preset = spec.partition(":")
    if name == "zero":
        return name, ""
    try:
        from auv_formation_env.baselines import REGISTRY
    except ImportError as exc:
        raise UserError(f"--controller {spec!r}: the baselines package is not available ({exc}); "
                        "use --controller zero") from exc
    check_choice("--controller", name, ["zero", *REGISTRY])
    return name, check_choice(f"--controller {name}: preset", preset or "tuned", list(REGISTRY[name].PRESETS))


class _Recorder:
    """The env, passed through, with each step's position errors and the last infos kept for the summary."""

    def __init__(self, env: Any) -> None:
        self._env = env
        self.errors: list[list[float]] = []
        self.last_infos: dict[str, dict] = {}

    def __getattr__(self, name: str) -> Any:
        return getattr(self._env, name)

    def reset(self, *args: Any, **kwargs: Any):
        obs, infos = self._env.reset(*args, **kwargs)
        self.errors, self.last_infos = [], infos
        return obs, infos

    def step(self, actions: dict):
        out = self._env.step(actions)
        self.last_infos = out[-1]
        self.errors.append([self.last_infos[a]["pos_error"] for a in self._env.possible_agents])
        return out


def _run_plain(env: Any, policy: Callable, seed: int) -> None:
    obs, infos = env.reset(seed=seed)
    while env.agents:
        obs, _, _, _, infos = env.step(policy(obs, infos))


def demo_summary(rec: _Recorder, controller: str) -> str:
    """The demo's table: final and mean position error per agent."""
    err = np.asarray(rec.errors, dtype=float).reshape(-1, len(rec.possible_agents))
    t = rec.last_infos[rec.possible_agents[0]]["t"]
    lines = [f"controller={controller} steps={len(err)} t={t:.1f} s",
             f"{'agent':<8}{'final error (m)':>17}{'mean error (m)':>16}"]
    for i, a in enumerate(rec.possible_agents):
        final, mean = (err[-1, i], err[:, i].mean()) if len(err) else (float("nan"), float("nan"))
        lines.append(f"{a:<8}{final:>17.2f}{mean:>16.2f}")
    return "\n".join(lines)


def demo(argv: list[str]) -> int:
    """``auv-formation demo``: one episode, a summary table, and with ``--gif`` an animation as well."""
    args = _demo_parser().parse_args(argv)
    if args.steps < 1:
        raise UserError(f"--steps must be >= 1, got {args.steps}")
    name, preset = _controller_spec(args.controller)
    gif = None
    if args.gif:
        from .video import ALLOWED_SUFFIXES

        gif = check_suffix("--gif", args.gif, ALLOWED_SUFFIXES)
        check_writable_dir("--gif folder", gif.parent)
    from auv_formation_env import auv_formation_v0

    env = auv_formation_v0.parallel_env(max_cycles=args.steps, render_mode="rgb_array" if gif else None)
    policy = _demo_policy(name, preset, env)
    rec = _Recorder(env)
    if gif is not None:
        from .video import record_episode

        path = record_episode(rec, policy, gif, seed=args.seed)
    else:
        _run_plain(rec, policy, args.seed)
    print(demo_summary(rec, args.controller))
    if gif is not None:
        print(f"wrote {path}")
    return 0


def _demo_policy(name: str, preset: str, env: Any) -> Callable:
    if name == "zero":
        return lambda obs, infos: {a: np.zeros(env.action_space(a).shape, np.float32) for a in env.agents}
    from auv_formation_env.baselines import make_controller

    controller = make_controller(name, env.config, preset=preset)
    controller.reset()
    return controller


# ------------------------------------------------------------------------------------------ dispatch
def out_values(cmd: str, args: list[str]) -> list[str]:
    """The values given to ``cmd``'s --out flag in ``args`` (``--out X``, ``--out=X``, ``-o X``)."""
    flags = _OUT_FLAGS.get(cmd, ())
    values = []
    for i, arg in enumerate(args):
        if arg in flags and i + 1 < len(args):
            values.append(args[i + 1])
        elif arg.startswith("--out="):
            values.append(arg.split("=", 1)[1])
    return values


def check_out(cmd: str, args: list[str]) -> None:
    """An unusable ``--out`` (a file where a folder is needed, a folder below a file such as ``/dev/null/x``, no
    permission) is a :class:`UserError` before the command runs (a benchmark or a leaderboard would otherwise
    fail only when it writes, minutes later, with a traceback)."""
    if "-h" in args or "--help" in args:
        return
    for value in out_values(cmd, args):
        if not value:
            raise UserError(f"--out is empty; give a {OUT_KINDS[cmd]} path")
        if OUT_KINDS[cmd] == "folder":
            check_writable_dir("--out", value)
            continue
        path = Path(value)
        if path.is_dir():
            raise UserError(f"--out {value!r} is a folder; give the path of the file to write")
        check_writable_dir("--out folder", path.absolute().parent)




def _load_main(module: str) -> Callable[[list[str]], int | None]:
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:
        raise UserError(f"{module} is not available ({exc}); is the package installed with its [rl] extra?") from exc
    return mod.main


@contextmanager
def _program_name(prog: str) -> Iterator[None]:
    """argparse's default ``prog`` is ``sys.argv[0]``: a subcommand parser without its own ``prog`` then
    still reads ``usage: auv-formation <command>``."""
    old = sys.argv[:1]
    sys.argv[:1] = [prog]
    try:
        yield
    finally:
        sys.argv[:1] = old


def _leading_options(argv: list[str]) -> list[str]:
    """The global options: the arguments before the command."""
    n = next((i for i, a in enumerate(argv) if not a.startswith("-")), len(argv))
    return argv[:n]


def _dispatch(argv: list[str]) -> int:
    options = _leading_options(argv)
    for opt in options:
        check_choice("global option", opt, GLOBAL_OPTIONS)
    if "-h" in options or "--help" in options:
        print(top_level_help())
        return 0
    rest = argv[len(options):]
    if not rest:
        raise UserError(f"missing command; choose from {', '.join(SUBCOMMANDS)} (see '{PROG} --help')")
    cmd, args = rest[0], rest[1:]
    check_choice("command", cmd, SUBCOMMANDS)
    prog = f"{PROG} {cmd}"
    check_out(cmd, args)
    body = demo if cmd == "demo" else (lambda a: _load_main(SUBCOMMANDS[cmd][0])(a))
    with _program_name(prog):
        return run_cli(prog, body, args)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``auv-formation``: returns the exit status (2 for a user error, one line on stderr)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    with debug_mode("--debug" in _leading_options(argv)):
        return run_cli(PROG, _dispatch, argv)


if __name__ == "__main__":
    raise SystemExit(main())
