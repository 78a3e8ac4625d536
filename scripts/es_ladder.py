"""The MARL ladder's ES runs, tuned PD's level on the selection seeds, and the algorithm x rung table.

    python scripts/es_ladder.py --out /work/marl_runs --rungs default mid wedge10 --seeds 0 1 2 --iterations 300
    python scripts/es_ladder.py --out /work/marl_runs --table     # docs/marl_results/ladder_table.md

Rungs as ``scripts/marl_ladder.py`` (``default``, ``mid`` = ``currents_lossy``, ``wedge10`` = ``fleet_wedge_10``).
Each ES run (``agents.es``: OpenAI-ES over the batched core, a tanh MLP from scratch) lives in
``OUT/<rung>/es/seed_<s>/`` beside the BenchMARL runs, with a ``curve.csv`` and a ``result.json`` in the
ladder's format (``frames``: env steps of one copy, BenchMARL's count), so ``marl_ladder.py --summary``
aggregates both. ``--table`` also measures tuned PD (``pd:tuned``) on the same selection seeds and horizon
(``OUT/pd_levels.json``) and writes, per rung and algorithm, the IQM over seeds of the final RMS metric with
rliable's 95 % bootstrap CI, and the frames at which the IQM curve over seeds first reaches PD's level.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from agents.es import SELECTION_SEED_BASE, ESConfig, read_curve_csv, train  # noqa: E402
from scripts.marl_ladder import RUNGS, bootstrap_ci, iqm, read_curve, write_atomic, write_curve  # noqa: E402

LEADERBOARD_HORIZON = 600


def run_es(out: Path, rung: str, seed: int, args: argparse.Namespace) -> dict[str, Any]:
    """One ES run of the ladder (resumes), then its curve and result in the ladder's format."""
    run_dir = out / rung / "es" / f"seed_{seed}"
    cfg = ESConfig(scenarios=(RUNGS[rung],), iterations=args.iterations, pairs=args.pairs, episodes=args.episodes,
                   horizon=args.train_horizon, seed=seed, eval_every=args.eval_every,
                   checkpoint_every=args.eval_every, select_seeds=args.select_seeds, eval_horizon=LEADERBOARD_HORIZON)
    summary = train(cfg, run_dir / "es")
    rows = read_curve_csv(run_dir / "es" / "curve.csv")
    curve = [{"frames": r["frames"], "wall_s": r["wall_s"], "return": r.get("select_return", math.nan),
              "rms_error": r["select_rms"], "rms_error_median": math.nan} for r in rows]
    write_curve(run_dir / "curve.csv", curve)
    final, best = curve[-1], min(curve, key=lambda r: r["rms_error"])
    result = {
        "rung": rung, "task": f"auv_formation/{RUNGS[rung]}", "algorithm": "es", "seed": seed,
        "frames_budget": summary["frames"], "frames": summary["frames"], "wall_s": summary["wall_s"],
        "frames_per_s": summary["frames"] / max(summary["wall_s"], 1e-9),
        "final_rms_error": final["rms_error"], "final_return": final["return"],
        "best_rms_error": best["rms_error"], "best_frames": best["frames"],
        "selection_seeds": args.select_seeds, "train_horizon": args.train_horizon,
        "eval_horizon": LEADERBOARD_HORIZON, "config": cfg.as_json(), "load": os.getloadavg(),
    }
    write_atomic(run_dir / "result.json", json.dumps(result, indent=2))
    return result


def pd_levels(out: Path, n_seeds: int) -> dict[str, float]:
    """Tuned PD's mean RMS metric per rung on the selection seeds (cached in ``OUT/pd_levels.json``)."""
    from agents.es import EXTRA_SCENARIOS
    from auv_formation_env.leaderboard.episode import run_episode
    from auv_formation_env.leaderboard.scenarios import LEADERBOARD_SCENARIOS, Scenario

    path = out / "pd_levels.json"
    levels = json.loads(path.read_text()) if path.exists() else {}
    seeds = tuple(SELECTION_SEED_BASE + k for k in range(n_seeds))
    for rung, name in RUNGS.items():
        if rung in levels:
            continue
        if name in LEADERBOARD_SCENARIOS:
            scenario = LEADERBOARD_SCENARIOS[name].with_(seeds=seeds, horizon=LEADERBOARD_HORIZON)
        else:
            scenario = Scenario(name, name, tuple(sorted(EXTRA_SCENARIOS[name].items())), seeds, LEADERBOARD_HORIZON)
        values = [run_episode("pd:tuned", scenario, s)[0]["metrics"]["rms_error"] for s in seeds]
        levels[rung] = float(np.mean(values))
        write_atomic(path, json.dumps(levels, indent=2))
    return levels


def frames_to_level(curves: list[list[dict[str, float]]], level: float) -> float | None:
    """The first evaluation frames at which the IQM over runs of the RMS metric is at or below ``level``."""
    if not curves:
        return None
    n = min(len(c) for c in curves)
    for k in range(n):
        if iqm(np.array([c[k]["rms_error"] for c in curves])) <= level:
            return curves[0][k]["frames"]
    return None


def aggregate(algo_dir: Path, level: float) -> dict[str, Any] | None:
    """One algorithm on one rung over its finished seeds: the IQM of the final RMS metric and its rliable CI, the
    frames at which the IQM curve first reached ``level`` (None: never), the median frames and wall time."""
    results = [json.loads(p.read_text()) for p in sorted(algo_dir.glob("seed_*/result.json"))]
    if not results:
        return None
    final = np.array([r["final_rms_error"] for r in results], dtype=float)
    curves = [read_curve(algo_dir / f"seed_{r['seed']}" / "curve.csv") for r in results]
    return {"seeds": len(results), "iqm": iqm(final), "ci": bootstrap_ci(final),
            "reach": frames_to_level(curves, level), "frames": int(np.median([r["frames"] for r in results])),
            "wall_s": float(np.median([r["wall_s"] for r in results]))}


def aggregates(out: Path, levels: dict[str, float]) -> dict[str, dict[str, dict[str, Any]]]:
    """{rung: {algorithm: :func:`aggregate`}} over every algorithm folder of every rung."""
    found: dict[str, dict[str, dict[str, Any]]] = {}
    for rung in RUNGS:
        for algo_dir in sorted((out / rung).glob("*")):
            agg = aggregate(algo_dir, levels[rung])
            if agg is not None:
                found.setdefault(rung, {})[algo_dir.name] = agg
    return found


def table(out: Path, n_seeds: int) -> str:
    levels = pd_levels(out, n_seeds)
    lines = ["| rung (tuned PD on the selection seeds) | algorithm | seeds | frames per run | wall per run | "
             "final RMS (m) IQM [95 % CI] | frames to PD's level |", "|---|---|---|---|---|---|---|"]
    for rung, algos in aggregates(out, levels).items():
        for algo, a in algos.items():
            (lo, hi), reach = a["ci"], a["reach"]
            lines.append(f"| {rung} ({levels[rung]:.3f} m) | {algo} | {a['seeds']} | {a['frames']:,} | "
                         f"{a['wall_s'] / 60:.0f} min | {a['iqm']:.3g} [{lo:.3g}, {hi:.3g}] | "
                         f"{'never' if reach is None else f'{int(reach):,}'} |")
    text = "\n".join(lines) + "\n"
    write_atomic(out / "ladder_table.md", text)
    return text


def _cells(out: Path, levels: dict[str, float]) -> dict[str, dict[str, str]]:
    """{algorithm: {rung: "IQM [CI]; frames; frames to PD's level"}} over the finished runs."""
    cells: dict[str, dict[str, str]] = {}
    for rung, algos in aggregates(out, levels).items():
        for algo, a in algos.items():
            (lo, hi), reach = a["ci"], a["reach"]
            ci = f" [{lo:.3g}, {hi:.3g}]" if a["seeds"] > 1 else ""
            if a["seeds"] != 3:  # the README's "3 unless noted"
                ci += f" ({a['seeds']} seed{'s' if a['seeds'] > 1 else ''})"
            cells.setdefault(algo, {})[rung] = (
                f"{a['iqm']:.3g}{ci}; {_short(a['frames'])} frames; PD's level: "
                f"{'never' if reach is None else f'at {_short(reach)}'}")
    return cells


def _short(frames: float) -> str:
    return f"{frames / 1e6:.3g}M" if frames >= 1e6 else f"{frames / 1e3:.3g}k"


def matrix(out: Path, n_seeds: int) -> str:
    """The README's algorithm x rung table: per cell the IQM of the final RMS metric (m) [95 % CI], the
    frames per run and the frames at which the IQM curve first reached tuned PD's level on the same seeds."""
    levels = pd_levels(out, n_seeds)
    cells = _cells(out, levels)
    names = {"default": "default", "mid": "mid (currents + lossy)", "wedge10": "10-AUV wedge"}
    head = "| algorithm | " + " | ".join(f"{names[r]}: PD {levels[r]:.3g} m" for r in RUNGS) + " |"
    lines = [head, "|---" * (len(RUNGS) + 1) + "|"]
    for algo in sorted(cells, key=lambda a: (a != "es", a)):
        lines.append(f"| {algo.upper() if algo != 'es' else 'ES (agents.es)'} | "
                     + " | ".join(cells[algo].get(r, "not run") for r in RUNGS) + " |")
    text = "\n".join(lines) + "\n"
    write_atomic(out / "ladder_matrix.md", text)
    return text


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path("/work/marl_runs"))
    p.add_argument("--rungs", nargs="+", default=list(RUNGS), choices=list(RUNGS))
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--iterations", type=int, default=300)
    p.add_argument("--pairs", type=int, default=32)
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--train-horizon", type=int, default=240)
    p.add_argument("--eval-every", type=int, default=25, help="iterations between selection evaluations")
    p.add_argument("--select-seeds", type=int, default=8)
    p.add_argument("--table", action="store_true", help="only write the algorithm x rung tables")
    args = p.parse_args(argv)
    if not args.table:
        for rung in args.rungs:
            for seed in args.seeds:
                r = run_es(args.out, rung, seed, args)
                print(f"[es-ladder] {rung} seed {seed}: final RMS {r['final_rms_error']:.3f} m, "
                      f"{r['frames']:,} frames in {r['wall_s']:.0f} s", flush=True)
    print(table(args.out, args.select_seeds))
    print(matrix(args.out, args.select_seeds))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
