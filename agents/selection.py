"""Pick a checkpoint on the leaderboard's own metric, on seeds the leaderboard and the cards never use.

``python -m auv_formation_env.agents.selection RUN_DIR_OR_ZIP [...] [--reference pd:tuned] [--seeds 2] [--out FILE]``
plays every
candidate (each ``*.zip`` of a run's ``checkpoints/`` folder, its ``best.zip`` and ``final.zip``, or the
files given) and the reference controller on the leaderboard scenarios that are not deterministic, each with
:func:`selection_seeds` (40000 + 100 s + i for the s-th scenario: disjoint from the leaderboard's seeds, the
training evaluations' 10000-10009 and the cards' 20000+ blocks). The score of a candidate is the geometric
mean over those scenarios of its primary metric (``rms_error``, m) divided by the reference's; a skipped
or failed episode scores infinity. The deterministic scenarios (the paper presets, one episode whatever the
seed) are left out: selecting on them would select on the episode the leaderboard reports.

Writes ``FILE`` (default ``RUN_DIR/selection.json``) as it goes, atomically after each candidate, and skips
the candidates already in it when rerun (resume).
"""

from __future__ import annotations

import json
import math
import os
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from auv_formation_env.errors import ArgumentParser, UserError, run_cli

__all__ = ["SELECTION_BASE", "candidates", "main", "score", "selection_scenarios", "selection_seeds"]

SELECTION_BASE = 40_000
PRIMARY = "rms_error"


def selection_scenarios() -> list[Any]:
    """The leaderboard scenarios a checkpoint is selected on (all but the deterministic ones)."""
    from auv_formation_env.leaderboard.scenarios import LEADERBOARD_SCENARIOS

    return [s for s in LEADERBOARD_SCENARIOS.values() if "deterministic" not in s.tags]


def selection_seeds(index: int, n: int) -> tuple[int, ...]:
    """Seeds of the ``index``-th scenario of the leaderboard's list."""
    return tuple(SELECTION_BASE + 100 * index + i for i in range(n))


def all_selection_seeds(n: int) -> list[int]:
    """Every seed a selection with ``n`` seeds per scenario plays (for a card's provenance)."""
    from auv_formation_env.leaderboard.scenarios import LEADERBOARD_SCENARIOS

    names = list(LEADERBOARD_SCENARIOS)
    return sorted(x for s in selection_scenarios() for x in selection_seeds(names.index(s.name), n))


def candidates(paths: Sequence[str]) -> list[Path]:
    """The checkpoint files named by ``paths`` (files, or run folders: their checkpoints, best and final)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted((p / "checkpoints").glob("*.zip"), key=_step_of)
            found += [p / n for n in ("best.zip", "final.zip", "interrupted.zip") if (p / n).is_file()]
            if not found:
                raise UserError(f"{str(p)!r} holds no checkpoint (checkpoints/*.zip, best.zip, final.zip)")
            out += found
        elif p.is_file():
            out.append(p)
        else:
            raise UserError(f"no checkpoint file or run folder at {str(p)!r}")
    return out


def _step_of(path: Path) -> int:
    digits = "".join(c for c in path.stem if c.isdigit())
    return int(digits) if digits else -1


def evaluate(policy: str, n_seeds: int) -> dict[str, list[float | None]]:
    """``{scenario: [primary metric per seed]}`` of ``policy`` (None where skipped or failed)."""
    from auv_formation_env.leaderboard.episode import run_episode
    from auv_formation_env.leaderboard.scenarios import LEADERBOARD_SCENARIOS

    names = list(LEADERBOARD_SCENARIOS)
    out: dict[str, list[float | None]] = {}
    for scen in selection_scenarios():
        vals = []
        for seed in selection_seeds(names.index(scen.name), n_seeds):
            rec, _ = run_episode(policy, scen, seed)
            vals.append(rec["metrics"].get(PRIMARY) if rec["status"] == "ok" else None)
        out[scen.name] = vals
    return out


def score(values: dict[str, list[float | None]], reference: dict[str, list[float | None]]) -> float:
    """Geometric mean over scenarios of mean(candidate) / mean(reference) (lower is better)."""
    logs = []
    for name, vals in values.items():
        if any(v is None or not math.isfinite(v) for v in vals):
            return math.inf
        ref = [v for v in reference[name] if v is not None]
        logs.append(math.log(max(sum(vals) / len(vals), 1e-12) / max(sum(ref) / len(ref), 1e-12)))
    return math.exp(sum(logs) / len(logs))


def _write(path: Path, data: dict) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(data, f, indent=1)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def main(argv: Sequence[str] | None = None) -> int:
    """Exit status 0; 2 with one line on stderr for a mistake in the arguments."""
    return run_cli("python -m auv_formation_env.agents.selection", _main, argv)


def _main(argv: Sequence[str]) -> int:
    parser = ArgumentParser(prog="python -m auv_formation_env.agents.selection",
                            description=__doc__.split("\n\n")[0])
    parser.add_argument("paths", nargs="+", help="run folders or checkpoint files")
    parser.add_argument("--reference", default="pd:tuned", help="the controller scores are relative to")
    parser.add_argument("--seeds", type=int, default=2, help="seeds per scenario")
    parser.add_argument("--out", default=None, help="selection file (default RUN_DIR/selection.json)")
    args = parser.parse_args(argv)
    if args.seeds < 1:
        raise UserError(f"--seeds must be >= 1, got {args.seeds}")
    import torch

    torch.set_num_threads(1)
    files = candidates(args.paths)
    out = Path(args.out) if args.out else (Path(args.paths[0]) if Path(args.paths[0]).is_dir()
                                           else Path(args.paths[0]).parent) / "selection.json"
    data = json.loads(out.read_text()) if out.is_file() else {}
    if data.get("reference") != args.reference or data.get("seeds_per_scenario") != args.seeds:
        data = {"reference": args.reference, "seeds_per_scenario": args.seeds, "metric": PRIMARY,
                "seeds": all_selection_seeds(args.seeds), "candidates": {}}
        data["reference_values"] = evaluate(args.reference, args.seeds)
        _write(out, data)
    for f in files:
        if str(f) in data["candidates"]:
            continue
        values = evaluate(str(f), args.seeds)
        data["candidates"][str(f)] = {"values": values, "score": score(values, data["reference_values"])}
        _write(out, data)
        print(f"[select] {f}: score {data['candidates'][str(f)]['score']:.4f}", flush=True)
    best = min(data["candidates"], key=lambda k: data["candidates"][k]["score"])
    data["selected"] = best
    _write(out, data)
    print(f"[select] selected {best} (score {data['candidates'][best]['score']:.4f}; {out})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
