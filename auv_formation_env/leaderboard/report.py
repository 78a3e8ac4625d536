"""Leaderboard outputs from the episode records: summary, Markdown, CSV and PNG plots."""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from .metrics import METRICS, aggregate, mean_rank, rank_table
from .scenarios import Scenario

__all__ = ["TABLE_METRICS", "summarize", "to_markdown", "write_csv", "write_plots"]

#: columns of the per-scenario tables
TABLE_METRICS = (
    "rms_error", "t_conv", "conv_frac", "final_error", "formation_error", "consensus_error", "energy",
    "chattering", "saturation", "collision_steps", "completion", "return", "wall_time_per_step",
)
BAR_METRICS = ("rms_error", "t_conv", "final_error", "formation_error", "energy", "chattering", "saturation",
               "return")


def summarize(
    records: Sequence[dict],
    scenarios: Sequence[Scenario],
    policies: Sequence[str],
    primary: str = "rms_error",
    skipped_sources: Sequence[str] = (),
) -> dict[str, Any]:
    """Aggregate the records per (scenario, policy), rank on ``primary``, and collect skip reasons."""
    if primary not in METRICS:
        raise ValueError(f"unknown primary metric {primary!r}; allowed: {', '.join(METRICS)}")
    cells: dict[str, dict[str, dict]] = {}
    for s in scenarios:
        row = {}
        for p in policies:
            recs = [r for r in records if r["scenario"] == s.name and r["policy"] == p]
            ok = [r for r in recs if r["status"] == "ok"]
            status = "ok" if ok else ("missing" if not recs else recs[0]["status"])
            reasons = sorted({r.get("reason", "") for r in recs if r["status"] != "ok"})
            flat = [{**r["metrics"], **r.get("timing", {})} for r in ok]
            row[p] = {
                "status": status,
                "n_ok": len(ok),
                "n": len(recs),
                "reasons": reasons,
                "agg": aggregate(flat) if ok else {},
            }
        cells[s.name] = row
    lower = METRICS[primary][2]
    scores = {
        s: {p: (c["agg"][primary]["mean"] if c["agg"] else None) for p, c in row.items()} for s, row in cells.items()
    }
    ranks = rank_table(scores, lower_is_better=lower)
    mr = mean_rank(ranks)
    order = sorted(policies, key=lambda p: (mr.get(p, math.inf), policies.index(p)))
    return {
        "primary": primary,
        "scenarios": [s.name for s in scenarios],
        "scenario_info": {s.name: {"horizon": s.horizon, "horizon_s": s.horizon_s, "seeds": list(s.seeds),
                                   "description": s.description} for s in scenarios},
        "policies": order,
        "cells": cells,
        "ranks": ranks,
        "mean_rank": mr,
        "skipped_sources": list(skipped_sources),
    }


# ---------------------------------------------------------------------------------------------------
# formatting


def _fmt(x: float | None) -> str:
    if x is None or not np.isfinite(x):
        return "-"
    ax = abs(x)
    if ax != 0 and (ax >= 1e5 or ax < 1e-3):
        return f"{x:.2e}"
    if ax >= 100:
        return f"{x:.0f}"
    if ax >= 10:
        return f"{x:.1f}"
    return f"{x:.3g}" if ax < 1 else f"{x:.2f}"


def _cell(agg: dict, metric: str, ci: bool = True) -> str:
    a = agg.get(metric)
    if not a or a["n"] == 0:
        return "-"
    if not ci or a["n"] < 2 or a["low"] == a["high"]:
        return _fmt(a["mean"])
    return f"{_fmt(a['mean'])} [{_fmt(a['low'])}, {_fmt(a['high'])}]"


def _status_cell(c: dict) -> str | None:
    if c["status"] == "ok":
        return None
    return {"skipped": "skipped", "error": "error", "missing": "not run"}.get(c["status"], c["status"])


def to_markdown(summary: dict, per_scenario: bool = True) -> str:
    """The leaderboard as Markdown: summary ranks, then one table per scenario, then what was skipped."""
    prim = summary["primary"]
    label, unit, lower = METRICS[prim]
    scen = summary["scenarios"]
    lines = [
        "# AUV formation leaderboard",
        "",
        f"Primary metric: **{prim}** ({label}, {unit}; {'lower' if lower else 'higher'} is better), mean over "
        "seeds [95 % bootstrap CI]. Rank per scenario on the primary metric's mean; a policy that was skipped "
        "or failed in a scenario ranks last there; *mean rank* averages over the scenarios.",
        "",
        "| # | policy | mean rank | " + " | ".join(scen) + " |",
        "|---|---|---|" + "---|" * len(scen),
    ]
    for i, p in enumerate(summary["policies"], 1):
        row = [str(i), f"`{p}`", f"{summary['mean_rank'][p]:.2f}"]
        for s in scen:
            c = summary["cells"][s][p]
            row.append(_status_cell(c) or _cell(c["agg"], prim))
        lines.append("| " + " | ".join(row) + " |")
    lines.append("")
    if per_scenario:
        for s in scen:
            info = summary["scenario_info"][s]
            lines += [
                f"## {s}",
                "",
                f"{info['description']}. Horizon {info['horizon']} steps ({info['horizon_s']:g} s), "
                f"seeds {info['seeds']}.",
                "",
                "| policy | " + " | ".join(f"{m} ({METRICS[m][1]})" for m in TABLE_METRICS) + " |",
                "|---|" + "---|" * len(TABLE_METRICS),
            ]
            ranked = sorted(summary["policies"], key=lambda p, s=s: summary["ranks"][s].get(p, math.inf))
            for p in ranked:
                c = summary["cells"][s][p]
                st = _status_cell(c)
                if st:
                    lines.append(f"| `{p}` | {st} |" + " |" * (len(TABLE_METRICS) - 1))
                else:
                    lines.append(f"| `{p}` | " + " | ".join(_cell(c["agg"], m) for m in TABLE_METRICS) + " |")
            lines.append("")
    skipped = [
        (s, p, c) for s in scen for p in summary["policies"]
        if (c := summary["cells"][s][p])["status"] != "ok"
    ]
    if skipped or summary["skipped_sources"]:
        lines += ["## Skipped", ""]
        for why in summary["skipped_sources"]:
            lines.append(f"* {why}")
        for s, p, c in skipped:
            reason = "; ".join(r for r in c["reasons"] if r) or c["status"]
            lines.append(f"* `{p}` on `{s}` ({c['status']}): {reason}")
        lines.append("")
    return "\n".join(lines)


def summary_markdown(summary: dict) -> str:
    """Just the ranking table (what the CLI prints)."""
    return to_markdown(summary, per_scenario=False)


def write_csv(summary: dict, path: str) -> None:
    """Long format: scenario, policy, status, n_ok, rank, metric, mean, ci_low, ci_high, n (atomic write)."""
    tmp = path + ".tmp"
    with open(tmp, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["scenario", "policy", "status", "n_episodes_ok", "rank", "mean_rank", "metric", "mean",
                    "ci_low", "ci_high", "n"])
        for s in summary["scenarios"]:
            for p in summary["policies"]:
                c = summary["cells"][s][p]
                base = [s, p, c["status"], c["n_ok"], summary["ranks"][s][p], f"{summary['mean_rank'][p]:.4f}"]
                if not c["agg"]:
                    w.writerow(base + ["", "", "", "", 0])
                    continue
                for m, a in c["agg"].items():
                    w.writerow(base + [m] + [("" if not np.isfinite(a[k]) else repr(a[k]))
                                             for k in ("mean", "low", "high")] + [a["n"]])
    os.replace(tmp, path)


# ---------------------------------------------------------------------------------------------------
# plots


def write_plots(summary: dict, out_dir: str, records: Sequence[dict], top: int = 3) -> list[str]:
    """Per scenario: metric bars with CI (``bars_<scenario>.png``) and the x-y trajectories of the ``top``
    ranked policies whose first-seed episode ran its full horizon (``traj_<scenario>.png``). Returns the
    written paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .runner import trajectory_path

    plot_dir = os.path.join(out_dir, "plots")
    os.makedirs(plot_dir, exist_ok=True)
    written = []
    for s in summary["scenarios"]:
        row = summary["cells"][s]
        pols = [p for p in sorted(summary["policies"], key=lambda p, s=s: summary["ranks"][s][p])
                if row[p]["status"] == "ok"]
        if not pols:
            continue
        fig, axes = plt.subplots(2, 4, figsize=(16, 2.0 + 0.35 * len(pols) * 2), squeeze=False)
        for ax, m in zip(axes.ravel(), BAR_METRICS, strict=False):
            means = np.array([row[p]["agg"][m]["mean"] for p in pols], dtype=float)
            lo = np.array([row[p]["agg"][m]["low"] for p in pols], dtype=float)
            hi = np.array([row[p]["agg"][m]["high"] for p in pols], dtype=float)
            y = np.arange(len(pols))
            err = np.vstack([np.nan_to_num(means - lo), np.nan_to_num(hi - means)])
            ax.barh(y, np.nan_to_num(means), xerr=np.abs(err), color="tab:blue", alpha=0.7, capsize=2)
            ax.set_yticks(y, pols, fontsize=7)
            ax.invert_yaxis()
            positive = means[np.isfinite(means)]
            if positive.size and np.all(positive > 0) and positive.max() / max(positive.min(), 1e-12) > 1e3:
                ax.set_xscale("log")
            ax.set_title(f"{m} ({METRICS[m][1]})", fontsize=9)
            ax.tick_params(axis="x", labelsize=7)
        written.append(_save_figure(fig, os.path.join(plot_dir, f"bars_{s}.png"),
                                    f"{s}: mean over seeds, 95 % bootstrap CI"))

        best = []
        for p in pols:
            recs = sorted((r for r in records if r["scenario"] == s and r["policy"] == p and r["status"] == "ok"
                           and (r["metrics"].get("completion") or 0.0) >= 1.0),  # no diverged / crashed runs
                          key=lambda r: r["seed"])
            if recs and os.path.exists(trajectory_path(out_dir, recs[0]["key"])):
                best.append((p, recs[0]))
            if len(best) == top:
                break
        if not best:
            continue
        fig, axes = plt.subplots(1, len(best), figsize=(4.2 * len(best), 4.2), squeeze=False)
        for ax, (p, rec) in zip(axes[0], best, strict=True):
            with np.load(trajectory_path(out_dir, rec["key"])) as z:
                xy, xy_d = z["xy"], z["xy_d"]
            for i in range(xy.shape[1]):
                ax.plot(xy_d[:, i, 0], xy_d[:, i, 1], "--", lw=0.8, color="0.6")
                ax.plot(xy[:, i, 0], xy[:, i, 1], lw=1.0)
                ax.plot(xy[0, i, 0], xy[0, i, 1], "o", ms=3, color="k")
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_title(f"{p} (seed {rec['seed']})", fontsize=9)
            ax.tick_params(labelsize=7)
        written.append(_save_figure(fig, os.path.join(plot_dir, f"traj_{s}.png"),
                                    f"{s}: trajectories of the top {len(best)} (dashed: slots)"))
    return written


def _save_figure(fig, path: str, title: str) -> str:
    """Title, lay out, write (80 dpi) and release a figure; returns its path."""
    import matplotlib.pyplot as plt

    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
