"""Train SB3 agents (PPO, SAC, TD3) on the AUV formation env with parameter sharing across agents.

CLI: ``auv-formation train --algo ppo --copies 16 --total-steps 300000``
(or ``python -m auv_formation_env.agents.train``).
Every option is a field of :class:`TrainConfig`; ``--help`` lists them. ``--scenario`` is an env preset
(``auv_formation_env.config.SCENARIOS``: default, paper_circle, ...) or a leaderboard scenario
(``auv_formation_env.leaderboard.scenarios``: lossy_acoustics, fleet_wedge_10, ...), which trains on that
scenario's env keywords and evaluates on its horizon; a name in both is the env preset. A mistake in the
flags (a misspelt name, a folder that cannot be written) ends with one line on stderr and exit status 2.

A run writes to ``<out>/<scenario>_<algo>[_res-<base>]_s<seed>_<YYYYmmdd-HHMMSS>/``:

* ``config.json`` (the TrainConfig and the env keywords), ``tb/`` (TensorBoard: SB3's losses, rollout
  episode stats, ``reward_terms/*`` means, ``errors/*``, ``time/steps_per_s``, ``eval/*``)
* ``best.zip`` (best evaluation so far), ``checkpoints/step_<n>.zip`` (periodic), ``final.zip`` (end),
  ``interrupted.zip`` (Ctrl-C); each loads with ``agents.load(path)`` and resumes with ``--resume``
  (``--resume RUN_DIR`` takes the run's last checkpoint: a run killed outright, SIGKILL included, resumes
  from it and ends at the step count the uninterrupted run ends at; files are written atomically)
* ``evaluations.json`` (eval history, with the fixed baseline's figures), ``curve.json`` (training curve),
  ``summary.json`` (steps, wall time, final evaluation) and ``curve.png``.

Evaluation runs ``eval_episodes`` fixed-seed episodes (seeds 10000, 10001, ...) of the *evaluation* config
(the scenario's own horizon, even when ``--max-cycles`` shortens training episodes), deterministic actions,
and the same episodes under ``eval_baseline`` (a baseline name, "zero", "random" or "none").

Residual RL (``--residual asmc``): the policy's action, times ``residual_scale``, is added to the base
controller's action, and the policy also observes the base action. The last policy layer is scaled down
and the action noise starts small, so training starts from (almost exactly) the base controller.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from auv_formation_env.errors import (
    ArgumentParser,
    UserError,
    as_user_error,
    check_choice,
    check_readable_file,
    check_writable_dir,
    run_cli,
)

from .common import (
    check_int,
    check_positive,
    machine_description,
    parse_net_arch,
    scenario_env_kwargs,
    training_scenarios,
)

__all__ = ["TrainConfig", "TrainResult", "check_args", "main", "parse_args", "scenario_env_kwargs", "train"]

# TrainConfig fields that must be >= 1 / >= 0 (integers)
_POSITIVE = ("copies", "total_steps", "eval_episodes", "threads", "n_steps", "batch_size", "n_epochs",
             "buffer_size", "gradient_steps")
_NON_NEGATIVE = ("eval_freq", "checkpoint_freq", "critic_warmup", "learning_starts", "verbose")
_SPECIAL_BASELINES = ("zero", "random", "none")  # eval_baseline values that are not controllers


@dataclass
class TrainConfig:
    """Options of one training run (CLI flags are the field names with dashes: ``--total-steps``)."""

    algo: str = "ppo"  # "ppo", "sac" or "td3"
    scenario: str = "default"  # env preset (default, paper_circle, ...) or leaderboard scenario (lossy_acoustics, ...)
    n_agents: int | None = None  # AUVs per fleet; None: the scenario's (3 for the env presets)
    copies: int = 16  # fleet copies simulated together; SB3 sees copies * n_agents sub-envs
    seed: int = 0  # seeds the env copies and the algorithm
    total_steps: int = 300_000  # agent-env transitions (SB3 timesteps, over all sub-envs)
    net_arch: str = "64,64"  # hidden layer sizes of policy and value/critic nets, comma-separated
    residual: str | None = None  # base controller name for residual RL ("asmc", "smc", ...), or None
    residual_scale: float = 0.3  # applied = clip(base + residual_scale * policy_action, -1, 1)
    base_preset: str = "tuned"  # gain preset of the residual base controller
    mixture: str | None = None  # domain randomisation (agents.mixture.RANDOMIZATIONS: generalist, ...), or None
    n_groups: int | None = None  # --mixture: fleets simulated together (None: two per fleet size); --copies unused
    features: str = "none"  # extra policy inputs (agents.features.FEATURE_SETS: none, fine)
    max_cycles: int | None = None  # training episode horizon (steps); None: the scenario's
    eval_freq: int = 50_000  # agent-env transitions between evaluations (0: no periodic evaluation)
    eval_episodes: int = 10  # fixed-seed evaluation episodes
    eval_baseline: str = "asmc"  # baseline evaluated on the same seeds: a controller, "zero", "random", "none"
    checkpoint_freq: int = 100_000  # agent-env transitions between checkpoints (0: none)
    out: str = "runs"  # output directory (a run folder is created inside)
    run_name: str | None = None  # run folder name; None: <scenario>_<algo>[_res-<base>]_s<seed>_<time>
    resume: str | None = None  # a .zip, or a run folder (its last checkpoint), to continue from up to total_steps
    learning_rate: float = 3e-4
    gamma: float = 0.99
    n_steps: int = 128  # PPO: rollout steps per sub-env
    batch_size: int = 1024  # PPO minibatch / SAC, TD3 batch
    n_epochs: int = 5  # PPO epochs per rollout
    ent_coef: float = 0.0  # PPO entropy bonus
    log_std_init: float = -0.5  # PPO/SAC initial log std of the Gaussian policy (plain RL)
    residual_log_std_init: float = -1.5  # the same for residual RL: small exploration around the base
    critic_warmup: int = 0  # PPO: agent-env transitions at the start during which only the value net learns
    buffer_size: int = 300_000  # SAC / TD3 replay buffer
    learning_starts: int = 10_000  # SAC / TD3
    gradient_steps: int = 4  # SAC / TD3 gradient steps per vector step
    threads: int = 1  # torch CPU threads
    progress_bar: bool = True
    verbose: int = 0

    def __post_init__(self) -> None:
        """Cheap checks of every field (``UserError``, a ``ValueError``, naming the flag)."""
        from .sb3_policy import ALGOS

        self.algo = check_choice("--algo", str(self.algo).lower(), ALGOS)
        check_choice("--scenario", self.scenario, training_scenarios())
        if self.residual in ("", "none", "None"):
            self.residual = None
        if self.mixture in ("", "none", "None"):
            self.mixture = None
        if self.mixture is not None:
            from .mixture import RANDOMIZATIONS

            check_choice("--mixture", self.mixture, list(RANDOMIZATIONS))
            if self.n_groups is not None:
                check_int("n_groups", self.n_groups, 1)
        from .features import FEATURE_SETS

        check_choice("--features", self.features, list(FEATURE_SETS))
        for name in _POSITIVE + (("n_agents",) if self.n_agents is not None else ()):
            check_int(name, getattr(self, name), 1)
        for name in _NON_NEGATIVE:
            check_int(name, getattr(self, name), 0)
        if self.max_cycles is not None:
            check_int("max_cycles", self.max_cycles, 1)
        for name, high in (("learning_rate", None), ("gamma", 1.0), ("residual_scale", None)):
            check_positive(name, getattr(self, name), high)
        self.arch()  # validates net_arch

    def arch(self) -> list[int]:
        return parse_net_arch(self.net_arch)

    def env_kwargs(self, training: bool) -> dict[str, Any]:
        """``parallel_env`` keywords of the training (``training=True``) or the evaluation env (with
        ``--mixture``: the evaluation env, in the randomisation's action mode)."""
        kw, horizon = scenario_env_kwargs(self.scenario)
        if self.mixture is not None:
            from .mixture import RANDOMIZATIONS

            kw["action_mode"] = RANDOMIZATIONS[self.mixture].action_mode
        if self.n_agents is not None:
            kw["n_agents"] = int(self.n_agents)
        if training and self.max_cycles:
            kw["max_cycles"] = int(self.max_cycles)
        elif horizon is not None:
            kw["max_cycles"] = horizon
        return kw

    def default_run_name(self) -> str:
        res = f"_res-{self.residual}" if self.residual else ""
        where = f"mix-{self.mixture}" if self.mixture else self.scenario
        return f"{where}_{self.algo}{res}_s{self.seed}_{time.strftime('%Y%m%d-%H%M%S')}"


@dataclass
class TrainResult:
    run_dir: Path
    final_path: Path | None
    best_path: Path | None
    steps: int
    wall_s: float
    interrupted: bool
    evaluations: list[dict[str, Any]]


# ------------------------------------------------------------------------------------------ CLI


def _str_or_none(value: str) -> str | None:
    return None if value.lower() in ("", "none", "null") else value


def _int_or_none(value: str) -> int | None:
    return None if value.lower() in ("", "none", "null") else int(value)


def _bool(value: str) -> bool:
    if value.lower() in ("1", "true", "yes", "on"):
        return True
    if value.lower() in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected a boolean, got {value!r}")


_OPTIONAL_INTS = ("n_agents", "max_cycles")  # None-default fields that take an integer


BACKENDS = ("sb3", "rllib")  # --backend: this module's SB3 trainer, or agents.rllib (RLlib PPO on Ray)


def build_parser() -> ArgumentParser:
    """The ``auv-formation train`` parser: one flag per :class:`TrainConfig` field, and ``--backend``."""
    parser = ArgumentParser(
        prog="auv-formation train", description="Train an SB3 agent on auv_formation_v0 (parameter sharing)."
    )
    parser.add_argument("--backend", default="sb3", help="sb3 (default): this trainer; rllib: shared-policy PPO on "
                        "RLlib / Ray (agents.rllib; its flags: auv-formation train --backend rllib --help)")
    defaults = TrainConfig()
    comments = _field_comments()
    for f in dataclasses.fields(TrainConfig):
        default = getattr(defaults, f.name)
        kind = {int: int, float: float, bool: _bool, str: str}.get(type(default))
        if default is None:
            kind = _int_or_none if f.name in _OPTIONAL_INTS else _str_or_none
        flag = "--" + f.name.replace("_", "-")
        text = f"{comments.get(f.name, '')} (default {default})".replace("%", "%%")
        parser.add_argument(flag, type=kind, default=default, help=text)
    return parser


def parse_args(argv: list[str] | None = None) -> TrainConfig:
    """Parse command-line flags into a :class:`TrainConfig` (``UserError`` for a bad flag or value)."""
    ns = vars(build_parser().parse_args(argv))
    ns.pop("backend")
    return TrainConfig(**ns)


def backend_of(argv: list[str]) -> str:
    """The ``--backend`` of ``argv`` (default ``sb3``; ``UserError`` naming the allowed ones otherwise)."""
    value = "sb3"
    for i, arg in enumerate(argv):
        if arg == "--backend":
            if i + 1 >= len(argv):
                raise UserError(f"--backend needs a value: one of {', '.join(BACKENDS)}")
            value = argv[i + 1]
        elif arg.startswith("--backend="):
            value = arg.split("=", 1)[1]
    return check_choice("--backend", value, BACKENDS)


def check_args(cfg: TrainConfig) -> None:
    """What a run needs before any work starts (``UserError`` otherwise): the env keywords validate, the
    residual base and evaluation baseline exist, ``--resume`` is a file or a run folder with a checkpoint
    and ``--out`` can be written."""
    from auv_formation_env.config import make_config

    for training in (True, False):
        with as_user_error(f"--scenario {cfg.scenario}"):
            make_config(**cfg.env_kwargs(training=training))
    controllers = _controller_names()
    if cfg.residual is not None:
        check_choice("--residual", cfg.residual, controllers)
        check_choice("--base-preset", cfg.base_preset, _presets(cfg.residual))
    if cfg.eval_baseline:
        check_choice("--eval-baseline", cfg.eval_baseline, [*controllers, *_SPECIAL_BASELINES])
    if cfg.resume:
        resume_file(cfg.resume)
    check_writable_dir("--out", cfg.out)


_CHECKPOINT = re.compile(r"step_(\d+)\.zip")


def latest_checkpoint(run_dir: str | Path) -> Path | None:
    """The run's periodic checkpoint with the most steps (``checkpoints/step_<n>.zip``), or None."""
    found = [(int(m.group(1)), p) for p in Path(run_dir, "checkpoints").glob("step_*.zip")
             if (m := _CHECKPOINT.fullmatch(p.name))]
    return max(found)[1] if found else None


def resume_file(value: str | Path) -> Path:
    """The checkpoint ``--resume`` names: the file itself, or a run folder's :func:`latest_checkpoint`."""
    path = Path(value)
    if path.is_dir():
        last = latest_checkpoint(path)
        if last is None:
            raise UserError(f"--resume {str(path)!r} is a folder without checkpoints/step_<n>.zip; give a run folder "
                            "that has checkpoints (--checkpoint-freq) or the path of a .zip")
        return last
    return check_readable_file("--resume", path)


def _controller_names() -> list[str]:
    try:
        from auv_formation_env.baselines import REGISTRY
    except ImportError:  # pragma: no cover - baselines ship with the package
        return []
    return list(REGISTRY)


def _presets(controller: str) -> list[str]:
    from auv_formation_env.baselines import REGISTRY

    return list(REGISTRY[controller].PRESETS)


def _field_comments() -> dict[str, str]:
    """The inline ``# comments`` of TrainConfig's fields, for ``--help``."""
    import inspect

    out = {}
    try:
        for line in inspect.getsource(TrainConfig).splitlines():
            line = line.strip()
            if ":" in line and "#" in line and not line.startswith(("#", '"')):
                out[line.split(":")[0].strip()] = line.split("#", 1)[1].strip()
    except (OSError, TypeError):  # pragma: no cover - source unavailable
        pass
    return out


# ------------------------------------------------------------------------------------------ model


def _build_model(cfg: TrainConfig, env: Any, tb_dir: Path):
    import torch

    from .sb3_policy import algo_class

    cls = algo_class(cfg.algo)
    arch = cfg.arch()
    log_std = cfg.residual_log_std_init if cfg.residual else cfg.log_std_init
    common = {"learning_rate": cfg.learning_rate, "gamma": cfg.gamma, "seed": cfg.seed, "device": "cpu",
              "tensorboard_log": str(tb_dir), "verbose": cfg.verbose}
    if cfg.algo == "ppo":
        model = cls("MlpPolicy", env, n_steps=cfg.n_steps, batch_size=cfg.batch_size, n_epochs=cfg.n_epochs,
                    ent_coef=cfg.ent_coef, gae_lambda=0.95, clip_range=0.2, max_grad_norm=0.5,
                    policy_kwargs={"net_arch": {"pi": arch, "vf": arch}, "log_std_init": log_std,
                                   "activation_fn": torch.nn.Tanh}, **common)
    elif cfg.algo == "sac":
        model = cls("MlpPolicy", env, buffer_size=cfg.buffer_size, learning_starts=cfg.learning_starts,
                    batch_size=min(cfg.batch_size, 512), train_freq=1, gradient_steps=cfg.gradient_steps,
                    policy_kwargs={"net_arch": arch, "log_std_init": log_std}, **common)
    else:
        from stable_baselines3.common.noise import NormalActionNoise

        a = env.action_space.shape[0]
        sigma = 0.05 if cfg.residual else 0.2
        model = cls("MlpPolicy", env, buffer_size=cfg.buffer_size, learning_starts=cfg.learning_starts,
                    batch_size=min(cfg.batch_size, 512), train_freq=1, gradient_steps=cfg.gradient_steps,
                    action_noise=NormalActionNoise(np.zeros(a), sigma * np.ones(a)),
                    policy_kwargs={"net_arch": arch}, **common)
    if cfg.residual:
        _shrink_last_layer(model, cfg.algo)
    return model


def _shrink_last_layer(model: Any, algo: str, factor: float = 0.01) -> None:
    """Scale the action output layer down (bias 0), so the initial residual is ~0: start as the base."""
    import torch

    with torch.no_grad():
        if algo == "ppo":
            layers = [model.policy.action_net]
        elif algo == "sac":
            layers = [model.actor.mu, model.actor.log_std]
        else:
            layers = [m for m in model.actor.mu if isinstance(m, torch.nn.Linear)][-1:]
            layers += [m for m in model.actor_target.mu if isinstance(m, torch.nn.Linear)][-1:]
        for layer in layers:
            layer.weight.mul_(factor)
            layer.bias.zero_()
        if algo == "sac":
            model.actor.log_std.bias.fill_(-3.0)


# ------------------------------------------------------------------------------------------ run


def train(cfg: TrainConfig) -> TrainResult:
    """Run one training job (see the module docstring for what it writes)."""
    import torch
    from stable_baselines3.common.vec_env import VecMonitor

    from auv_formation_env.config import make_config

    from .callbacks import Evaluator, TrainingStats, training_callbacks
    from .sb3_policy import load_model, read_meta, save_model

    torch.set_num_threads(cfg.threads)
    if cfg.resume:
        cfg = dataclasses.replace(cfg, resume=str(resume_file(cfg.resume)))
        old = read_meta(cfg.resume)
        if old["algo"] != cfg.algo:
            raise ValueError(f"--resume {cfg.resume} is a {old['algo'].upper()} model, but --algo is {cfg.algo}")
        res = old.get("residual")
        if (res["base"] if res else None) != cfg.residual:
            raise ValueError(f"--resume {cfg.resume} was trained with residual={res and res['base']!r}; "
                             f"pass --residual {res and res['base']}")
    train_config = make_config(**cfg.env_kwargs(training=True))
    eval_config = make_config(**cfg.env_kwargs(training=False))
    run_dir = Path(cfg.out) / (cfg.run_name or cfg.default_run_name())
    run_dir.mkdir(parents=True, exist_ok=True)
    tb_dir = run_dir / "tb"
    meta = {
        "algo": cfg.algo,
        "env": cfg.env_kwargs(training=False),
        "train_env": cfg.env_kwargs(training=True),
        "residual": {"base": cfg.residual, "scale": cfg.residual_scale, "preset": cfg.base_preset}
        if cfg.residual else None,
        "net_arch": cfg.arch(),
        "train_config": dataclasses.asdict(cfg),
        "features": cfg.features,
    }
    adapter = _training_adapter(cfg, train_config)
    if cfg.mixture is not None:
        meta["mixture"] = {"name": cfg.mixture, **adapter.randomization.as_dict()}
        del meta["train_env"]  # every episode draws its own (see "mixture")
    (run_dir / "config.json").write_text(json.dumps(meta, indent=1))
    _start_numba_pool()
    torch.set_num_threads(cfg.threads)  # numba's OpenMP pool, started above, resets torch's thread count
    env = VecMonitor(adapter)
    if cfg.resume:
        model, _ = load_model(cfg.resume, env=env, tensorboard_log=str(tb_dir))
        env.seed(cfg.seed + model.num_timesteps)  # fresh episodes, not a replay of the first run's
        remaining = max(cfg.total_steps - model.num_timesteps, 0)
    else:
        model = _build_model(cfg, env, tb_dir)
        remaining = cfg.total_steps
    meta["obs_dim"] = int(env.observation_space.shape[0])
    meta["action_dim"] = int(env.action_space.shape[0])
    stats, evaluator = TrainingStats(), Evaluator(cfg, run_dir, meta, eval_config)
    callbacks = training_callbacks(cfg, run_dir, stats, evaluator)
    t0 = time.perf_counter()
    interrupted = False
    final_path = None
    try:
        model.learn(total_timesteps=remaining, callback=callbacks, reset_num_timesteps=not cfg.resume,
                    tb_log_name="sb3", progress_bar=False)
    except KeyboardInterrupt:
        interrupted = True
        path = save_model(model, run_dir / "interrupted.zip", {**meta, "steps": int(model.num_timesteps)})
        print(f"\n[train] interrupted at {model.num_timesteps} steps: model saved to {path}", file=sys.stderr)
    wall = time.perf_counter() - t0
    if not interrupted:
        final_path = save_model(model, run_dir / "final.zip", {**meta, "steps": int(model.num_timesteps)})
        if cfg.eval_freq > 0 and (not evaluator.history or evaluator.history[-1]["timesteps"] != model.num_timesteps):
            evaluator.evaluate()
    env.close()
    curve = getattr(stats, "curve", [])
    (run_dir / "curve.json").write_text(json.dumps(curve, indent=1))
    summary = {
        "run": run_dir.name,
        "steps": int(model.num_timesteps),
        "wall_s": round(wall, 1),
        "steps_per_s": round((remaining if not interrupted else model.num_timesteps) / max(wall, 1e-9), 1),
        "interrupted": interrupted,
        "machine": machine_description(cfg.threads),
        "final_eval": evaluator.history[-1] if evaluator.history else None,
        "baseline_eval": evaluator.baseline,
        "best_eval_mean_return": None if not evaluator.history else float(evaluator.best),
    }
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    try:
        plot_curve(run_dir, curve, evaluator.history, evaluator.baseline, cfg.eval_baseline)
    except Exception as exc:  # plotting is a nicety; never lose a trained model over it
        print(f"[train] could not plot the training curve: {exc}", file=sys.stderr)
    return TrainResult(run_dir, final_path, evaluator.best_path, int(model.num_timesteps), wall, interrupted,
                       evaluator.history)


def _training_adapter(cfg: TrainConfig, train_config: Any) -> Any:
    """The SB3 VecEnv of the training: one config's copies, or the domain-randomised mixture."""
    if cfg.mixture is not None:
        from .mixture import MixtureVecEnv

        return MixtureVecEnv(cfg.mixture, n_groups=cfg.n_groups, base=cfg.residual, residual_scale=cfg.residual_scale,
                             base_preset=cfg.base_preset, features=cfg.features, seed=cfg.seed)
    from .vec_env import AUVFormationSB3VecEnv

    return AUVFormationSB3VecEnv(cfg.copies, config=train_config, base=cfg.residual,
                                 residual_scale=cfg.residual_scale, base_preset=cfg.base_preset,
                                 features=cfg.features)


def _start_numba_pool() -> None:
    """Start numba's thread pool now (its first parallel kernel would, and reset torch's thread count then)."""
    import numba

    numba.get_num_threads()


def plot_curve(run_dir: Path, curve: list[dict], history: list[dict], baseline: dict | None, name: str) -> Path:
    """curve.png: training reward per step (left) and evaluation returns vs the baseline (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import EngFormatter

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2), dpi=90)
    if curve:
        axes[0].plot([c["timesteps"] for c in curve], [c["reward_per_step"] for c in curve])
    axes[0].set(xlabel="agent-env steps", ylabel="mean reward per agent-step", title="training")
    if history:
        x = [h["timesteps"] for h in history]
        axes[1].plot(x, [h["mean_return"] for h in history], "o-", label="policy")
        if baseline is not None:
            axes[1].axhline(baseline["mean_return"], color="k", ls="--", label=name)
        axes[1].legend()
    axes[1].set(xlabel="agent-env steps", ylabel="eval episode return", title="evaluation (fixed seeds)")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))  # 1M, 2M: readable, no offset text
    fig.tight_layout()
    path = run_dir / "curve.png"
    fig.savefig(path)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``auv-formation train``: returns 0, 130 when interrupted (model saved), or 2 with one
    line on stderr for a mistake in the flags."""
    return run_cli("auv-formation train", _main, argv)


def _main(argv: list[str]) -> int:
    if backend_of(argv) == "rllib":  # agents.rllib takes the common flags and --backend rllib itself
        from .rllib import _main as rllib_main

        return rllib_main(argv)
    cfg = parse_args(argv)
    check_args(cfg)
    result = train(cfg)
    last = result.evaluations[-1] if result.evaluations else None
    print(f"[train] {result.steps} steps in {result.wall_s:.0f} s -> {result.run_dir}")
    if last is not None:
        base = f", {last['baseline']} {last['baseline_mean_return']:.1f}" if "baseline" in last else ""
        print(f"[train] eval mean return {last['mean_return']:.1f}{base}")
    return 130 if result.interrupted else 0


if __name__ == "__main__":
    sys.exit(main())
