"""Leaderboard outputs from the episode records: summary, Markdown, CSV, PNG plots and the static page
(``leaderboard.html`` is :mod:`.page`)."""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from .metrics import METRICS, aggregate, mean_rank, mean_rank_ci, paired_difference_ci, rank_table
from .registry import policy_family
from .scenarios import Scenario
from .store import trajectory_path

__all__ = ["TABLE_METRICS", "axis_scale", "clear_plots", "format_value", "summarize", "to_markdown", "write_csv",
           "write_plots"]

#: columns of the per-scenario tables
TABLE_METRICS = (
    "rms_error", "t_conv", "conv_frac", "final_error", "formation_error", "consensus_error", "leader_lag", "energy",
    "chattering", "saturation", "collision_steps", "completion", "return", "wall_time_per_step",
)
#: panels of the bar plots (completion beside return: an early termination can make a return look good)
BAR_METRICS = ("rms_error", "t_conv", "final_error", "formation_error", "leader_lag", "energy", "chattering",
               "saturation", "completion", "return")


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
    by_seed = _primary_by_seed(records, scenarios, policies, primary)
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
        "mean_rank_ci": mean_rank_ci({s: {p: list(v.values()) for p, v in row.items()} for s, row in by_seed.items()},
                                     lower_is_better=lower),
        "vs_best_classical": learned_vs_best_classical(by_seed, scores, policies, lower),
        "skipped_sources": list(skipped_sources),
    }


#: fewer seeds than this give no verdict (a one-seed bootstrap CI has zero width)
MIN_PAIRS_FOR_VERDICT = 2


def _primary_by_seed(records: Sequence[dict], scenarios: Sequence[Scenario], policies: Sequence[str],
                     primary: str) -> dict[str, dict[str, dict[int, float | None]]]:
    """``{scenario: {policy: {seed: primary value}}}`` of the finished episodes."""
    out: dict[str, dict[str, dict[int, float | None]]] = {s.name: {p: {} for p in policies} for s in scenarios}
    for r in records:
        if r["status"] == "ok" and r["scenario"] in out and r["policy"] in out[r["scenario"]]:
            out[r["scenario"]][r["policy"]][int(r["seed"])] = r["metrics"].get(primary)
    return out


def learned_vs_best_classical(by_seed: dict, scores: dict, policies: Sequence[str], lower: bool) -> dict:
    """Per scenario and learned policy: the difference (learned - best classical) on the primary metric,
    paired by seed, with its 95 % bootstrap CI; the best classical policy is the one with the best mean in
    that scenario. ``better`` is True / False when the CI excludes zero (the learned policy is better /
    worse), None when it does not or when fewer than :data:`MIN_PAIRS_FOR_VERDICT` seeds back it (one seed
    gives a zero-width bootstrap CI that says nothing)."""
    classical = [p for p in policies if policy_family(p) == "classical"]
    learned = [p for p in policies if policy_family(p) == "learned"]
    out: dict[str, dict] = {}
    for s, row in scores.items():
        scored = [p for p in classical if row.get(p) is not None and np.isfinite(row[p])]
        if not scored or not learned:
            continue
        best = min(scored, key=lambda p: row[p] if lower else -row[p])
        out[s] = {}
        for p in learned:
            d = paired_difference_ci(by_seed[s][p], by_seed[s][best])
            sign = -1.0 if lower else 1.0  # positive 'gain' = learned better
            shown = d["n"] >= MIN_PAIRS_FOR_VERDICT and not d["low"] <= 0.0 <= d["high"]
            better = bool(sign * d["mean"] > 0) if shown else None
            finite = {k: (v if not isinstance(v, float) or np.isfinite(v) else None) for k, v in d.items()}
            out[s][p] = {"best_classical": best, **finite, "better": better}
    return out


# ---------------------------------------------------------------------------------------------------
# formatting


def format_value(x: float | None) -> str:
    """A table number in at most four significant digits ("-" for missing or non-finite)."""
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


def _mean_ci_text(a: dict) -> str:
    """``mean [low, high]`` of an aggregate or a paired difference."""
    return f"{format_value(a['mean'])} [{format_value(a['low'])}, {format_value(a['high'])}]"


def _cell(agg: dict, metric: str, ci: bool = True) -> str:
    a = agg.get(metric)
    if not a or a["n"] == 0:
        return "-"
    if not ci or a["n"] < 2 or a["low"] == a["high"]:
        return format_value(a["mean"])
    return _mean_ci_text(a)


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
        "| # | policy | mean rank | mean rank 95 % CI | " + " | ".join(scen) + " |",
        "|---|---|---|---|" + "---|" * len(scen),
    ]
    for i, p in enumerate(summary["policies"], 1):
        ci = summary.get("mean_rank_ci", {}).get(p)
        row = [str(i), f"`{p}`", f"{summary['mean_rank'][p]:.2f}", f"[{ci[0]:.2f}, {ci[1]:.2f}]" if ci else "-"]
        for s in scen:
            c = summary["cells"][s][p]
            row.append(_status_cell(c) or _cell(c["agg"], prim))
        lines.append("| " + " | ".join(row) + " |")
    lines.append("")
    lines += _versus_markdown(summary)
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


def _versus_markdown(summary: dict) -> list[str]:
    """The learned-vs-best-classical table: per scenario and learned policy the difference on the primary
    metric [95 % CI], paired by seed, and whether the CI excludes zero."""
    vs = summary.get("vs_best_classical") or {}
    if not vs:
        return []
    lines = ["## Learned vs best classical", "",
             f"Difference learned - best classical on **{summary['primary']}** per scenario (mean over seeds, "
             "paired by seed where the seeds match, [95 % bootstrap CI]); *verdict*: better / worse when the CI "
             "excludes zero, else 'no difference shown' (no verdict from a single seed).", "",
             "| scenario | learned | best classical | difference [95 % CI] | pairs | verdict |",
             "|---|---|---|---|---|---|"]
    for s, row in vs.items():
        for p, d in row.items():
            verdict = {True: "better", False: "worse", None: "no difference shown"}[d["better"]]
            if d["n"] < MIN_PAIRS_FOR_VERDICT:
                verdict = f"no verdict ({d['n']} seed)"
            diff = _mean_ci_text(d) if d["n"] else "no episodes"
            lines.append(f"| {s} | `{p}` | `{d['best_classical']}` | {diff} | {d['n']}"
                         f"{'' if d['paired'] else ' (unpaired)'} | {verdict} |")
    return lines + [""]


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

#: plot files the report owns (removed before each write, so no stale plot survives a smaller run)
PLOT_PATTERNS = ("bars_*.png", "traj_*.png")
PLOT_DIR = "plots"
EARLY_COLOR, FULL_COLOR = "tab:red", "tab:blue"
DECADES_FOR_LOG = 2.0  # nonzero magnitudes spanning more than this many decades get a log / symlog axis
FRACTION_METRICS = ("completion", "conv_frac", "saturation")  # in [0, 1]: always a linear 0..1 axis


def axis_scale(values: Sequence[float]) -> tuple[str, float | None]:
    """The x scale of a bar panel: ``("empty" | "zero" | "linear" | "log" | "symlog", linthresh)``.

    Finite values only. All non-finite: ``empty``; all zero: ``zero``; nonzero magnitudes within
    ``DECADES_FOR_LOG`` decades: ``linear``; wider and none negative: ``log`` (a zero then has no bar; the
    panel writes its value); wider with negative values: ``symlog`` with the smallest nonzero magnitude as
    the linear threshold.
    """
    v = np.asarray([x for x in values if x is not None], dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return "empty", None
    mag = np.abs(v[v != 0])
    if mag.size == 0:
        return "zero", None
    if np.log10(mag.max() / mag.min()) <= DECADES_FOR_LOG:
        return "linear", None
    if np.all(v >= 0):
        return "log", None
    return "symlog", float(mag.min())


def clear_plots(out_dir: str) -> list[str]:
    """Remove the plot files this report writes (``plots/bars_*.png``, ``plots/traj_*.png``); returns them."""
    import glob

    removed = []
    for pattern in PLOT_PATTERNS:
        for path in glob.glob(os.path.join(out_dir, PLOT_DIR, pattern)):
            os.remove(path)
            removed.append(path)
    return removed


def ranked_ok_policies(summary: dict, scenario: str) -> list[str]:
    """Policies with at least one finished episode in ``scenario``, best rank first."""
    row = summary["cells"][scenario]
    ranks = summary["ranks"][scenario]
    return [p for p in sorted(summary["policies"], key=lambda p: ranks[p]) if row[p]["status"] == "ok"]


def write_plots(summary: dict, out_dir: str, records: Sequence[dict], top: int = 3) -> list[str]:
    """Per scenario: metric bars with CI (``plots/bars_<scenario>.png``) and the x-y trajectories of the
    ``top`` ranked policies whose first-seed episode ran its full horizon (``plots/traj_<scenario>.png``).

    Earlier plot files are removed first. Returns the written PNG paths (the page, :mod:`.page`, links them).
    """
    import matplotlib

    matplotlib.use("Agg")

    os.makedirs(os.path.join(out_dir, PLOT_DIR), exist_ok=True)
    clear_plots(out_dir)
    written = []
    for s in summary["scenarios"]:
        pols = ranked_ok_policies(summary, s)
        if not pols:
            continue
        written.append(_bar_figure(summary, s, pols, os.path.join(out_dir, PLOT_DIR, f"bars_{s}.png")))
        best = _top_full_runs(records, out_dir, s, pols, top)
        if best:
            written.append(_trajectory_figure(s, best, out_dir, os.path.join(out_dir, PLOT_DIR, f"traj_{s}.png")))
    return written


def _bar_figure(summary: dict, scenario: str, pols: list[str], path: str) -> str:
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    row = summary["cells"][scenario]
    early = [(row[p]["agg"].get("completion", {}).get("mean", 1.0) or 0.0) < 1.0 for p in pols]
    ncol = 3
    nrow = math.ceil(len(BAR_METRICS) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(15, 0.9 + nrow * (0.75 + 0.26 * len(pols))), squeeze=False)
    for ax, m in zip(axes.ravel(), BAR_METRICS, strict=False):
        _bar_panel(ax, m, [row[p]["agg"].get(m) for p in pols], pols, early)
    for ax in axes.ravel()[len(BAR_METRICS):]:
        ax.set_visible(False)
    skipped = [p for p in summary["policies"] if p not in pols]
    handles = [Patch(color=FULL_COLOR, alpha=0.75, label="ran the full horizon"),
               Patch(facecolor=EARLY_COLOR, alpha=0.75, hatch="//", label="terminated early (completion < 1)")]
    fig.legend(handles=handles, loc="lower center", ncol=2, fontsize=9, frameon=False)
    note = f"; not run here: {', '.join(skipped)}" if skipped else ""
    fig.suptitle(f"{scenario}: mean over seeds with 95 % bootstrap CI, best rank on top{note}", fontsize=10)
    fig.tight_layout(rect=(0, 0.035, 1, 0.97))
    return _save(fig, path)


def _bar_panel(ax, metric: str, aggs: list[dict | None], pols: list[str], early: list[bool]) -> None:
    """One metric's horizontal bars (value written at each bar end); a scale from :func:`axis_scale`."""
    label, unit, lower = METRICS[metric]
    means = np.array([a["mean"] if a and a["n"] else np.nan for a in aggs], dtype=float)
    lo = np.array([a["low"] if a and a["n"] else np.nan for a in aggs], dtype=float)
    hi = np.array([a["high"] if a and a["n"] else np.nan for a in aggs], dtype=float)
    y = np.arange(len(pols))
    better = "lower" if lower else "higher"
    ax.set_title(f"{metric} [{unit}] ({better} is better)", fontsize=9)
    ax.set_yticks(y, pols, fontsize=7)
    ax.set_ylim(len(pols) - 0.5, -0.5)
    scale, linthresh = axis_scale(means)
    if metric in FRACTION_METRICS and scale not in ("empty", "zero"):
        scale = "linear"
    if scale in ("empty", "zero"):
        ax.text(0.5, 0.5, "no data" if scale == "empty" else "0 for every policy", transform=ax.transAxes,
                ha="center", va="center", fontsize=9, color="0.4")
        ax.set_xticks([])
        return
    colors = [EARLY_COLOR if e else FULL_COLOR for e in early]
    vals = np.nan_to_num(means)
    bars = ax.barh(y, vals, color=colors, alpha=0.75)
    for bar, e in zip(bars, early, strict=True):
        if e:
            bar.set_hatch("//")
    ok = np.isfinite(lo) & np.isfinite(hi) & (hi > lo)
    if ok.any():
        err = np.vstack([np.clip(vals - lo, 0, None), np.clip(hi - vals, 0, None)])[:, ok]
        ax.errorbar(vals[ok], y[ok], xerr=err, fmt="none", ecolor="black", elinewidth=0.8, capsize=2)
    if scale == "log":
        ax.set_xscale("log")
        ax.set_xlim(left=np.nanmin(means[means > 0]) / 3.0)
    elif scale == "symlog":
        ax.set_xscale("symlog", linthresh=linthresh)
    elif metric in FRACTION_METRICS:
        ax.set_xlim(0.0, 1.0)
    for yi, v in zip(y, means, strict=True):
        ax.annotate(format_value(v) if np.isfinite(v) else "n/a", (0.995, yi), xycoords=("axes fraction", "data"),
                    ha="right", va="center", fontsize=6.5, color="0.15",
                    bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.7})
    ax.tick_params(axis="x", labelsize=7)
    ax.grid(axis="x", alpha=0.3)
    if scale != "linear":
        ax.set_xlabel(f"{scale} scale", fontsize=7, color="0.4")


def _top_full_runs(records: Sequence[dict], out_dir: str, scenario: str, pols: list[str], top: int) -> list:
    """(policy, record) of the first ``top`` policies whose first finished full-horizon episode saved a
    trajectory (diverged / crashed runs are left out)."""
    best = []
    for p in pols:
        recs = sorted((r for r in records if r["scenario"] == scenario and r["policy"] == p and r["status"] == "ok"
                       and (r["metrics"].get("completion") or 0.0) >= 1.0), key=lambda r: r["seed"])
        if recs and os.path.exists(trajectory_path(out_dir, recs[0]["key"])):
            best.append((p, recs[0]))
        if len(best) == top:
            break
    return best


def _trajectory_figure(scenario: str, runs: list, out_dir: str, path: str) -> str:
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    fig, axes = plt.subplots(1, len(runs), figsize=(4.6 * len(runs), 5.0), squeeze=False)
    n_auv = 0
    for ax, (p, rec) in zip(axes[0], runs, strict=True):
        with np.load(trajectory_path(out_dir, rec["key"])) as z:
            xy, xy_d = z["xy"], z["xy_d"]
        n_auv = max(n_auv, xy.shape[1])
        for i in range(xy.shape[1]):
            color = f"C{i % 10}"
            ax.plot(xy_d[:, i, 0], xy_d[:, i, 1], "--", lw=0.8, color=color, alpha=0.5)
            ax.plot(xy[:, i, 0], xy[:, i, 1], lw=1.1, color=color)
            ax.plot(xy[0, i, 0], xy[0, i, 1], "o", ms=3.5, color=color, mec="k", mew=0.5)
            ax.plot(xy[-1, i, 0], xy[-1, i, 1], "s", ms=3.5, color=color, mec="k", mew=0.5)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]", fontsize=8)
        ax.set_ylabel("y [m]", fontsize=8)
        rms = rec["metrics"].get("rms_error")
        ax.set_title(f"{p} (seed {rec['seed']}, RMS error {format_value(rms)} m)", fontsize=9)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    handles = [Line2D([], [], color=f"C{i % 10}", lw=1.1, label=f"AUV {i}") for i in range(min(n_auv, 10))]
    handles += [Line2D([], [], color="0.4", ls="--", lw=0.8, label="desired slot"),
                Line2D([], [], color="0.4", ls="", marker="o", mec="k", ms=4, label="start"),
                Line2D([], [], color="0.4", ls="", marker="s", mec="k", ms=4, label="end")]
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 8), fontsize=8, frameon=False)
    fig.suptitle(f"{scenario}: x-y trajectories of the top {len(runs)} policies (first seed)", fontsize=10)
    fig.tight_layout(rect=(0, 0.07, 1, 0.96))
    return _save(fig, path)


def _save(fig, path: str, dpi: int = 80) -> str:
    """Write (``dpi``) and release a figure; returns its path."""
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
