"""Run policies x scenarios x seeds, one episode per task, in parallel processes, resumably.

Each finished episode becomes one JSON record appended to ``episodes.jsonl`` (one line, then flush and
fsync) by the parent process only, so an interrupted run keeps every finished episode and a resumed run
(``resume=True``) skips the keys already in the file. A half-written last line (killed mid-write) is
dropped on the next start. The key is ``scenario|policy|seed|fingerprint|v<RECORD_VERSION>``: the
fingerprint hashes the scenario's env keywords and horizon, so ``--quick`` and full runs can share an
output folder, and the version invalidates records of older metric definitions.

Records: ``key``, ``policy``, ``scenario``, ``seed``, ``horizon``, ``fingerprint``, ``status`` (``ok``,
``skipped``: the policy cannot run the scenario, ``error``: it failed mid-episode), ``reason``,
``metrics`` (see :mod:`.metrics`) and ``timing`` (``wall_time_s``, ``cpu_time_s`` of the episode loop,
``wall_time_per_step`` in ms; policy + env step + bookkeeping).
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import multiprocessing as mp
import os
import sys
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .metrics import DEFAULT_TOL, episode_metrics
from .policies import make_policy
from .scenarios import Scenario

__all__ = ["EPISODES_FILE", "Task", "load_records", "make_tasks", "record_key", "run_episode", "run_tasks"]

EPISODES_FILE = "episodes.jsonl"
RECORD_VERSION = 1  # bump when a metric definition changes: older records are then not resumed
TRAJ_DIR = "trajectories"
TRAJ_SAMPLES = 400
_SERIES_KEYS = ("pos_error", "formation_error", "consensus_error")
_STEP_KEYS = ("tau", "action", "nu", "collision")
_EXTRA_KEYS = ("heading_error", "min_distance")  # with keep_series (reward re-scoring)


@dataclass(frozen=True)
class Task:
    policy: str
    scenario: Scenario
    seed: int
    save_trajectory: bool = False

    @property
    def key(self) -> str:
        return record_key(self.scenario, self.policy, self.seed)


def record_key(scenario: Scenario, policy: str, seed: int) -> str:
    return f"{scenario.name}|{policy}|{int(seed)}|{scenario.fingerprint()}|v{RECORD_VERSION}"


def make_tasks(policies: Sequence[str], scenarios: Sequence[Scenario]) -> list[Task]:
    """Every policy x scenario x seed; the first seed of each pair also saves its trajectory."""
    return [
        Task(p, s, seed, save_trajectory=(k == 0))
        for s in scenarios
        for p in policies
        for k, seed in enumerate(s.seeds)
    ]


# ---------------------------------------------------------------------------------------------------
# one episode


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
    env = parallel_env(config=cfg)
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
                terms.append({a: dict(infos[a]["reward_terms"]) for a in agents})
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
                              "horizon_steps": scenario.horizon}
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


def _save_trajectory(out_dir: str, key: str, series: dict) -> None:
    folder = os.path.join(out_dir, TRAJ_DIR)
    os.makedirs(folder, exist_ok=True)
    n = series["eta"].shape[0]
    idx = np.unique(np.linspace(0, n - 1, min(n, TRAJ_SAMPLES)).round().astype(int))
    path = os.path.join(folder, safe_name(key) + ".npz")
    tmp = path + f".tmp{os.getpid()}.npz"
    np.savez_compressed(
        tmp, t=series["t"][idx], xy=series["eta"][idx, :, :2], xy_d=series["eta_d"][idx, :, :2],
        pos_error=series["pos_error"][idx],
    )
    os.replace(tmp, path)


def safe_name(key: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in key)


def trajectory_path(out_dir: str, key: str) -> str:
    return os.path.join(out_dir, TRAJ_DIR, safe_name(key) + ".npz")


# ---------------------------------------------------------------------------------------------------
# workers


_POLICY_CACHE: dict[tuple, Any] = {}


def _init_worker(sys_path: list[str]) -> None:
    for p in reversed(sys_path):
        if p not in sys.path:
            sys.path.insert(0, p)
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def _one_thread() -> None:
    """One torch thread per worker (the workers are the parallelism); only if torch is already loaded."""
    torch = sys.modules.get("torch")
    if torch is not None:
        try:
            torch.set_num_threads(1)
        except Exception:  # noqa: BLE001
            pass


def _run_task(task: Task, out_dir: str | None, tol: float) -> dict:
    # checkpoints are costly to load and stateless to run: keep them per worker; everything else is
    # built afresh per episode so no state can leak from one episode into the next
    key = (task.policy, task.scenario)
    policy = _POLICY_CACHE.get(key)
    if policy is None and (task.policy.startswith("agent:") or task.policy.endswith(".zip")):
        try:
            policy = make_policy(task.policy, task.scenario.config())
        except Exception:  # noqa: BLE001 - run_episode turns the same failure into a "skipped" record
            policy = None
        else:
            _POLICY_CACHE[key] = policy
            _one_thread()
    rec, series = run_episode(task.policy, task.scenario, task.seed, policy=policy, tol=tol)
    if task.save_trajectory and series is not None and out_dir is not None:
        _save_trajectory(out_dir, rec["key"], series)
    return rec


# ---------------------------------------------------------------------------------------------------
# the episode file


def load_records(path: str, repair: bool = False) -> list[dict]:
    """Records of ``episodes.jsonl``; a truncated / unparsable line is skipped (and removed if ``repair``)."""
    if not os.path.exists(path):
        return []
    with open(path, encoding="utf-8") as fh:
        text = fh.read()
    records, good_lines, bad = [], [], 0
    for line in text.splitlines():
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            bad += 1
            continue
        if isinstance(rec, dict) and "key" in rec:
            records.append(rec)
            good_lines.append(line)
        else:
            bad += 1
    if repair and (bad or (text and not text.endswith("\n"))):
        tmp = path + ".tmp"
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write("".join(line + "\n" for line in good_lines))
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    return records


def _append(fh, rec: dict) -> None:
    fh.write(json.dumps(rec, allow_nan=False, default=_json_default) + "\n")
    fh.flush()
    os.fsync(fh.fileno())


def _json_default(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def _sanitize(x: Any) -> Any:
    """NaN / inf -> None so every line is strict JSON."""
    if isinstance(x, dict):
        return {k: _sanitize(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_sanitize(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if np.isfinite(x) else None
    return x


def run_tasks(
    tasks: Sequence[Task],
    out_dir: str,
    workers: int = 2,
    resume: bool = True,
    progress: bool = True,
    tol: float = DEFAULT_TOL,
    max_episodes: int | None = None,
    on_record: Callable[[dict], None] | None = None,
) -> list[dict]:
    """Run the tasks not yet in ``out_dir/episodes.jsonl`` and return the records of *all* ``tasks``.

    ``workers`` <= 1 runs in this process. ``max_episodes`` stops after that many new episodes (used to
    simulate an interrupted run). Without ``resume`` the file is started afresh.
    """
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, EPISODES_FILE)
    if not resume and os.path.exists(path):
        os.replace(path, path + ".bak")
    done = {r["key"]: r for r in load_records(path, repair=True)}
    todo = [t for t in tasks if t.key not in done]
    seen: set[str] = set()
    todo = [t for t in todo if not (t.key in seen or seen.add(t.key))]
    # long episodes first for load balance
    todo.sort(key=lambda t: -t.scenario.horizon * t.scenario.config().n_agents)
    if max_episodes is not None:
        todo = todo[: max(0, int(max_episodes))]
    bar = None
    if progress and todo:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(todo), desc="leaderboard", unit="ep", dynamic_ncols=True)
    with open(path, "a", encoding="utf-8") as fh:

        def finish(rec: dict) -> None:
            rec = _sanitize(rec)
            _append(fh, rec)
            done[rec["key"]] = rec
            if on_record is not None:
                on_record(rec)
            if bar is not None:
                bar.set_postfix_str(f"{rec['scenario']} {rec['policy']}", refresh=False)
                bar.update(1)

        try:
            if workers <= 1 or len(todo) <= 1:
                for t in todo:
                    finish(_run_task(t, out_dir, tol))
            else:
                ctx = mp.get_context("spawn")  # torch-safe; workers import what they need
                with cf.ProcessPoolExecutor(
                    max_workers=workers, mp_context=ctx, initializer=_init_worker, initargs=(list(sys.path),)
                ) as pool:
                    futures = [pool.submit(_run_task, t, out_dir, tol) for t in todo]
                    try:
                        for fut in cf.as_completed(futures):
                            finish(fut.result())
                    except BaseException:
                        for f in futures:
                            f.cancel()
                        raise
        finally:
            if bar is not None:
                bar.close()
    return [done[t.key] for t in tasks if t.key in done]


# ---------------------------------------------------------------------------------------------------
# the whole leaderboard and its command line

DEFAULT_OUT = os.path.join("outputs", "leaderboard")


def run_leaderboard(
    policies: Sequence[str] | None = None,
    scenarios: Sequence[str] | None = None,
    *,
    quick: bool = False,
    seeds: int | None = None,
    horizon_scale: float | None = None,
    workers: int = 2,
    out_dir: str = DEFAULT_OUT,
    resume: bool = True,
    primary: str = "rms_error",
    plots: bool = True,
    progress: bool = True,
    max_episodes: int | None = None,
    tol: float = DEFAULT_TOL,
) -> dict:
    """Run (or resume) the leaderboard and write ``leaderboard.md``, ``leaderboard.csv``, plots.

    Returns the summary (see :func:`.report.summarize`) with ``markdown``, ``table`` (the ranking table
    alone), ``paths``, ``records`` and ``elapsed_s`` added. Bad policy / scenario names raise before
    anything runs.
    """
    from . import policies as pol
    from .metrics import METRICS
    from .report import summarize, summary_markdown, to_markdown, write_csv, write_plots
    from .scenarios import resolve_scenarios

    if primary not in METRICS:
        raise ValueError(f"unknown primary metric {primary!r}; allowed: {', '.join(METRICS)}")
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    scen = resolve_scenarios(list(scenarios) if scenarios else None, quick=quick, n_seeds=seeds,
                             horizon_scale=horizon_scale)
    names = list(policies) if policies else pol.available_policies()
    for name in names:
        pol.check_policy(name)
    names = list(dict.fromkeys(names))
    skipped = pol.skipped_sources() if not policies else []
    t0 = time.perf_counter()
    tasks = make_tasks(names, scen)
    records = run_tasks(tasks, out_dir, workers=workers, resume=resume, progress=progress, tol=tol,
                        max_episodes=max_episodes)
    elapsed = time.perf_counter() - t0
    summary = summarize(records, scen, names, primary=primary, skipped_sources=skipped)
    md = to_markdown(summary)
    paths = {
        "episodes": os.path.join(out_dir, EPISODES_FILE),
        "markdown": os.path.join(out_dir, "leaderboard.md"),
        "csv": os.path.join(out_dir, "leaderboard.csv"),
    }
    tmp = paths["markdown"] + ".tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(md + "\n")
    os.replace(tmp, paths["markdown"])
    write_csv(summary, paths["csv"])
    if plots:
        paths["plots"] = write_plots(summary, out_dir, records)
    summary.update(markdown=md, table=summary_markdown(summary), paths=paths, records=records, elapsed_s=elapsed,
                   complete=len(records) == len(tasks))
    return summary


def _split(values: Sequence[str] | None) -> list[str] | None:
    if not values:
        return None
    out = [v.strip() for item in values for v in item.split(",") if v.strip()]
    return out or None


def build_parser():
    import argparse

    from .metrics import METRICS

    p = argparse.ArgumentParser(
        prog="auv-formation leaderboard",
        description="Run policies x scenarios x seeds of auv_formation_v0 and rank them on metrics computed from "
        "the infos (not the shaped reward). Writes episodes.jsonl (resumable), leaderboard.md/.csv and plots.",
    )
    p.add_argument("--policies", "-p", action="append", metavar="NAMES",
                   help="comma-separated policy names (default: every available one; see --list): zero, random, "
                   "controller:preset, agent:name, path/to/model.zip, module:Class")
    p.add_argument("--scenarios", "-s", action="append", metavar="NAMES",
                   help="comma-separated scenario names (default: all, or the quick subset)")
    p.add_argument("--quick", action="store_true",
                   help="a small subset (4 scenarios, 2 seeds, horizons x 0.25), about a minute")
    p.add_argument("--seeds", type=int, default=None, help="seeds per scenario (default: the scenario's)")
    p.add_argument("--horizon-scale", type=float, default=None, help="multiply every scenario horizon")
    p.add_argument("--workers", "-j", type=int, default=2, help="parallel worker processes (default 2)")
    p.add_argument("--out", "-o", default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    p.add_argument("--resume", action=argparse.BooleanOptionalAction, default=True,
                   help="skip episodes already in OUT/episodes.jsonl (default on)")
    p.add_argument("--primary", default="rms_error", choices=list(METRICS), help="ranking metric")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--max-episodes", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--list", action="store_true", help="list the available policies and scenarios and exit")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """``auv-formation leaderboard`` / ``python scripts/leaderboard.py``."""
    from . import policies as pol
    from .scenarios import SCENARIOS, scenario_table

    args = build_parser().parse_args(argv)
    if args.list:
        print("Policies:")
        for name in pol.available_policies():
            print(f"  {name}")
        for why in pol.skipped_sources():
            print(f"  (skipped: {why})")
        print("\nScenarios:\n" + scenario_table(SCENARIOS))
        return 0
    try:
        summary = run_leaderboard(
            _split(args.policies), _split(args.scenarios), quick=args.quick, seeds=args.seeds,
            horizon_scale=args.horizon_scale, workers=args.workers, out_dir=args.out, resume=args.resume,
            primary=args.primary, plots=not args.no_plots, progress=not args.no_progress,
            max_episodes=args.max_episodes,
        )
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(summary["table"])
    n_skip = sum(1 for r in summary["records"] if r["status"] != "ok")
    if n_skip:
        print(f"{n_skip} episode(s) skipped or failed: see the 'Skipped' section of {summary['paths']['markdown']}")
    cpu = sum(r.get("timing", {}).get("cpu_time_s", 0.0) or 0.0 for r in summary["records"])
    print(f"\n{len(summary['records'])} episodes ({cpu:.0f} s of episode CPU time in all) in "
          f"{summary['elapsed_s']:.1f} s; wrote "
          + ", ".join(v for k, v in summary["paths"].items() if k != "plots")
          + f" and {len(summary['paths'].get('plots', []))} plots")
    return 0
