"""What does the reward reward? Per-term breakdown of the env reward over one episode, and re-scoring.

    auv-formation reward-report --policy smc:tuned --scenario payload_step
    auv-formation reward-report --policy zero --weights tracking=2,effort=0.1
    auv-formation reward-report --policy pd:tuned --reward-fn mymodule:my_reward --out report.json

One episode of ``--policy`` (any leaderboard policy name) on ``--scenario`` (a leaderboard scenario) and
``--seed``. For every reward term (``tracking``, ``heading``, ``formation``, ``effort``, ``rate``,
``collision``; see ``auv_formation_env/core/task.py``) it reports, per agent, the sum and the mean over
the steps of the weighted term ``-w_k c_k`` the env paid, and the episode return. The costs ``c_k`` are
recomputed from the documented infos (``pos_error``, ``heading_error``, ``formation_error``, ``action``,
``collision``) and checked against ``infos["reward_terms"]``; the same trajectory is then re-scored under

* ``--weights name=value,...``: other weights (unnamed terms keep the scenario's weights), and/or
* ``--reward-fn module:function``: a user reward ``fn(terms) -> ndarray (steps, agents)`` taking the dict
  the env's ``reward_fn`` takes (``cost_<term>`` and the raw ``pos_error``, ``heading_error``,
  ``formation_error``, ``min_distance``, ``action``, ``prev_action``), here batched over the steps.

The reward never changes the trajectory (policies do not observe it), so re-scoring one recorded
episode is exact. Prints a table and writes JSON (``--out``, default
``outputs/reward_report/<policy>_<scenario>_<seed>.json``). A mistake in the flags (an unknown policy,
scenario or term, an output path that cannot be written) ends with one line on stderr and exit status 2.
"""

from __future__ import annotations

import importlib
import json
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from auv_formation_env.config import REWARD_TERMS, EnvConfig  # noqa: E402
from auv_formation_env.core.task import reward_costs  # noqa: E402
from auv_formation_env.errors import (  # noqa: E402
    ArgumentParser,
    UserError,
    as_user_error,
    check_choice,
    check_writable_dir,
    did_you_mean,
    run_cli,
)
from auv_formation_env.leaderboard.episode import run_episode
from auv_formation_env.leaderboard.registry import available_policies, check_policy  # noqa: E402
from auv_formation_env.leaderboard.scenarios import LEADERBOARD_SCENARIOS, get_scenario  # noqa: E402
from auv_formation_env.leaderboard.store import safe_name  # noqa: E402

PROG = "auv-formation reward-report"

__all__ = ["costs_from_series", "main", "parse_weights", "reward_report", "rescore"]


def parse_weights(text: str | None) -> dict[str, float]:
    """``"tracking=2,effort=0.1"`` -> dict; ``ValueError`` for unknown terms or bad numbers."""
    if not text:
        return {}
    out = {}
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        if "=" not in item:
            raise ValueError(f"--weights entries must be name=value, got {item!r}")
        name, value = (s.strip() for s in item.split("=", 1))
        check_choice("--weights: reward term", name, REWARD_TERMS)
        try:
            w = float(value)
        except ValueError:
            raise ValueError(f"weight of {name!r} must be a number, got {value!r}") from None
        if not np.isfinite(w) or w < 0:
            raise ValueError(f"weight of {name!r} must be a finite number >= 0, got {value!r}")
        out[name] = w
    return out


def load_reward_fn(spec: str) -> Callable:
    """``module:function`` -> the callable (``ValueError`` naming what is wrong)."""
    if ":" not in spec:
        raise ValueError(f"--reward-fn must be module:function, got {spec!r}")
    module, attr = spec.split(":", 1)
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:
        raise ValueError(f"cannot import reward-fn module {module!r}: {exc}") from exc
    fn = getattr(mod, attr, None)
    if not callable(fn):
        raise ValueError(f"{spec!r} is not a function of module {module!r}")
    return fn


def costs_from_series(series: Mapping[str, Any], cfg: EnvConfig) -> tuple[dict, dict]:
    """(costs, raw) per step, (K, N) each (raw action arrays (K, N, 3)), from the recorded infos."""
    action = np.asarray(series["action"], dtype=float)
    prev = np.concatenate([np.zeros_like(action[:1]), action[:-1]], axis=0)
    raw = {
        "pos_error": np.asarray(series["pos_error"])[1:],
        "heading_error": np.asarray(series["heading_error"])[1:],
        "formation_error": np.asarray(series["formation_error"])[1:],
        "min_distance": np.asarray(series["min_distance"])[1:],
        "action": action,
        "prev_action": prev,
    }
    costs = reward_costs(
        raw["pos_error"], raw["heading_error"], raw["formation_error"], action, prev,
        np.asarray(series["collision"], dtype=bool), cfg.tracking_scale, cfg.formation_scale,
    )
    return costs, raw


def rescore(costs: Mapping[str, np.ndarray], weights: Mapping[str, float]) -> dict[str, np.ndarray]:
    """Weighted terms ``-w_k c_k`` (K, N) under ``weights`` (missing terms weigh 0)."""
    return {k: -float(weights.get(k, 0.0)) * np.asarray(c, dtype=float) for k, c in costs.items()}


def _term_table(terms: Mapping[str, np.ndarray]) -> dict[str, dict]:
    out = {}
    for k, v in terms.items():
        out[k] = {"sum": v.sum(axis=0).tolist(), "mean": v.mean(axis=0).tolist(),
                  "sum_fleet_mean": float(v.sum(axis=0).mean())}
    total = sum(terms.values())
    out["total"] = {"sum": total.sum(axis=0).tolist(), "mean": total.mean(axis=0).tolist(),
                    "sum_fleet_mean": float(total.sum(axis=0).mean())}
    return out


def reward_report(
    policy: str,
    scenario: str,
    seed: int | None = None,
    horizon: int | None = None,
    weights: Mapping[str, float] | None = None,
    reward_fn: Callable | None = None,
) -> dict:
    """Run one episode and return the breakdown (see the module docstring) as a JSON-friendly dict."""
    check_policy(policy)
    scen = get_scenario(scenario)
    if horizon is not None:
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1 step, got {horizon}")
        scen = scen.with_(horizon=horizon)
    seed = scen.seeds[0] if seed is None else int(seed)
    cfg = scen.config()
    rec, series = run_episode(policy, scen, seed, keep_series=True)
    if rec["status"] != "ok":
        raise ValueError(f"policy {policy!r} could not run scenario {scenario!r}: {rec['reason']}")
    costs, raw = costs_from_series(series, cfg)
    env_w = cfg.weights
    paid = rescore(costs, env_w)
    agents = [f"auv_{i}" for i in range(cfg.n_agents)]
    recorded = {k: np.array([[step[a][k] for a in agents] for step in series["reward_terms"]]) for k in costs}
    mismatch = max(float(np.max(np.abs(recorded[k] - paid[k]))) if paid[k].size else 0.0 for k in costs)
    rewards = np.asarray(series["reward"], dtype=float)
    out: dict[str, Any] = {
        "policy": policy,
        "scenario": scenario,
        "seed": seed,
        "steps": int(rewards.shape[0]),
        "dt": cfg.dt,
        "agents": agents,
        "weights": dict(env_w),
        "costs_mean": {k: float(np.mean(c)) for k, c in costs.items()},
        "terms": _term_table(paid),
        "env_return": rewards.sum(axis=0).tolist(),
        "env_return_fleet_mean": float(rewards.sum(axis=0).mean()),
        "terms_check_max_abs_diff": mismatch,
    }
    if weights:
        alt_w = dict(env_w)
        alt_w.update(weights)
        out["alternative"] = {"weights": alt_w, "terms": _term_table(rescore(costs, alt_w))}
    if reward_fn is not None:
        ctx = {f"cost_{k}": v for k, v in costs.items()}
        ctx.update(raw)
        r = np.asarray(reward_fn(ctx), dtype=float)
        if r.shape != rewards.shape or not np.all(np.isfinite(r)):
            raise ValueError(
                f"reward_fn must return a finite array of shape {rewards.shape} (steps, agents), got {r.shape}"
            )
        name = getattr(reward_fn, "__module__", "?") + ":" + getattr(reward_fn, "__name__", "?")
        out["reward_fn"] = {"name": name, "sum": r.sum(axis=0).tolist(), "mean": r.mean(axis=0).tolist(),
                            "sum_fleet_mean": float(r.sum(axis=0).mean())}
    return out


def format_table(rep: dict) -> str:
    """Markdown table: one row per term, weighted sums per agent and the fleet mean."""
    agents = rep["agents"]
    alt = rep.get("alternative")
    head = ["term", "weight", "mean cost"] + [f"sum {a}" for a in agents] + ["sum (fleet mean)", "mean / step"]
    if alt:
        head += ["alt weight", "alt sum (fleet mean)"]
    lines = [
        f"Reward breakdown: policy `{rep['policy']}`, scenario `{rep['scenario']}`, seed {rep['seed']}, "
        f"{rep['steps']} steps (dt {rep['dt']:g} s)",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for k in list(rep["costs_mean"]) + ["total"]:
        t = rep["terms"][k]
        row = [k, f"{rep['weights'][k]:g}" if k != "total" else "", f"{rep['costs_mean'][k]:.4f}" if k != "total"
               else ""]
        row += [f"{v:.2f}" for v in t["sum"]] + [f"{t['sum_fleet_mean']:.2f}", f"{np.mean(t['mean']):.4f}"]
        if alt:
            row += [f"{alt['weights'][k]:g}" if k != "total" else "", f"{alt['terms'][k]['sum_fleet_mean']:.2f}"]
        lines.append("| " + " | ".join(row) + " |")
    lines.append("")
    lines.append(f"env return (fleet mean): {rep['env_return_fleet_mean']:.3f}; recomputed terms match "
                 f"infos['reward_terms'] to {rep['terms_check_max_abs_diff']:.1e}")
    if alt:
        lines.append(f"re-scored under {alt['weights']}: {alt['terms']['total']['sum_fleet_mean']:.3f}")
    if "reward_fn" in rep:
        lines.append(f"re-scored by {rep['reward_fn']['name']}: {rep['reward_fn']['sum_fleet_mean']:.3f}")
    return "\n".join(lines)


def check_policy_name(name: str) -> str:
    """``name`` if the leaderboard can run it; else a ``UserError`` with the closest policy name."""
    try:
        check_policy(name)
    except ValueError as exc:
        raise UserError(f"--policy: {exc}{did_you_mean(name, available_policies())}") from exc
    return name


def build_parser() -> ArgumentParser:
    p = ArgumentParser(prog=PROG, description=__doc__.split("\n", 1)[0])
    p.add_argument("--policy", "-p", default="pd:tuned", help="a leaderboard policy name (default pd:tuned)")
    p.add_argument("--scenario", "-s", default="payload_step", help="a leaderboard scenario (default payload_step)")
    p.add_argument("--seed", type=int, default=None, help="reset seed (default: the scenario's first)")
    p.add_argument("--horizon", type=int, default=None, help="episode length in steps (default: the scenario's)")
    p.add_argument("--weights", default=None, help="alternative weights, e.g. tracking=2,effort=0.1")
    p.add_argument("--reward-fn", default=None, help="user reward module:function, fn(terms) -> (steps, agents)")
    p.add_argument("--out", "-o", default=None, help="JSON output path")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``auv-formation reward-report``: 0, or 2 with one line on stderr for a user error."""
    return run_cli(PROG, _main, argv)


def _main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    check_choice("--scenario", args.scenario, LEADERBOARD_SCENARIOS)
    check_policy_name(args.policy)
    if args.horizon is not None and args.horizon < 1:
        raise UserError(f"--horizon must be >= 1 step, got {args.horizon}")
    with as_user_error("--weights"):
        weights = parse_weights(args.weights)
    with as_user_error("--reward-fn"):
        fn = load_reward_fn(args.reward_fn) if args.reward_fn else None
    seed = get_scenario(args.scenario).seeds[0] if args.seed is None else args.seed
    out = args.out or os.path.join(
        "outputs", "reward_report", safe_name(f"{args.policy}_{args.scenario}_{seed}") + ".json"
    )
    check_writable_dir("--out folder", os.path.dirname(os.path.abspath(out)))
    with as_user_error():  # e.g. a policy that cannot run the scenario, a reward_fn of the wrong shape
        rep = reward_report(args.policy, args.scenario, seed, args.horizon, weights, fn)
    print(format_table(rep))
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    tmp = out + ".tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(rep, fh, indent=1)
    os.replace(tmp, out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
