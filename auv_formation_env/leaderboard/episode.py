"""One leaderboard episode: build the env and the policy, step to the end, compute the metrics from the infos.

:func:`run_episode` returns the episode's record (``status`` ``ok``, ``skipped``: the policy cannot run the
scenario, ``error``: it failed mid-episode; ``metrics``, see :mod:`.metrics`; ``timing``: ``wall_time_s``,
``cpu_time_s`` of the episode loop, ``wall_time_per_step`` in ms) and, on request, its series.
:func:`run_job` is what a worker of either backend (the local pool, :mod:`.ray_backend`) runs for one task.
"""

from __future__ import annotations

import sys
import time
import traceback
from collections.abc import Iterable
from typing import Any

import numpy as np

from .jobs import Job, record_key
from .metrics import DEFAULT_TOL, episode_metrics
from .registry import make_policy
from .scenarios import Scenario
from .store import save_trajectory

__all__ = ["run_episode", "run_job"]

_SERIES_KEYS = ("pos_error", "formation_error", "consensus_error", "theta", "leader_theta_dot", "truth_theta_leader")
_STEP_KEYS = ("tau", "action", "nu", "collision")
_EXTRA_KEYS = ("heading_error", "min_distance")  # with keep_series (reward re-scoring)


def _stack_infos(infos: dict, agents: list[str], keys: Iterable[str]) -> dict[str, np.ndarray]:
    return {k: np.array([infos[a][k] for a in agents]) for k in keys}


def run_episode(
    policy_name: str,
    scenario: Scenario,
    seed: int,
    policy: Any = None,
    tol: float = DEFAULT_TOL,
    keep_series: bool = False,
) -> tuple[dict, dict | None]:
    """Run one episode; returns (record, series). ``policy`` may be a pre-built policy object.

    The record has ``status`` ``ok``, ``skipped`` (construction or the first action failed: the policy
    does not support this scenario) or ``error`` (it failed later). ``series`` (with ``keep_series`` or a
    trajectory request) holds the stacked infos arrays.
    """
    from ..auv_formation.auv_formation import parallel_env

    rec: dict[str, Any] = {
        "key": record_key(scenario, policy_name, seed),
        "policy": policy_name,
        "scenario": scenario.name,
        "seed": int(seed),
        "horizon": scenario.horizon,
        "fingerprint": scenario.fingerprint(),
        "status": "ok",
        "reason": "",
    }
    cfg = scenario.config()
    env = parallel_env(config=cfg.replace(privileged_info=True))  # truth_* for the metrics only; policies get cfg
    agents = list(env.possible_agents)
    try:
        if policy is None:
            policy = make_policy(policy_name, cfg)
        t0, c0 = time.perf_counter(), time.process_time()
        obs, infos = env.reset(seed=int(seed))
        reset = getattr(policy, "reset", None)
        if callable(reset):
            reset(seed=int(seed))
        actions = _check_actions(policy(obs, infos), agents, cfg.action_dim)
    except Exception as exc:  # noqa: BLE001 - any failure before the first step: unsupported here
        rec.update(status="skipped", reason=f"{type(exc).__name__}: {exc}"[:500])
        return rec, None
    series_keys = _SERIES_KEYS + (_EXTRA_KEYS if keep_series else ())
    t_list = [float(infos[agents[0]]["t"])]
    rows = {k: [v] for k, v in _stack_infos(infos, agents, series_keys).items()}
    eta = [_stack_infos(infos, agents, ("eta", "eta_d"))]
    step_rows: dict[str, list] = {k: [] for k in _STEP_KEYS + ("reward",)}
    terms: list[dict] = []
    terminated = False
    try:
        while True:
            obs, rew, term, trunc, infos = env.step(actions)
            t_list.append(float(infos[agents[0]]["t"]))
            for k, v in _stack_infos(infos, agents, series_keys).items():
                rows[k].append(v)
            for k, v in _stack_infos(infos, agents, _STEP_KEYS).items():
                step_rows[k].append(v)
            step_rows["reward"].append(np.array([rew[a] for a in agents]))
            eta.append(_stack_infos(infos, agents, ("eta", "eta_d")))
            if keep_series:
                terms.append({a: _reward_terms(infos[a]) for a in agents})
            if not env.agents:
                terminated = bool(term[agents[0]])
                break
            actions = _check_actions(policy(obs, infos), agents, cfg.action_dim)
    except Exception as exc:  # noqa: BLE001
        rec.update(status="error", reason=f"{type(exc).__name__}: {exc}"[:500])
        rec["traceback"] = traceback.format_exc(limit=3)[-2000:]
        return rec, None
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    series: dict[str, Any] = {"t": np.array(t_list), "horizon_s": scenario.horizon * cfg.dt,
                              "horizon_steps": scenario.horizon, "leader_speed": float(cfg.leader_speed)}
    series.update({k: np.array(v, dtype=float) for k, v in rows.items()})
    series.update({k: np.array(v, dtype=float) for k, v in step_rows.items()})
    series["eta"] = np.array([e["eta"] for e in eta])
    series["eta_d"] = np.array([e["eta_d"] for e in eta])
    if keep_series:
        series["reward_terms"] = terms
    rec["metrics"] = episode_metrics(series, cfg.dt, terminated=terminated, tol=tol)
    steps = max(rec["metrics"]["steps"], 1)
    rec["timing"] = {"wall_time_s": wall, "cpu_time_s": cpu, "wall_time_per_step": 1e3 * wall / steps}
    return rec, series


def _reward_terms(info: dict) -> dict[str, float]:
    """The weighted reward terms of one agent's info (flat ``reward_<term>`` keys) as ``{term: value}``."""
    return {k[len("reward_"):]: float(v) for k, v in info.items() if k.startswith("reward_")}


def _check_actions(actions: Any, agents: list[str], dim: int) -> dict:
    if not isinstance(actions, dict):
        raise TypeError(f"policy must return a dict {{agent: action}}, got {type(actions).__name__}")
    missing = [a for a in agents if a not in actions]
    if missing:
        raise ValueError(f"policy returned no action for {missing}")
    for a in agents:
        shape = np.shape(actions[a])
        if shape != (dim,):
            raise ValueError(f"policy action for {a} has shape {shape}; this scenario needs ({dim},)")
    return actions



# checkpoints are costly to load and stateless to run: kept per worker process, by (policy, scenario content)
_POLICY_CACHE: dict[tuple[str, str], Any] = {}


def _one_thread() -> None:
    """One torch thread per worker (the workers are the parallelism); only if torch is already loaded."""
    torch = sys.modules.get("torch")
    if torch is not None:
        try:
            torch.set_num_threads(1)
        except Exception:  # noqa: BLE001
            pass


def run_job(task: Job, out_dir: str | None, tol: float) -> dict:
    """Run one task's episode and return its record; saves the trajectory under ``out_dir`` if the task asks.

    Checkpoint policies are cached per process; everything else is built afresh per episode so no state
    can leak from one episode into the next."""
    key = (task.policy, task.scenario.fingerprint())  # by content: works for unhashable keyword values too
    policy = _POLICY_CACHE.get(key)
    if policy is None and (task.policy.startswith("agent:") or task.policy.endswith((".zip", ".pt"))):
        try:
            policy = make_policy(task.policy, task.scenario.config())
        except Exception:  # noqa: BLE001 - run_episode turns the same failure into a "skipped" record
            policy = None
        else:
            _POLICY_CACHE[key] = policy
            _one_thread()
    rec, series = run_episode(task.policy, task.scenario, task.seed, policy=policy, tol=tol)
    if task.save_trajectory and series is not None and out_dir is not None:
        save_trajectory(out_dir, rec["key"], series)
    return rec
