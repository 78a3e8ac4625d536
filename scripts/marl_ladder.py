"""From-scratch MARL ladder: BenchMARL's IPPO, MAPPO, MASAC and MADDPG x seeds x rungs on the native env.

    python scripts/marl_ladder.py --out /work/marl_runs --rungs default --seeds 0 1 2 --frames 150000
    python scripts/marl_ladder.py --out /work/marl_runs --summary      # IQM and bootstrap CIs of what exists
    python scripts/marl_ladder.py --out /work/marl_runs --export agents/checkpoints   # the best run of each

Rungs: ``default`` (the default RL scenario), ``mid`` (``currents_lossy``: Gauss-Markov current and a lossy
acoustic channel), ``wedge10`` (``fleet_wedge_10``). Every algorithm of a rung gets the same frame budget
(``--frames``, env steps of one copy, BenchMARL's count). Training episodes are ``--train-horizon`` steps; the
curve rows evaluate the policy every ``--eval-every`` frames on ``--select-seeds`` selection seeds (disjoint
from the leaderboard's) at the leaderboard horizon (600 steps), deterministic actions.

Output, per run ``OUT/<rung>/<algo>/seed_<s>/``: ``curve.csv`` (frames, wall_s, return, rms_error,
rms_error_median; rewritten atomically after every row), ``result.json`` (written atomically when the run
ends: budget, wall time, frames/s, final and best metrics, the config) and BenchMARL's experiment folder with
its checkpoints (every ``--eval-every`` frames, the last one kept). A rerun skips runs with a ``result.json``
and resumes the others from their latest checkpoint (the budget may be raised to extend finished runs with
``--extend``). ``OUT/summary.json`` and ``OUT/summary.md``: per rung and algorithm, IQM over seeds of the
final metric with a 95 % stratified bootstrap CI (rliable's ``aggregate_iqm`` and ``get_interval_estimates``).
``--export DIR``: per rung and algorithm, the seed with the lowest final RMS metric on the selection seeds, its last
checkpoint exported torch-only (``agents.torchrl_policy``, the format of ``agents.mlp_policy``) as
``DIR/benchmarl_<algo>[_<rung>].pt`` with its card ``.json`` and curve ``.png``.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ALGORITHMS = ("ippo", "mappo", "masac", "maddpg")
RUNGS = {"default": "default", "mid": "currents_lossy", "wedge10": "fleet_wedge_10"}
LEADERBOARD_HORIZON = 600


# ---------------------------------------------------------------------------------------------- files
# the curve files live beside the callback that writes them (auv_formation_env.benchmarl.evaluation), so that a
# checkpoint's pickled callback loads in any process; imported here under the names older checkpoints use
from auv_formation_env.benchmarl.evaluation import (  # noqa: E402
    SELECTION_SEED_BASE,
    append_curve_row,
    read_curve,
    write_atomic,
    write_curve,
)


def latest_checkpoint(run_dir: Path) -> Path | None:
    found = sorted(run_dir.glob("*/checkpoints/checkpoint_*.pt"), key=lambda p: int(p.stem.split("_")[-1]))
    return found[-1] if found else None


# ---------------------------------------------------------------------------------------------- statistics
def iqm(x: np.ndarray) -> float:
    """rliable's interquartile mean (``metrics.aggregate_iqm``: ``trim_mean(x, 0.25)``) of the runs of one task."""
    from rliable import metrics

    x = np.asarray(x, dtype=float).reshape(-1, 1)  # (runs, tasks)
    return float(metrics.aggregate_iqm(x)) if x.size else math.nan


def bootstrap_ci(x: np.ndarray, reps: int = 2000, alpha: float = 0.05, seed: int = 0) -> tuple[float, float]:
    """rliable's stratified percentile bootstrap CI of the IQM over the runs (``library.get_interval_estimates``,
    a fixed random state: the same numbers every time)."""
    from rliable import library, metrics

    x = np.asarray(x, dtype=float).reshape(-1, 1)
    if x.shape[0] < 2:
        return (math.nan, math.nan)
    _, ci = library.get_interval_estimates({"run": x}, lambda s: np.array([metrics.aggregate_iqm(s)]), reps=reps,
                                           confidence_interval_size=1.0 - alpha,
                                           random_state=np.random.RandomState(seed))
    return float(ci["run"][0, 0]), float(ci["run"][1, 0])


def summarise(out: Path) -> dict[str, Any]:
    summary: dict[str, Any] = {}
    for rung, algos in finished_runs(out).items():
        for algo, runs in algos.items():
            entry = {"seeds": sorted(r["seed"] for r in runs), "frames": runs[0]["frames_budget"]}
            for key in ("final_rms_error", "final_return", "frames_per_s", "wall_s"):
                vals = np.array([r[key] for r in runs], dtype=float)
                entry[key] = {"iqm": iqm(vals), "ci95": bootstrap_ci(vals), "values": vals.tolist()}
            summary.setdefault(rung, {})[algo] = entry
    write_atomic(out / "summary.json", json.dumps(summary, indent=2))
    lines = ["| rung | algorithm | seeds | frames | final RMS (m) IQM [95% CI] | final return IQM | frames/s |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for rung, algos in summary.items():
        for algo, e in algos.items():
            m, (lo, hi) = e["final_rms_error"]["iqm"], e["final_rms_error"]["ci95"]
            lines.append(f"| {rung} | {algo} | {len(e['seeds'])} | {e['frames']:,} | {m:.2f} [{lo:.2f}, {hi:.2f}] | "
                         f"{e['final_return']['iqm']:.1f} | {e['frames_per_s']['iqm']:.0f} |")
    write_atomic(out / "summary.md", "\n".join(lines) + "\n")
    return summary


# ---------------------------------------------------------------------------------------------- one run
def algorithm_config(name: str) -> Any:
    from benchmarl.algorithms import IppoConfig, MaddpgConfig, MappoConfig, MasacConfig

    configs = {"ippo": IppoConfig, "mappo": MappoConfig, "masac": MasacConfig, "maddpg": MaddpgConfig}
    return configs[name].get_from_yaml()


def experiment_overrides(args: argparse.Namespace, run_dir: Path) -> dict[str, Any]:
    """The ExperimentConfig fields the ladder sets (the rest: BenchMARL's yaml defaults)."""
    batch = args.frames_per_batch
    return dict(
        max_n_frames=args.frames, max_n_iters=None, save_folder=str(run_dir), loggers=["csv"], create_json=False,
        evaluation=False, render=False, checkpoint_interval=args.eval_every, keep_checkpoints_num=1,
        on_policy_collected_frames_per_batch=batch, on_policy_n_envs_per_worker=args.n_envs,
        off_policy_collected_frames_per_batch=batch, off_policy_n_envs_per_worker=args.n_envs,
        off_policy_n_optimizer_steps=args.off_policy_steps, exclude_buffer_from_checkpoint=False,
    )


def run_one(args: argparse.Namespace, rung: str, algo: str, seed: int) -> dict[str, Any] | None:
    import torch
    from benchmarl.experiment import Experiment
    from benchmarl.models.mlp import MlpConfig

    from auv_formation_env.benchmarl import AUVFormationTask, experiment_config
    from auv_formation_env.benchmarl.evaluation import SelectionEval

    run_dir = args.out / rung / algo / f"seed_{seed}"
    if (run_dir / "result.json").exists() and not args.extend:
        return None
    run_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    task_enum = AUVFormationTask[RUNGS[rung].upper()]
    task = task_enum.get_from_yaml()
    task.config.update(max_cycles=args.train_horizon, render_mode=None)
    eval_kwargs = {k: v for k, v in task.config.items() if k != "max_cycles"}
    curve = run_dir / "curve.csv"
    sink = functools.partial(append_curve_row, curve)
    evaluator = SelectionEval(eval_kwargs, args.eval_every, args.select_seeds, LEADERBOARD_HORIZON, sink)
    ckpt = latest_checkpoint(run_dir)
    start = time.time()
    if ckpt is not None:
        print(f"[ladder] resume {run_dir} from {ckpt.name}", flush=True)
        experiment = Experiment.reload_from_file(str(ckpt), experiment_patch={"max_n_frames": args.frames})
        frames_before = experiment.total_frames
        write_curve(curve, [r for r in read_curve(curve) if r["frames"] <= frames_before])
    else:
        cfg = experiment_config(**experiment_overrides(args, run_dir))
        mlp = MlpConfig.get_from_yaml()
        experiment = Experiment(task=task, algorithm_config=algorithm_config(algo), model_config=mlp,
                                critic_model_config=mlp, seed=seed, config=cfg, callbacks=[evaluator])
        frames_before = 0
    experiment.run()
    wall = time.time() - start
    final = evaluator_row(experiment, eval_kwargs, args)
    append_curve_row(curve, final)
    rows = read_curve(curve)
    best = min(rows, key=lambda r: r["rms_error"] if math.isfinite(r["rms_error"]) else math.inf)
    result = {
        "rung": rung, "task": f"auv_formation/{RUNGS[rung]}", "algorithm": algo, "seed": seed,
        "frames_budget": args.frames, "frames": int(experiment.total_frames),
        "wall_s": float(experiment.total_time), "session_wall_s": wall,
        "frames_per_s": (experiment.total_frames - frames_before) / wall,
        "final_rms_error": final["rms_error"], "final_return": final["return"],
        "best_rms_error": best["rms_error"], "best_frames": best["frames"],
        "selection_seeds": args.select_seeds, "train_horizon": args.train_horizon,
        "eval_horizon": LEADERBOARD_HORIZON, "config": {k: v for k, v in vars(args).items() if k != "out"},
        "load": os.getloadavg(),
    }
    write_atomic(run_dir / "result.json", json.dumps(result, indent=2, default=str))
    return result


def evaluator_row(experiment: Any, eval_kwargs: dict[str, Any], args: argparse.Namespace) -> dict[str, Any]:
    from auv_formation_env.benchmarl.evaluation import evaluate_policy

    row = evaluate_policy(experiment.policy, eval_kwargs, args.select_seeds, LEADERBOARD_HORIZON)
    return {"frames": int(experiment.total_frames), "wall_s": float(experiment.total_time), **row}


# ---------------------------------------------------------------------------------------------- export
def finished_runs(out: Path) -> dict[str, dict[str, list[dict[str, Any]]]]:
    """``{rung: {algo: [result.json of each finished seed]}}`` (read only)."""
    table: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for result in sorted(out.glob("*/*/seed_*/result.json")):
        r = json.loads(result.read_text())
        table.setdefault(r["rung"], {}).setdefault(r["algorithm"], []).append(r)
    return table


def export_name(algo: str, rung: str) -> str:
    """``benchmarl_<algo>`` on the default rung, ``benchmarl_<algo>_<rung>`` on the others."""
    return f"benchmarl_{algo}" if rung == "default" else f"benchmarl_{algo}_{rung}"


def final_rms(run_dir: Path) -> float:
    """The last row's RMS metric of a run's ``curve.csv`` (evaluated after all training), inf if not finite."""
    rows = read_curve(run_dir / "curve.csv")
    value = rows[-1]["rms_error"] if rows else math.nan
    return value if math.isfinite(value) else math.inf


def export_card(out: Path, best: dict[str, Any], runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The card of the exported run ``best`` among ``runs`` (the seeds of one rung and algorithm)."""
    rung, algo, seed = best["rung"], best["algorithm"], best["seed"]
    run_dir = out / rung / algo / f"seed_{seed}"
    c = best["config"]
    command = (f"python scripts/marl_ladder.py --rungs {rung} --seeds {' '.join(str(r['seed']) for r in runs)} "
               f"--frames {best['frames_budget']} --frames-per-batch {c['frames_per_batch']} --n-envs {c['n_envs']} "
               f"--off-policy-steps {c['off_policy_steps']} --eval-every {c['eval_every']} --select-seeds "
               f"{best['selection_seeds']} --train-horizon {best['train_horizon']}")
    return {
        "name": export_name(algo, rung),
        "budget": {"frames": int(best["frames"]), "wall_s": round(float(best["wall_s"]), 1),
                   "frames_per_s": round(float(best["frames_per_s"]), 1),
                   "note": "frames: env steps of one copy (BenchMARL's count); wall_s: BenchMARL's training time of "
                           f"the run on a shared 2-core machine (load {', '.join(f'{x:.1f}' for x in best['load'])})"},
        "seeds": sorted(int(r["seed"]) for r in runs),
        "selection_seeds": [SELECTION_SEED_BASE + k for k in range(int(best["selection_seeds"]))],
        "curve": read_curve(run_dir / "curve.csv"),
        "extras": {
            "task": best["task"], "rung": rung, "run_seed": seed,
            "selected": "the seed with the lowest final RMS metric on the selection seeds (curve.csv's last row, "
                        "after all training) among the rung's seeds; its last checkpoint",
            "final_rms_error_per_seed": {str(r["seed"]): final_rms(out / rung / algo / f"seed_{r['seed']}")
                                         for r in runs},
            "final_rms_error": best["final_rms_error"], "final_return": best["final_return"],
            "selection_rms": final_rms(run_dir),  # this policy's mean RMS metric on the selection seeds
            "eval_horizon": best["eval_horizon"], "train_horizon": best["train_horizon"],
            "curve_fields": "frames; wall_s; return (mean episode return); rms_error, rms_error_median (m, the "
                            "leaderboard's metric): on the selection seeds, deterministic actions",
            "command": command, "model": "BenchMARL's MLP yaml (256 x 256 tanh), shared parameters",
        },
    }


def export_best(out: Path, folder: Path) -> list[Path]:
    """Per rung and algorithm, export the finished run with the lowest final RMS metric on the selection seeds
    (its last checkpoint) with ``agents.torchrl_policy`` into ``folder`` as ``benchmarl_<algo>[_<rung>].pt``
    (+ ``.json``, the card, with a held-out evaluation on the SB3 cards' seeds 20000-20009 against zero and tuned
    PD in ``extras.held_out``; + ``.png``, its curve). Reads ``out``, writes nothing there."""
    from auv_formation_env.agents.make_checkpoints import CARD_SEEDS
    from auv_formation_env.agents.mlp_policy import evaluate_export, load_mlp_policy, plot_curve
    from auv_formation_env.agents.torchrl_policy import export_benchmarl_checkpoint

    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for rung, algos in finished_runs(out).items():
        for algo, runs in algos.items():
            if algo not in ALGORITHMS:  # another trainer's runs in the same tree (agents.es): it exports its own
                continue
            best = min(runs, key=lambda r: final_rms(out / rung / algo / f"seed_{r['seed']}"))
            ckpt = latest_checkpoint(out / rung / algo / f"seed_{best['seed']}")
            if ckpt is None:
                print(f"[ladder] {rung}/{algo}/seed_{best['seed']}: no checkpoint, not exported", flush=True)
                continue
            target, card = folder / f"{export_name(algo, rung)}.pt", export_card(out, best, runs)
            path = export_benchmarl_checkpoint(ckpt, target, card)
            card["extras"]["held_out"] = evaluate_export(load_mlp_policy(path), CARD_SEEDS)  # seen by no selection
            path = export_benchmarl_checkpoint(ckpt, target, card)
            plot_curve(path)
            written.append(path)
    return written


# ---------------------------------------------------------------------------------------------- CLI
def parse(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path("/work/marl_runs"))
    p.add_argument("--algorithms", nargs="+", default=list(ALGORITHMS), choices=ALGORITHMS)
    p.add_argument("--rungs", nargs="+", default=["default"], choices=list(RUNGS))
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--frames", type=int, default=150_000, help="frame budget per run (the same for every algorithm)")
    p.add_argument("--frames-per-batch", type=int, default=6000)
    p.add_argument("--n-envs", type=int, default=20, help="copies in the batched training env")
    p.add_argument("--off-policy-steps", type=int, default=1000, help="optimizer steps per batch (MASAC, MADDPG)")
    p.add_argument("--train-horizon", type=int, default=300, help="training episode length (steps)")
    p.add_argument("--eval-every", type=int, default=30_000, help="frames between selection evaluations")
    p.add_argument("--select-seeds", type=int, default=8)
    p.add_argument("--extend", action="store_true", help="also rerun finished runs (with a larger --frames)")
    p.add_argument("--summary", action="store_true", help="only write the summary of the finished runs")
    p.add_argument("--export", type=Path, default=None,
                   help="only export the best run per rung and algorithm into this folder (agents/checkpoints ships "
                        "them); reads --out, writes nothing there")
    args = p.parse_args(argv)
    if args.eval_every % args.frames_per_batch or args.frames_per_batch % (args.n_envs):
        p.error("--eval-every must be a multiple of --frames-per-batch, and that one of --n-envs")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if not args.summary and args.export is None:
        for rung in args.rungs:
            for seed in args.seeds:  # every algorithm gets its seed s before any gets s + 1
                for algo in args.algorithms:
                    result = run_one(args, rung, algo, seed)
                    if result is not None:
                        print(f"[ladder] done {rung}/{algo}/seed_{seed}: rms {result['final_rms_error']:.3f} m, "
                              f"{result['frames_per_s']:.0f} frames/s", flush=True)
                    summarise(args.out)
    if args.export is None or args.summary:
        summarise(args.out)
        print((args.out / "summary.md").read_text())
    if args.export is not None:
        for path in export_best(args.out, args.export):
            print(f"[ladder] exported {path} ({path.stat().st_size} bytes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
