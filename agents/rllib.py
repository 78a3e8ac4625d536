"""Shared-policy multi-agent PPO on RLlib (Ray): ``auv-formation train --backend rllib``
(``python -m auv_formation_env.agents.rllib``).

Every AUV of the fleet maps to one RLlib module (``shared``): parameter sharing, as the SB3 trainer. The
env is the PettingZoo parallel env through RLlib's ``ParallelPettingZooEnv``; sampling runs on
``--num-env-runners`` Ray actors (0: in this process) with ``--envs-per-runner`` env copies each, the PPO
update in this process (RLlib's local learner). ``--address`` joins an existing Ray cluster (``ray start
--head`` on one machine, ``ray start --address HEAD:6379`` on the others), whose nodes then host the env
runners; without it a local Ray instance is started (and stopped at the end).

The common flags are the SB3 trainer's (``--scenario``, ``--n-agents``, ``--seed``, ``--out``, ``--run-name``,
``--max-cycles``, ``--net-arch``, ``--learning-rate``, ``--gamma``, ``--threads``). A run writes to
``<out>/<run-name or <scenario>_rllib-ppo_s<seed>_<time>>/``:

* ``config.json``: the options, the env keywords, the versions;
* ``result.json``: RLlib's result dict of every iteration, one JSON line each, its numbers flattened to
  ``a/b/c`` keys (``env_runners/episode_return_mean``, ``timers/learner_update_timer``, ...), and ``tb/``: the
  same scalars for TensorBoard under Ray Tune's tags (``ray/tune/env_runners/episode_return_mean``, ...);
* ``metrics.jsonl``: one line per iteration: time, env steps and env steps per second, episode return;
* ``checkpoints/iter_<n>/`` every ``--checkpoint-freq`` iterations and ``checkpoint/`` at the end: RLlib
  checkpoints (``Algorithm.from_checkpoint``; ``--resume`` continues from one);
* ``policy.pt`` + ``policy.json``: the trained actor exported to plain torch (:mod:`agents.rllib_policy`):
  ``agents.load(path)``, the leaderboard (``--policies <run>/policy.pt``) and the FleetPolicy interface run
  it without ray; ``summary.json``: iterations, steps, wall time, throughput, paths.

Ray and RLlib are imported only to train (``pip install 'auv-formation-env[clients]'``: ray[rllib]==2.61.0,
which needs gymnasium 1.2.2); ``--help`` and the checks of the flags work without them.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from auv_formation_env.errors import ArgumentParser, UserError, as_user_error, check_choice, check_writable_dir, run_cli
from auv_formation_env.leaderboard.ray_backend import INSTALL_HINT

from .common import check_int, check_positive, parse_net_arch, scenario_env_kwargs, training_scenarios

__all__ = ["ENV_NAME", "MODULE_ID", "RLlibConfig", "RLlibResult", "build_algo_config", "main", "parse_args", "train"]

ENV_NAME = "auv_formation_v0"
MODULE_ID = "shared"  # every agent maps to this one RLModule (parameter sharing)
TB_PREFIX = "ray/tune"  # Tune's TensorBoard tag prefix


@dataclass
class RLlibConfig:
    """Options of one RLlib run (CLI flags are the field names with dashes: ``--num-env-runners``)."""

    scenario: str = "default"  # env preset (default, paper_circle, ...) or leaderboard scenario (lossy_acoustics, ...)
    n_agents: int | None = None  # AUVs per fleet; None: the scenario's
    seed: int = 0  # seeds RLlib (env runners, module init)
    iterations: int = 20  # PPO training iterations (each samples --train-batch env steps)
    num_env_runners: int = 1  # Ray actors sampling the env (0: sample in this process)
    envs_per_runner: int = 4  # env copies per env runner (batched inference: ~1.7x the samples/s of 1 here)
    address: str | None = None  # Ray cluster to join (auto, HOST:6379, ray://HOST:10001); None: a local instance
    train_batch: int = 4000  # env steps per iteration (RLlib's train_batch_size_per_learner)
    minibatch: int = 1000  # SGD minibatch (env steps)
    epochs: int = 5  # SGD passes over each batch
    learning_rate: float = 3e-4
    gamma: float = 0.99
    net_arch: str = "64,64"  # hidden layer sizes of the actor and the critic, comma-separated
    max_cycles: int | None = None  # training episode horizon (steps); None: the scenario's
    checkpoint_freq: int = 10  # iterations between checkpoints (0: only the final one)
    out: str = "runs"  # output directory (a run folder is created inside)
    run_name: str | None = None  # run folder name; None: <scenario>_rllib-ppo_s<seed>_<time>
    resume: str | None = None  # an RLlib checkpoint folder to continue from (its iterations count)
    threads: int = 1  # torch CPU threads of the learner
    backend: str = "rllib"  # accepted so that `auv-formation train --backend rllib ...` can pass its argv

    def __post_init__(self) -> None:
        """Cheap checks of every field (``UserError`` naming the flag)."""
        check_choice("--backend", self.backend, ("rllib",))
        check_choice("--scenario", self.scenario, _training_scenarios())
        for name, low in (("iterations", 1), ("num_env_runners", 0), ("envs_per_runner", 1), ("train_batch", 2),
                          ("minibatch", 1), ("epochs", 1), ("checkpoint_freq", 0), ("threads", 1)):
            check_int(name, getattr(self, name), low)
        for name in ("n_agents", "max_cycles"):
            if getattr(self, name) is not None:
                check_int(name, getattr(self, name), 1)
        if self.minibatch > self.train_batch:
            raise UserError(f"--minibatch ({self.minibatch}) must be <= --train-batch ({self.train_batch})")
        for name, high in (("learning_rate", None), ("gamma", 1.0)):
            check_positive(name, getattr(self, name), high)
        if self.address is not None and not self.address.strip():
            raise UserError("--address must be a Ray cluster address such as auto, HOST:6379 or ray://HOST:10001")
        self.arch()

    def arch(self) -> list[int]:
        return parse_net_arch(self.net_arch)

    def env_kwargs(self, training: bool = True) -> dict[str, Any]:
        """``parallel_env`` keywords of the training env (``training=True``: the scenario's, ``--n-agents``,
        ``--max-cycles``) or of the env the exported policy is for (the scenario's own horizon)."""
        kw, horizon = scenario_env_kwargs(self.scenario)
        if self.n_agents is not None:
            kw["n_agents"] = int(self.n_agents)
        if training and self.max_cycles is not None:
            kw["max_cycles"] = int(self.max_cycles)
        elif horizon is not None:
            kw["max_cycles"] = horizon
        return kw

    def default_run_name(self) -> str:
        return f"{self.scenario}_rllib-ppo_s{self.seed}_{time.strftime('%Y%m%d-%H%M%S')}"


def _training_scenarios() -> list[str]:
    return training_scenarios()


@dataclass
class RLlibResult:
    run_dir: Path
    policy_path: Path
    checkpoint: Path
    iterations: int
    env_steps: int
    wall_s: float
    interrupted: bool
    history: list[dict[str, Any]]


# ------------------------------------------------------------------------------------------ CLI


def _none_or(kind: type):
    def convert(value: str):
        return None if value.lower() in ("", "none", "null") else kind(value)

    convert.__name__ = kind.__name__
    return convert


def _field_comments() -> dict[str, str]:
    import inspect

    out = {}
    for line in inspect.getsource(RLlibConfig).splitlines():
        line = line.strip()
        if ":" in line and "#" in line and not line.startswith(("#", '"')):
            out[line.split(":")[0].strip()] = line.split("#", 1)[1].strip()
    return out


_OPTIONAL_INTS = ("n_agents", "max_cycles")


def build_parser() -> ArgumentParser:
    """One flag per :class:`RLlibConfig` field."""
    parser = ArgumentParser(prog="auv-formation train --backend rllib",
                            description="Train a shared-policy multi-agent PPO on auv_formation_v0 with RLlib (Ray).")
    comments = _field_comments()
    for f in dataclasses.fields(RLlibConfig):
        default = f.default
        kind = {int: int, float: float, str: str}.get(type(default))
        if default is None:
            kind = _none_or(int) if f.name in _OPTIONAL_INTS else _none_or(str)
        text = f"{comments.get(f.name, '')} (default {default})".replace("%", "%%")
        parser.add_argument("--" + f.name.replace("_", "-"), type=kind, default=default, help=text)
    return parser


def parse_args(argv: list[str] | None = None) -> RLlibConfig:
    return RLlibConfig(**vars(build_parser().parse_args(argv)))


def check_args(cfg: RLlibConfig) -> None:
    """What a run needs before Ray starts: valid env keywords, a writable ``--out``, a ``--resume`` folder."""
    from auv_formation_env.config import make_config

    with as_user_error(f"--scenario {cfg.scenario}"):
        make_config(**cfg.env_kwargs())
    if cfg.resume is not None and not Path(cfg.resume).is_dir():
        raise UserError(f"--resume {cfg.resume!r} is not an RLlib checkpoint folder (e.g. <run>/checkpoint)")
    check_writable_dir("--out", cfg.out)
    _import_rllib()


def _import_rllib() -> Any:
    try:
        import ray
        import ray.rllib  # noqa: F401
    except ImportError as exc:
        raise UserError(f"--backend rllib needs ray[rllib], which cannot be imported ({exc}); install it with "
                        f"{INSTALL_HINT}") from exc
    return ray


# ------------------------------------------------------------------------------------------ env and config


def make_env(env_config: dict[str, Any]) -> Any:
    """The RLlib env of one env runner: ``ParallelPettingZooEnv(parallel_env(**env_config))``."""
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    from auv_formation_env.auv_formation.auv_formation import parallel_env

    return ParallelPettingZooEnv(parallel_env(**dict(env_config)))


def _to_shared(agent_id: Any, *args: Any, **kwargs: Any) -> str:
    return MODULE_ID


def build_algo_config(cfg: RLlibConfig) -> Any:
    """The ``PPOConfig`` of a run: one shared module, the env keywords, the sampling and SGD sizes."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.tune.registry import register_env

    register_env(ENV_NAME, make_env)
    hidden = cfg.arch()
    return (
        PPOConfig()
        .api_stack(enable_rl_module_and_learner=True, enable_env_runner_and_connector_v2=True)  # RLlib's default
        .environment(ENV_NAME, env_config=cfg.env_kwargs())
        .framework("torch")
        .env_runners(num_env_runners=cfg.num_env_runners, num_envs_per_env_runner=cfg.envs_per_runner,
                     num_cpus_per_env_runner=1, rollout_fragment_length="auto")
        .multi_agent(policies={MODULE_ID}, policy_mapping_fn=_to_shared)
        .rl_module(model_config=DefaultModelConfig(fcnet_hiddens=hidden, fcnet_activation="tanh",
                                                   head_fcnet_hiddens=[], vf_share_layers=False))
        .training(train_batch_size_per_learner=cfg.train_batch, minibatch_size=cfg.minibatch,
                  num_epochs=cfg.epochs, lr=cfg.learning_rate, gamma=cfg.gamma)
        .debugging(seed=cfg.seed)
    )


def _ray_cpus(cfg: RLlibConfig) -> int:
    """CPUs of a local Ray instance: never fewer than env runners (Ray would wait forever for the missing ones)."""
    return max(os.cpu_count() or 1, cfg.num_env_runners)


# ------------------------------------------------------------------------------------------ metrics


def _scalar(value: Any) -> float | int | None:
    """A finite number as a plain Python number (None otherwise)."""
    try:
        import numpy as np

        if isinstance(value, (bool, np.bool_)):
            return int(value)
        x = float(value)
    except (TypeError, ValueError):
        return None
    return (int(x) if float(x).is_integer() and abs(x) < 2**53 else x) if math.isfinite(x) else None


def flat_scalars(result: dict[str, Any], prefix: str = "") -> dict[str, float | int]:
    """RLlib's nested result dict as ``{"a/b/c": number}`` (the finite numbers only; ``config`` left out)."""
    out: dict[str, float | int] = {}
    for key, value in result.items():
        if key == "config":
            continue
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flat_scalars(value, name + "/"))
        else:
            x = _scalar(value)
            if x is not None:
                out[name] = x
    return out


def iteration_metrics(result: dict[str, Any]) -> dict[str, Any]:
    """The line of ``metrics.jsonl`` for one iteration's result."""
    runners = result.get("env_runners", {})
    steps = _scalar(runners.get("num_env_steps_sampled")) or 0
    agent_steps = sum(_scalar(v) or 0 for v in (runners.get("num_agent_steps_sampled") or {}).values())
    dt = float(result.get("time_this_iter_s") or 0.0)
    return {
        "iteration": int(result["training_iteration"]),
        "time_s": round(dt, 3),
        "env_steps": steps,
        "env_steps_lifetime": _scalar(result.get("num_env_steps_sampled_lifetime")),
        "env_steps_per_s": round(steps / dt, 1) if dt > 0 else None,
        "agent_steps_per_s": round(agent_steps / dt, 1) if dt > 0 else None,
        "sampling_s": _scalar(result.get("timers", {}).get("env_runner_sampling_timer")),
        "learner_s": _scalar(result.get("timers", {}).get("learner_update_timer")),
        "episode_return_mean": _scalar(runners.get("episode_return_mean")),
        "episode_len_mean": _scalar(runners.get("episode_len_mean")),
        "episodes": _scalar(runners.get("num_episodes")),
    }


class MetricsWriter:
    """``result.json`` (RLlib's result per iteration), ``metrics.jsonl`` and TensorBoard scalars in ``tb/``."""

    def __init__(self, run_dir: Path) -> None:
        self.result = open(run_dir / "result.json", "a", encoding="utf-8")  # noqa: SIM115 - closed in close()
        self.metrics = open(run_dir / "metrics.jsonl", "a", encoding="utf-8")  # noqa: SIM115
        try:
            from tensorboardX import SummaryWriter
        except ImportError:
            self.tb = None
        else:
            self.tb = SummaryWriter(str(run_dir / "tb"))

    def write(self, result: dict[str, Any]) -> dict[str, Any]:
        scalars = flat_scalars(result)
        line = iteration_metrics(result)
        self.result.write(json.dumps(scalars) + "\n")
        self.metrics.write(json.dumps(line) + "\n")
        self.result.flush()
        self.metrics.flush()
        if self.tb is not None:
            step = int(scalars.get("num_env_steps_sampled_lifetime", line["iteration"]))
            for name, value in scalars.items():
                self.tb.add_scalar(f"{TB_PREFIX}/{name}", value, global_step=step)
            self.tb.flush()
        return line

    def close(self) -> None:
        self.result.close()
        self.metrics.close()
        if self.tb is not None:
            self.tb.close()


# ------------------------------------------------------------------------------------------ training


def _versions() -> dict[str, str]:
    import gymnasium
    import ray
    import torch

    return {"ray": ray.__version__, "torch": torch.__version__, "gymnasium": gymnasium.__version__,
            "python": platform.python_version()}


def export_policy(algo: Any, cfg: RLlibConfig, run_dir: Path, iterations: int, env_steps: int,
                  checkpoint: Path) -> Path:
    """The shared module's actor as ``run_dir/policy.pt`` + ``policy.json`` (``rllib_policy.export_actor``)."""
    from auv_formation_env.config import make_config

    from .rllib_policy import export_actor

    env_kw = cfg.env_kwargs(training=False)
    meta = {"env": env_kw, "action_dim": make_config(**env_kw).action_dim, "name": run_dir.name,
            "iterations": iterations, "env_steps": env_steps, "ray_version": _versions()["ray"],
            "checkpoint": str(checkpoint), "train_config": dataclasses.asdict(cfg)}
    return export_actor(algo.get_module(MODULE_ID), run_dir / "policy.pt", meta)


def _progress_line(line: dict[str, Any], total: int) -> str:
    ret = line["episode_return_mean"]
    ret_text = f"return {ret:.1f}" if ret is not None else "no episode finished yet"
    return (f"[rllib] iter {line['iteration']}/{total}: {line['env_steps']} env steps in {line['time_s']:.1f} s "
            f"({line['env_steps_per_s']} env steps/s), {ret_text}")


def _train_loop(algo: Any, cfg: RLlibConfig, run_dir: Path, history: list[dict[str, Any]]) -> None:
    writer = MetricsWriter(run_dir)
    try:
        start = int(algo.iteration)
        for _ in range(cfg.iterations):
            line = writer.write(algo.train())
            history.append(line)
            print(_progress_line(line, start + cfg.iterations), flush=True)
            if cfg.checkpoint_freq and line["iteration"] % cfg.checkpoint_freq == 0:
                algo.save_to_path(str((run_dir / "checkpoints" / f"iter_{line['iteration']:04d}").resolve()))
    finally:
        writer.close()


def train(cfg: RLlibConfig) -> RLlibResult:
    """Run one RLlib training (see the module docstring for what it writes)."""
    import torch

    from auv_formation_env.leaderboard.ray_backend import ray_session

    torch.set_num_threads(cfg.threads)
    run_dir = Path(cfg.out) / (cfg.run_name or cfg.default_run_name())
    run_dir.mkdir(parents=True, exist_ok=True)
    with ray_session(cfg.address, _ray_cpus(cfg)) as ray:  # the caller's Ray, the cluster, or a local instance
        algo = build_algo_config(cfg).build_algo()
        try:
            if cfg.resume is not None:
                algo.restore_from_path(str(Path(cfg.resume).resolve()))
            _write_config(cfg, run_dir, ray.cluster_resources().get("CPU"))
            result = _train_and_export(algo, cfg, run_dir)
        finally:
            algo.stop()
            _remove_empty_logdir(algo)
    _write_summary(result, cfg)
    return result


def _remove_empty_logdir(algo: Any) -> None:
    """RLlib's Algorithm makes an (unused, empty) ``~/ray_results/<date><random>`` folder: remove it."""
    logdir = getattr(algo, "logdir", None)
    if logdir and os.path.isdir(logdir) and not os.listdir(logdir):
        os.rmdir(logdir)


def _write_config(cfg: RLlibConfig, run_dir: Path, cluster_cpus: float | None) -> None:
    (run_dir / "config.json").write_text(json.dumps(
        {"options": dataclasses.asdict(cfg), "env": cfg.env_kwargs(), "eval_env": cfg.env_kwargs(training=False),
         "versions": _versions(), "cluster_cpus": cluster_cpus}, indent=1, default=str))


def _train_and_export(algo: Any, cfg: RLlibConfig, run_dir: Path) -> RLlibResult:
    """The iterations (Ctrl-C ends them early), then the final checkpoint and the policy export."""
    history: list[dict[str, Any]] = []
    interrupted = False
    t0 = time.perf_counter()
    try:
        _train_loop(algo, cfg, run_dir, history)
    except KeyboardInterrupt:
        interrupted = True
        print("\n[rllib] interrupted: saving the checkpoint and the policy", file=sys.stderr)
    wall = time.perf_counter() - t0
    checkpoint = Path(algo.save_to_path(str((run_dir / "checkpoint").resolve())))
    env_steps = int(history[-1]["env_steps_lifetime"] or 0) if history else 0
    policy = export_policy(algo, cfg, run_dir, int(algo.iteration), env_steps, checkpoint)
    return RLlibResult(run_dir, policy, checkpoint, len(history), env_steps, wall, interrupted, history)


def _write_summary(result: RLlibResult, cfg: RLlibConfig) -> None:
    times = [h["time_s"] for h in result.history[1:]] or [h["time_s"] for h in result.history]  # first: warm-up
    rates = [h["env_steps_per_s"] for h in result.history[1:] if h["env_steps_per_s"]]
    summary = {
        "run": result.run_dir.name, "iterations": result.iterations, "env_steps": result.env_steps,
        "wall_s": round(result.wall_s, 1), "interrupted": result.interrupted,
        "num_env_runners": cfg.num_env_runners, "envs_per_runner": cfg.envs_per_runner, "address": cfg.address,
        "iteration_s_mean_after_first": round(sum(times) / len(times), 2) if times else None,
        "env_steps_per_s_mean_after_first": round(sum(rates) / len(rates), 1) if rates else None,
        "final_episode_return_mean": result.history[-1]["episode_return_mean"] if result.history else None,
        "policy": str(result.policy_path), "checkpoint": str(result.checkpoint),
        "machine": f"{platform.machine()} {os.cpu_count()} CPUs, {platform.system()} {platform.release()}",
    }
    (result.run_dir / "summary.json").write_text(json.dumps(summary, indent=1))


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``auv-formation train --backend rllib`` (``python -m auv_formation_env.agents.rllib``): 0,
    130 when interrupted (checkpoint and policy saved), 2 with one line on stderr for a mistake in the flags."""
    return run_cli("auv-formation train --backend rllib", _main, argv)


def _main(argv: list[str]) -> int:
    cfg = parse_args(argv)
    check_args(cfg)
    result = train(cfg)
    print(f"[rllib] {result.iterations} iteration(s), {result.env_steps} env steps in {result.wall_s:.0f} s -> "
          f"{result.run_dir}\n[rllib] policy: {result.policy_path} (agents.load / leaderboard --policies); "
          f"checkpoint: {result.checkpoint}")
    return 130 if result.interrupted else 0


if __name__ == "__main__":
    sys.exit(main())
