"""SB3 PPO training throughput through agents.vec_env, where the time goes, and mpe2 + SuperSuit in the same run.

    auv-formation benchmark --train [--copies C] [--steps S] [--repeats R] [--quick] [--seed K] [--out PATH]

Both sides train the same PPO, with the settings ``auv-formation train --algo ppo`` recommends (the
``agents.train.TrainConfig`` defaults: n_steps, batch size, epochs, learning rate, MLP, log-std, Tanh;
torch on 1 CPU thread), on the same number of parallel agent-envs:

* ours: ``agents.vec_env.AUVFormationSB3VecEnv`` over one ``AUVFormationVectorEnv`` of ``C`` fleet
  copies x 3 AUVs (``3 C`` parameter-sharing sub-envs, episodes of 500 steps);
* peer: mpe2 ``simple_spread_v4`` (mpe2 >= 1.2) or ``simple_spread_v3`` (mpe2 1.1), N = 3, continuous
  actions, through SuperSuit's ``pettingzoo_env_to_vec_env_v1`` + ``concat_vec_envs_v1(C, num_cpus=0)``
  (SuperSuit's ConcatVecEnv has no ``seed()``, so it is seeded through ``reset(seed=...)``). When mpe2 or
  SuperSuit is missing, or fails, its row says ``missing: <reason>`` and a line goes to stderr.

Timesteps/s = SB3 timesteps (agent-env transitions) / wall time of ``model.learn``. The wall time is split
by timing ``env.step`` (env: our adapter or SuperSuit, VecMonitor included), ``collect_rollouts`` minus
env (policy forward: action sampling, value estimates, rollout buffer) and ``train`` (gradient: the PPO
epochs); "other" is the rest of ``learn`` (setup, first reset, logging). Medians over ``R`` runs, the
sides interleaved run by run, after one short untimed warm-up run; default ``S`` is 8 rollouts.
The floor (:func:`torch_floor`): the same networks, batches and epochs in plain torch, with none of SB3's
own work, per timestep; with the env's time it bounds what any PPO with these settings reaches here on
torch's one thread (issue 9's 50k aim is above that bound on the 2-core machine).
``--quick`` uses 2 copies and a 2-rollout run with small rollouts (n_steps 32, batch 64, 1 epoch) to
check that everything runs.
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

from auv_formation_env.scripts import _bench  # noqa: E402
from auv_formation_env.scripts._bench import Peer, PeerMissing  # noqa: E402

DEFAULT_OUT = Path("outputs/benchmark/benchmark_train.json")
OURS_CASE = "auv_formation_v0 PPO (agents.vec_env)"
PEER_CASE = "mpe2 simple_spread PPO (SuperSuit)"
OURS_EPISODE_STEPS = 500
PEER_EPISODE_STEPS = 25  # simple_spread's own default horizon
TARGET_TIMESTEPS_PER_S = 50_000.0  # issue 9, with the recommended settings
DEFAULT_ROLLOUTS = 8
QUICK_PPO = {"n_steps": 32, "batch_size": 64, "n_epochs": 1}
PHASES = ("env_s", "policy_s", "train_s", "other_s")
PHASE_NAMES = {"env_s": "env", "policy_s": "policy forward", "train_s": "gradient", "other_s": "other"}


@dataclass(frozen=True)
class PPOSettings:
    """The PPO hyper-parameters both sides train with."""

    n_steps: int
    batch_size: int
    n_epochs: int
    learning_rate: float
    gamma: float
    ent_coef: float
    log_std_init: float
    net_arch: tuple[int, ...]
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    max_grad_norm: float = 0.5


def recommended_settings() -> PPOSettings:
    """The defaults of ``auv-formation train --algo ppo`` (plain RL), read from ``agents.train.TrainConfig``."""
    from auv_formation_env.agents.train import TrainConfig

    cfg = {f.name: f.default for f in fields(TrainConfig)}  # the defaults, without TrainConfig's validation
    return PPOSettings(n_steps=cfg["n_steps"], batch_size=cfg["batch_size"], n_epochs=cfg["n_epochs"],
                       learning_rate=cfg["learning_rate"], gamma=cfg["gamma"], ent_coef=cfg["ent_coef"],
                       log_std_init=cfg["log_std_init"],
                       net_arch=tuple(int(x) for x in str(cfg["net_arch"]).split(",")))


@dataclass(frozen=True)
class TrainPlan:
    copies: int
    steps: int
    repeats: int
    seed: int
    quick: bool
    ppo: PPOSettings


def make_plan(copies: int | None, steps: int | None, repeats: int | None, seed: int, quick: bool) -> TrainPlan:
    settings = recommended_settings()
    if quick:
        settings = replace(settings, **QUICK_PPO)
    n_copies = copies if copies is not None else (2 if quick else 16)
    rollouts = 2 if quick else DEFAULT_ROLLOUTS
    return TrainPlan(copies=n_copies, steps=steps if steps is not None else rollouts * settings.n_steps * 3 * n_copies,
                     repeats=repeats if repeats is not None else (1 if quick else 3), seed=seed, quick=quick,
                     ppo=settings)


# ------------------------------------------------------------------------------------------ the two sides


def make_ours(copies: int, seed: int) -> Any:
    from auv_formation_env.agents.vec_env import AUVFormationSB3VecEnv

    env = AUVFormationSB3VecEnv(copies, max_cycles=OURS_EPISODE_STEPS)
    env.seed(seed)
    return env


def load_supersuit_spread() -> Peer:
    """mpe2's simple_spread and SuperSuit together, or :class:`PeerMissing` naming the one that is not there."""
    mpe2, supersuit = _bench.load_mpe2_spread(), _bench.load_supersuit()
    return Peer("mpe2 + SuperSuit", f"{mpe2.label} + {supersuit.label}", (mpe2.module, supersuit.module))


def make_supersuit(peer: Peer, copies: int, seed: int) -> Any:
    spread, ss = peer.module
    env = spread.parallel_env(N=3, continuous_actions=True, max_cycles=PEER_EPISODE_STEPS)
    env = ss.pettingzoo_env_to_vec_env_v1(env)
    venv = ss.concat_vec_envs_v1(env, copies, num_cpus=0, base_class="stable_baselines3")
    venv.venv.reset(seed=seed)  # ConcatVecEnv has no seed(); its SB3 wrapper's reset(seed) would call it
    return venv


# ------------------------------------------------------------------------------------------ timing


def _accumulate(fn: Callable[..., Any], totals: dict[str, float], key: str) -> Callable[..., Any]:
    """``fn`` that adds its wall time to ``totals[key]``."""

    def timed(*args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            totals[key] += time.perf_counter() - t0

    return timed


def time_ppo(make_env: Callable[[int, int], Any], plan: TrainPlan, seed: int) -> dict[str, Any]:
    """One PPO training of ``plan.steps`` timesteps: timesteps/s and the env / policy / gradient split."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecMonitor

    torch.set_num_threads(1)
    set_random_seed(seed)
    env = VecMonitor(make_env(plan.copies, seed))
    p = plan.ppo
    model = PPO("MlpPolicy", env, n_steps=p.n_steps, batch_size=p.batch_size, n_epochs=p.n_epochs,
                learning_rate=p.learning_rate, gamma=p.gamma, gae_lambda=p.gae_lambda, ent_coef=p.ent_coef,
                clip_range=p.clip_range, max_grad_norm=p.max_grad_norm, device="cpu", verbose=0,
                policy_kwargs={"net_arch": {"pi": list(p.net_arch), "vf": list(p.net_arch)},
                               "log_std_init": p.log_std_init, "activation_fn": torch.nn.Tanh})
    totals = {"env": 0.0, "rollout": 0.0, "train": 0.0}
    model.env.step = _accumulate(model.env.step, totals, "env")
    model.collect_rollouts = _accumulate(model.collect_rollouts, totals, "rollout")
    model.train = _accumulate(model.train, totals, "train")
    t0 = time.perf_counter()
    model.learn(total_timesteps=plan.steps)
    wall = time.perf_counter() - t0
    env.close()
    steps = int(model.num_timesteps)
    return {"timesteps": steps, "agent_envs": int(env.num_envs), "wall_s": wall, "timesteps_per_s": steps / wall,
            "env_s": totals["env"], "policy_s": totals["rollout"] - totals["env"], "train_s": totals["train"],
            "other_s": wall - totals["rollout"] - totals["train"], "env_timesteps_per_s": steps / totals["env"],
            "threads": _bench.thread_counts()}


def torch_floor(plan: TrainPlan, obs_dim: int, action_dim: int, repeats: int = 7) -> dict[str, float]:
    """What torch alone takes for our PPO, per timestep: the same networks (``MlpPolicy``'s separate actor and
    critic MLPs of ``net_arch`` with Tanh, a state-independent log-std), batches and epochs, in plain torch
    with none of SB3's own work (its rollout buffer, distributions, callbacks, logging).

    * forward: for each rollout step, the actions (sampled), their log-probabilities and the values of one
      batch of ``3 C`` observations, without gradients;
    * gradient: the ``n_epochs`` passes over one rollout in minibatches of ``batch_size``: the clipped
      surrogate, value and entropy losses, backward, gradient-norm clipping and an Adam step.

    Random data of the right shapes (the cost does not depend on the values). Median over ``repeats``, after
    one untimed pass, the two interleaved (``_bench.time_loops``)."""
    import torch

    torch.set_num_threads(1)
    torch.manual_seed(plan.seed)
    p, n_envs = plan.ppo, 3 * plan.copies

    def mlp(out: int) -> torch.nn.Sequential:
        sizes, layers = (obs_dim, *p.net_arch), []
        for a, b in zip(sizes[:-1], sizes[1:], strict=True):
            layers += [torch.nn.Linear(a, b), torch.nn.Tanh()]
        return torch.nn.Sequential(*layers, torch.nn.Linear(sizes[-1], out))

    actor, critic = mlp(action_dim), mlp(1)
    log_std = torch.nn.Parameter(torch.full((action_dim,), p.log_std_init))
    params = [*actor.parameters(), *critic.parameters(), log_std]
    optimizer = torch.optim.Adam(params, lr=p.learning_rate, eps=1e-5)  # SB3's PPO optimiser
    n = p.n_steps * n_envs
    obs, actions = torch.randn(n, obs_dim), torch.randn(n, action_dim)
    adv, ret, old_logp = torch.randn(n), torch.randn(n), torch.randn(n)

    def forward() -> None:
        with torch.no_grad():
            for k in range(p.n_steps):
                batch = obs[k * n_envs:(k + 1) * n_envs]
                dist = torch.distributions.Normal(actor(batch), log_std.exp())
                dist.log_prob(dist.sample()).sum(-1)
                critic(batch)

    def gradient() -> None:
        for _ in range(p.n_epochs):
            for idx in torch.randperm(n).split(p.batch_size):
                batch, a = obs[idx], adv[idx]
                dist = torch.distributions.Normal(actor(batch), log_std.exp())
                ratio = torch.exp(dist.log_prob(actions[idx]).sum(-1) - old_logp[idx])
                surrogate = torch.min(a * ratio, a * ratio.clamp(1 - p.clip_range, 1 + p.clip_range))
                value_loss = (ret[idx] - critic(batch).flatten()).pow(2).mean()
                loss = -surrogate.mean() + 0.5 * value_loss - p.ent_coef * dist.entropy().sum(-1).mean()
                optimizer.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(params, p.max_grad_norm)
                optimizer.step()

    def passes(fn: Callable[[], None]) -> Callable[[int], None]:
        def run(k: int) -> None:  # k passes of fn: a loop for _bench.time_loops
            for _ in range(k):
                fn()

        return run

    timings = _bench.time_loops([passes(forward), passes(gradient)], 1, repeats)
    return {f"{name}_us_per_timestep": 1e6 * statistics.median(t.seconds_per_step) / n
            for name, t in zip(("forward", "gradient"), timings, strict=True)}


def warm_up(plan: TrainPlan) -> None:
    """A short untimed PPO run on ours, so that the process's one-off costs (first torch and SB3 calls, about
    0.4 s here) are not charged to whichever side is timed first."""
    quick = replace(plan, copies=2, steps=2 * QUICK_PPO["n_steps"] * 3 * 2, ppo=replace(plan.ppo, **QUICK_PPO))
    time_ppo(make_ours, quick, plan.seed)


def summarise(case: str, impl: str, runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Median of every measured field over the runs of one side (and every run's timesteps/s)."""
    row: dict[str, Any] = {"case": case, "impl": impl, "timesteps": runs[0]["timesteps"],
                           "agent_envs": runs[0]["agent_envs"]}
    for key in ("wall_s", "timesteps_per_s", "env_timesteps_per_s", *PHASES):
        row[key] = statistics.median(r[key] for r in runs)
    row["repeats_timesteps_per_s"] = [r["timesteps_per_s"] for r in runs]
    row["threads"] = runs[-1]["threads"]  # read after the run (numba's OpenMP pool can change torch's count)
    return row


def run_train_benchmark(plan: TrainPlan) -> dict[str, Any]:
    load_start = _bench.machine_load()
    warnings.filterwarnings("ignore", message="The `render_mode` attribute is not defined")  # SuperSuit's
    peer = _bench.load_peer(load_supersuit_spread)
    sides: dict[str, tuple[str, Callable[[int, int], Any]]] = {OURS_CASE: ("auv_formation_v0", make_ours)}
    missing: dict[str, str] = {}
    if isinstance(peer, PeerMissing):
        missing[PEER_CASE] = peer.reason
    else:
        sides[PEER_CASE] = (peer.label, lambda copies, seed: make_supersuit(peer, copies, seed))
    warm_up(plan)
    runs: dict[str, list[dict[str, Any]]] = {case: [] for case in sides}
    for r in range(plan.repeats):  # interleaved, so load changes on a shared machine hit both sides
        for case, (impl, make) in sides.items():
            if case in missing:
                continue
            try:
                runs[case].append(time_ppo(make, plan, plan.seed + r))
            except Exception as exc:
                if case == OURS_CASE:
                    raise
                missing[case] = f"{impl} failed ({type(exc).__name__}: {exc})"
    rows = [summarise(case, sides[case][0], v) for case, v in runs.items() if case not in missing]
    rows += [_bench.missing_row(case, reason) for case, reason in missing.items()]
    probe = make_ours(1, plan.seed)
    floor = torch_floor(plan, probe.observation_space.shape[0], probe.action_space.shape[0])
    probe.close()
    return {
        "machine": _bench.machine_info("torch", "stable_baselines3", "supersuit", "mpe2", "numpy"),
        "load": {"start": load_start, "end": _bench.machine_load()},
        "plan": asdict(plan),
        "rows": rows,
        "ratios": [_ratio(rows)],
        "target_timesteps_per_s": TARGET_TIMESTEPS_PER_S,
        "torch_floor": floor,
    }


def _ratio(rows: list[dict[str, Any]]) -> dict[str, Any]:
    by_case = {r["case"]: r for r in rows}
    entry: dict[str, Any] = {"comparison": "PPO timesteps/s: ours / mpe2 + SuperSuit"}
    gone = [f"{c}: {by_case[c]['missing']}" for c in (OURS_CASE, PEER_CASE) if "missing" in by_case[c]]
    if gone:
        entry["missing"] = "; ".join(gone)
    else:
        entry["ratio"] = by_case[OURS_CASE]["timesteps_per_s"] / by_case[PEER_CASE]["timesteps_per_s"]
    return entry


# ------------------------------------------------------------------------------------------ report


def _row_line(row: dict[str, Any]) -> list[str]:
    if "missing" in row:
        return [row["case"], "-", "-", *["-"] * len(PHASES), f"**missing: {row['missing']}**"]
    wall = row["wall_s"]
    split = [f"{row[k]:.2f} s ({100 * row[k] / wall:.0f} %)" for k in PHASES]
    impl = f"{row['impl']}; {_bench.format_threads(row['threads'])}"
    return [row["case"], str(row["agent_envs"]), _bench.fmt(row["timesteps_per_s"]), *split, impl]


def markdown_report(result: dict[str, Any]) -> str:
    plan, m = result["plan"], result["machine"]
    ours = next(r for r in result["rows"] if r["case"] == OURS_CASE)
    ratio = result["ratios"][0]
    ratio_text = f"**missing: {ratio['missing']}**" if "missing" in ratio else f"{ratio['ratio']:.2f}x"
    met = "yes" if ours["timesteps_per_s"] >= TARGET_TIMESTEPS_PER_S else "no"
    header = ["case", "agent-envs", "timesteps/s", *(PHASE_NAMES[k] for k in PHASES), "implementation"]
    return "\n".join([
        "## auv-formation benchmark --train" + (" (--quick: tiny sizes, not for quoting)" if plan["quick"] else ""),
        "",
        f"- machine: {m['platform']}, Python {m['python']}, {m['cpus']} CPUs; torch {m['torch']} (1 thread), "
        f"SB3 {m['stable_baselines3']}, SuperSuit {m['supersuit']}, mpe2 {m['mpe2']}",
        f"- PPO: {', '.join(f'{k}={v}' for k, v in plan['ppo'].items())}",
        f"- {plan['steps']:,} timesteps per run, median of {plan['repeats']} runs per side, {plan['copies']} copies",
        f"- machine load at start: {_bench.format_load(result['load']['start'])}",
        f"- machine load at end: {_bench.format_load(result['load']['end'])}",
        "",
        _bench.markdown_table(header, [_row_line(r) for r in result["rows"]], "lrrrrrrl"),
        "",
        f"- ratio ours / mpe2 + SuperSuit (timesteps/s): {ratio_text}",
        f"- ours: {_bench.fmt(ours['timesteps_per_s'])} timesteps/s against the target of "
        f"{_bench.fmt(TARGET_TIMESTEPS_PER_S)} (met: {met}); env alone {_bench.fmt(ours['env_timesteps_per_s'])}"
        " timesteps/s",
        _floor_line(result["torch_floor"], ours),
    ])


def _floor_line(floor: dict[str, float], ours: dict[str, Any]) -> str:
    """The plain-torch floor against SB3's phases, per timestep, and the rates it would allow."""
    per = {k: 1e6 * ours[k] / ours["timesteps"] for k in ("env_s", "policy_s", "train_s")}
    f, g = floor["forward_us_per_timestep"], floor["gradient_us_per_timestep"]
    return (f"- plain torch, the same networks and batches, none of SB3's own work (`torch_floor`): forward {f:.1f} "
            f"and gradient {g:.1f} µs per timestep, against SB3's {per['policy_s']:.1f} and {per['train_s']:.1f}; "
            f"that would allow at most {_bench.fmt(1e6 / (f + g))} timesteps/s with an env that takes no time, "
            f"{_bench.fmt(1e6 / (f + g + per['env_s']))} with ours ({per['env_s']:.1f} µs)")


# ------------------------------------------------------------------------------------------ CLI


def _non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}")
    return value


def build_parser() -> _bench.BenchParser:
    parser = _bench.BenchParser(prog="auv-formation benchmark --train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--copies", type=_bench.positive_int, default=None,
                        help="fleet copies / PettingZoo envs, x 3 agents each (default 16; 2 with --quick)")
    parser.add_argument("--steps", type=_bench.positive_int, default=None,
                        help=f"PPO timesteps per run (default {DEFAULT_ROLLOUTS} rollouts: 8 x n_steps x 3 x copies)")
    parser.add_argument("--repeats", type=_bench.positive_int, default=None,
                        help="runs per side, median reported (default 3; 1 with --quick)")
    parser.add_argument("--quick", action="store_true", help="tiny sizes: check that every row runs")
    parser.add_argument("--seed", type=_non_negative_int, default=0, help="seed of run r is seed + r")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"JSON output (default {DEFAULT_OUT})")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    result = run_train_benchmark(make_plan(args.copies, args.steps, args.repeats, args.seed, args.quick))
    print(markdown_report(result))
    _bench.write_json_atomic(args.out, result)
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
