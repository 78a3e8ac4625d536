"""Produce a shipped checkpoint: train, copy the best model into ``agents/checkpoints/``, write its card.

``python -m auv_formation_env.agents.make_checkpoints NAME [train flags...]`` runs ``agents.train`` with the
flags, copies the
run's ``best.zip`` (best on the training evaluation seeds 10000-10009) to ``agents/checkpoints/NAME.zip``
and its ``curve.png`` to ``NAME.png``, and writes ``NAME.json``: the command, steps, wall time, machine and
the evaluation on 10 *held-out* fixed seeds (:data:`CARD_SEEDS`, or a later block of 10 when those chose the
run: a card's ``run_selection_seeds``) of the checkpoint vs zero action, uniform
random action and the base / reference controller, on the evaluation scenario (its default horizon).
``python -m auv_formation_env.agents.make_checkpoints --card NAME`` only re-evaluates an existing checkpoint.
``python -m auv_formation_env.agents.make_checkpoints NAME --from-run RUN_DIR`` ships the checkpoint that
``agents.selection``
chose in a finished run (``RUN_DIR/selection.json``: on the leaderboard's metric and its own seeds 40000+,
recorded as the card's ``run_selection_seeds``), with the run's command, curve, wall time and evaluations.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

from . import CHECKPOINT_DIR

CARD_SEEDS = tuple(range(20_000, 20_010))


def leaderboard_seeds() -> dict[str, list[int]]:
    """The seeds of every leaderboard scenario (default and quick sets), to show they are disjoint."""
    from auv_formation_env.leaderboard.scenarios import LEADERBOARD_SCENARIOS, QUICK_SEEDS

    out = {name: [int(x) for x in s.seeds] for name, s in LEADERBOARD_SCENARIOS.items()}
    out["quick"] = sorted({int(x) for s in LEADERBOARD_SCENARIOS.values() for x in s.seeds[:QUICK_SEEDS]})
    return out


def selection_seeds(card: dict) -> list[int]:
    """Every seed that chose this checkpoint: the training evaluations (best.zip) and, for a run picked among
    several by their scores, the seeds of that comparison (the card's ``run_selection_seeds``)."""
    from .evaluate import DEFAULT_EVAL_SEEDS

    return sorted({*DEFAULT_EVAL_SEEDS, *(int(x) for x in card.get("run_selection_seeds", ()))})


def report_seeds(card: dict) -> tuple[int, ...]:
    """:data:`CARD_SEEDS`, or the first block ``CARD_SEEDS + 10000 k`` disjoint from the card's selection
    seeds and from the leaderboard's."""
    taken = set(selection_seeds(card)) | {x for v in leaderboard_seeds().values() for x in v}
    k = 0
    while taken & {s + 10_000 * k for s in CARD_SEEDS}:
        k += 1
    return tuple(s + 10_000 * k for s in CARD_SEEDS)


def seed_provenance(card: dict, reported: tuple[int, ...]) -> dict:
    """Which seeds selected the checkpoint, which ones the card reports, and the leaderboard's: three
    disjoint sets (``tests/test_cards.py`` asserts it)."""
    lb = leaderboard_seeds()
    sel, rep = set(selection_seeds(card)), set(reported)
    every_lb = {x for v in lb.values() for x in v}
    run_sel = card.get("run_selection_seeds")
    return {
        "selection": selection_seeds(card),
        "selection_use": "the training evaluations (best mean return on 10000-10009)"
                         + (f"; {card.get('run_selection_use', 'the run was picked among several')} on "
                            f"{run_sel[0]}-{run_sel[-1]}" if run_sel else ""),
        "reported": list(reported),
        "reported_use": "this card's evaluation section (seen by neither training nor selection)",
        "leaderboard": lb,
        "disjoint": not (sel & rep or sel & every_lb or rep & every_lb),
    }


def _baseline_names() -> tuple[str, ...]:
    try:
        from auv_formation_env import baselines

        return tuple(baselines.REGISTRY)
    except (ImportError, AttributeError):
        return ()


def write_card(name: str, extra: dict | None = None, compare: tuple[str, ...] | None = None) -> dict:
    """Evaluate checkpoint ``name`` on its report seeds (:func:`report_seeds`: :data:`CARD_SEEDS` unless they
    chose the checkpoint) against zero, random and ``compare`` (default: every baseline controller) and write
    ``NAME.json`` (keeping the keys of ``extra`` and of an existing card)."""
    import torch

    from .common import machine_description
    from .evaluate import evaluate_checkpoint, evaluate_named
    from .sb3_policy import env_config_from_meta, load_model

    torch.set_num_threads(1)
    path = CHECKPOINT_DIR / f"{name}.zip"
    model, meta = load_model(path)
    config = env_config_from_meta(meta)
    res = meta.get("residual")
    card_path = CHECKPOINT_DIR / f"{name}.json"
    card = json.loads(card_path.read_text()) if card_path.exists() else {}
    card.update(extra or {})
    seeds = report_seeds(card)
    t0 = time.perf_counter()
    ev = {"checkpoint": evaluate_checkpoint(model, meta, config, seeds)}
    compare = _baseline_names() if compare is None else compare
    names = ["zero", "random"] + sorted({*compare, *([res["base"]] if res else [])})
    for other in names:
        try:
            ev[other] = evaluate_named(other, config, seeds)
        except (ImportError, ValueError) as exc:
            ev[other] = {"error": str(exc)}
    card.update({
        "name": name,
        "file": path.name,
        "size_bytes": path.stat().st_size,
        "algo": meta["algo"],
        "env": meta.get("env"),
        "train_env": meta.get("train_env"),
        "residual": res,
        "net_arch": meta.get("net_arch"),
        "steps": meta.get("steps"),
        "seeds": seed_provenance(card, seeds),
        "evaluation": {
            "seeds": list(seeds),
            "metric": f"mean over the {len(seeds)} seeds of the episode return (sum over steps of the agents' mean "
                      "reward), deterministic policy, evaluation scenario at its own horizon",
            "mean_return": {k: (round(v["mean_return"], 2) if "mean_return" in v else None) for k, v in ev.items()},
            "std_return": {k: (round(v["std_return"], 2) if "std_return" in v else None) for k, v in ev.items()},
            "returns_per_seed": {k: v.get("returns") for k, v in ev.items()},
            "mean_pos_error_m": {k: round(v.get("mean_pos_error_m", float("nan")), 3) for k, v in ev.items()},
            "terminated_fraction": {k: v.get("terminated_fraction") for k, v in ev.items()},
            "reward_terms": {k: {t: round(x, 2) for t, x in v.get("reward_terms", {}).items()} for k, v in ev.items()},
            "eval_wall_s": round(time.perf_counter() - t0, 1),
            "machine": machine_description(1),
        },
    })
    card_path.write_text(json.dumps(card, indent=1))
    return card


USAGE = ("usage: python -m auv_formation_env.agents.make_checkpoints NAME [agents.train flags ...] | --card NAME | "
         "NAME --from-run RUN_DIR")


def _fail(message: str) -> None:
    """One line on stderr and exit status 2 (a mistake in the arguments)."""
    print(f"make_checkpoints: error: {message}", file=sys.stderr)
    raise SystemExit(2)


def ship_selected(name: str, run_dir: Path) -> dict:
    """Copy the checkpoint ``agents.selection`` chose in ``run_dir`` to ``agents/checkpoints/NAME.zip`` (with the
    run's curve) and write its card: command, steps, wall time, the selection and the held-out evaluation."""
    sel_path, summary_path = run_dir / "selection.json", run_dir / "summary.json"
    for p in (sel_path, summary_path):
        if not p.is_file():
            _fail(f"{str(p)!r} is missing (run agents.train to the end, then agents.selection)")
    selection, summary = json.loads(sel_path.read_text()), json.loads(summary_path.read_text())
    cfg = json.loads((run_dir / "config.json").read_text())["train_config"]
    src = Path(selection["selected"])
    CHECKPOINT_DIR.mkdir(exist_ok=True)
    shutil.copyfile(src, CHECKPOINT_DIR / f"{name}.zip")
    if (run_dir / "curve.png").exists():
        shutil.copyfile(run_dir / "curve.png", CHECKPOINT_DIR / f"{name}.png")
    evaluations = json.loads((run_dir / "evaluations.json").read_text())
    flags = [f"--{k.replace('_', '-')} {v}" for k, v in cfg.items() if v is not None and k not in ("out", "run_name")]
    chosen = selection["candidates"][str(src)]
    extra = {
        "command": "python -m auv_formation_env.agents.train " + " ".join(flags),
        "produced_by": f"python -m auv_formation_env.agents.selection {run_dir.name}; "
                       f"python -m auv_formation_env.agents.make_checkpoints {name} --from-run {run_dir.name}",
        "total_steps": summary["steps"],
        "interrupted": summary["interrupted"],
        "selected": f"{src.name} of the run, by agents.selection: lowest geometric mean of rms_error / "
                    f"{selection['reference']}'s over the non-deterministic leaderboard scenarios "
                    f"(score {chosen['score']:.3f}; {len(selection['candidates'])} candidates)",
        "selection_scores": {Path(k).name: round(v["score"], 4) for k, v in selection["candidates"].items()},
        "run_selection_seeds": selection["seeds"],
        "run_selection_use": "the checkpoint was picked among the run's by agents.selection",
        "train_wall_s": summary["wall_s"],
        "train_steps_per_s": summary["steps_per_s"],
        "machine": summary["machine"],
        "training_evaluations": [{"timesteps": h["timesteps"], "mean_return": round(h["mean_return"], 2)}
                                 for h in evaluations["history"]],
        "training_baseline": {"name": cfg["eval_baseline"], "mean_return": evaluations["baseline"]
                              and round(evaluations["baseline"]["mean_return"], 2)},
    }
    return write_card(name, extra)


def _check_name(name: str) -> str:
    if not name.isidentifier():
        raise SystemExit(f"checkpoint NAME must be an identifier (letters, digits, _), got {name!r}\n{USAGE}")
    return name


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__ + "\n" + USAGE)
        return 0 if argv else 2
    if argv[0] == "--card":
        if len(argv) != 2:
            raise SystemExit(USAGE)
        card = write_card(_check_name(argv[1]))
        print(json.dumps(card["evaluation"]["mean_return"], indent=1))
        return 0
    name, flags = _check_name(argv[0]), argv[1:]
    if flags[:1] == ["--from-run"]:
        if len(flags) != 2:
            raise SystemExit(USAGE)
        card = ship_selected(name, Path(flags[1]))
        print(json.dumps(card["evaluation"]["mean_return"], indent=1))
        return 0
    from .common import machine_description
    from .train import parse_args, train

    cfg = parse_args(flags)
    result = train(cfg)
    src = result.best_path or result.final_path
    CHECKPOINT_DIR.mkdir(exist_ok=True)
    shutil.copyfile(src, CHECKPOINT_DIR / f"{name}.zip")
    if (result.run_dir / "curve.png").exists():
        shutil.copyfile(result.run_dir / "curve.png", CHECKPOINT_DIR / f"{name}.png")
    summary = json.loads((result.run_dir / "summary.json").read_text())
    base_eval = summary["baseline_eval"]
    extra = {
        "command": "python -m auv_formation_env.agents.train " + " ".join(flags),
        "produced_by": "python -m auv_formation_env.agents.make_checkpoints " + " ".join(argv),
        "total_steps": result.steps,
        "interrupted": result.interrupted,
        "selected": "best.zip (best mean return on the training evaluation seeds 10000-10009)"
        if result.best_path else "final.zip",
        "train_wall_s": round(result.wall_s, 1),
        "train_steps_per_s": summary["steps_per_s"],
        "machine": machine_description(cfg.threads),
        "training_evaluations": [
            {"timesteps": h["timesteps"], "mean_return": round(h["mean_return"], 2)} for h in result.evaluations
        ],
        "training_baseline": {"name": cfg.eval_baseline,
                              "mean_return": base_eval and round(base_eval["mean_return"], 2)},
    }
    card = write_card(name, extra)
    print(json.dumps(card["evaluation"]["mean_return"], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
