"""The static leaderboard page ``leaderboard.html``: one self-contained file beside ``leaderboard.md``.

No server, no CDN: CSS and JavaScript are inline, the data is embedded as JSON in a
``<script type="application/json" id="leaderboard-data">`` tag, the plots are the PNG files under
``plots/`` beside it and the trajectories are inline SVG polylines drawn from ``trajectories/*.npz``.
It opens from ``file://`` and works offline.

Content: the ranking table (click a header to sort; mean rank with a 95 % bootstrap CI over the
scenarios, one column per scenario with the primary metric's mean and CI), a scenario switcher with that
scenario's plots, full metric table and the best and worst episode of every policy, the metric
definitions (parsed from the docstring of :mod:`.metrics`), what was skipped and why, and the run's
provenance (git commit, package versions, seeds, wall time).

The page state lives in the URL hash, ``#sort=<column>&dir=<asc|desc>&scenario=<name>`` (column:
``policy``, ``mean_rank`` or a scenario name): the JavaScript applies the hash on load and on
``hashchange``; a click on a header or a change of the switcher writes the hash and applies what it
wrote through the same ``apply(parseHash())``, so a link reproduces a view and clicks and links run the
same code. :func:`headless_chromium` runs Debian's ``chromium`` on a page (DOM dump or screenshot).
"""

from __future__ import annotations

import datetime as _dt
import html
import importlib.metadata
import json
import math
import os
import platform
import re
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from . import metrics as _metrics
from .metrics import METRICS, bootstrap_ci
from .report import TABLE_METRICS, format_value
from .store import json_default, sanitize, trajectory_path

__all__ = ["CHROMIUM_NAMES", "PAGE_FILE", "find_chromium", "headless_chromium", "metric_definitions", "provenance",
           "render_page", "write_page"]

PAGE_FILE = "leaderboard.html"
VERSION_PACKAGES = ("auv-formation-env", "numpy", "numba", "torch", "stable-baselines3", "gymnasium", "pettingzoo",
                    "matplotlib")
SVG_SIZE = 240  # px, one trajectory view
SVG_POINTS = 120  # samples per AUV track at most
AUV_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22",
              "#17becf")
STATUS_WORDS = {
    "skipped": "skipped: the policy cannot run this scenario",
    "error": "failed during the episode",
    "missing": "not run: no record in episodes.jsonl",
}


# ---------------------------------------------------------------------------------------------------
# data


def metric_definitions() -> dict[str, str]:
    """``{metric: definition}`` parsed from the "Definitions" list of the :mod:`.metrics` docstring.

    An entry is a line of ````name```` terms at column 0 followed by its indented text; every named
    term gets the text. Metrics without an entry get their label from :data:`.metrics.METRICS`.
    """
    doc = _metrics.__doc__ or ""
    defs: dict[str, str] = {}
    names: list[str] = []
    body: list[str] = []

    def flush() -> None:
        text = " ".join(" ".join(body).split())
        for n in names:
            defs[n] = text

    for line in doc.splitlines():
        if line.startswith("``"):
            flush()
            names, body = re.findall(r"``(\w+)``", line), [re.sub(r"^(``\w+``,?\s*)+", "", line)]
        elif names and line.startswith("    "):
            body.append(line.strip())
        elif names and line.strip():
            flush()
            names, body = [], []
    flush()
    return {m: defs.get(m, METRICS[m][0]) for m in METRICS}


def _git_commit(repo_dir: str) -> str:
    """``git rev-parse HEAD`` of ``repo_dir`` (with "+ uncommitted changes" when tracked files differ), or
    "unknown" (no git, not a checkout)."""
    try:
        head = subprocess.run(["git", "-C", repo_dir, "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", repo_dir, "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return f"{head} (+ uncommitted changes)" if dirty and head else (head or "unknown")


def _version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def provenance(summary: dict, records: Sequence[dict]) -> dict[str, Any]:
    """What produced the run, computed now: commit, versions, machine, seeds, episode counts and times."""
    package_dir = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    wall = sum((r.get("timing") or {}).get("wall_time_s") or 0.0 for r in records)
    cpu = sum((r.get("timing") or {}).get("cpu_time_s") or 0.0 for r in records)
    statuses = {k: sum(1 for r in records if r.get("status") == k) for k in ("ok", "skipped", "error")}
    info = summary["scenario_info"]
    return {
        "generated_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC"),
        "git_commit": _git_commit(os.path.dirname(package_dir)),
        "python": platform.python_version(),
        "versions": {d: _version(d) for d in VERSION_PACKAGES},
        "machine": f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPUs",
        "seeds": {s: list(info[s]["seeds"]) for s in summary["scenarios"]},
        "episodes": statuses,
        "episode_wall_time_s": wall,
        "episode_cpu_time_s": cpu,
        "run_wall_time_s": summary.get("elapsed_s"),
    }


def _primary_value(rec: dict, primary: str) -> float | None:
    v = (rec.get("metrics") or {}).get(primary)
    return float(v) if v is not None and math.isfinite(float(v)) else None


def extreme_episodes(records: Sequence[dict], scenario: str, policy: str, primary: str) -> dict[str, dict]:
    """The best and the worst finished episode (on ``primary``) of ``policy`` in ``scenario``:
    ``{"best": record, "worst": record}``, empty when none finished with a finite value."""
    recs = [r for r in records if r["scenario"] == scenario and r["policy"] == policy and r["status"] == "ok"
            and _primary_value(r, primary) is not None]
    if not recs:
        return {}
    lower = METRICS[primary][2]
    ordered = sorted(recs, key=lambda r: (_primary_value(r, primary) * (1 if lower else -1), r["seed"]))
    return {"best": ordered[0], "worst": ordered[-1]}


def _ci(agg: dict | None) -> dict | None:
    if not agg or not agg.get("n"):
        return None
    return {k: (float(agg[k]) if math.isfinite(agg[k]) else None) for k in ("mean", "low", "high")}


def mean_rank_ci(summary: dict, policy: str) -> tuple[float, float, float]:
    """Mean rank over the scenarios with its 95 % CI: the summary's stratified bootstrap (seeds resampled
    within each scenario x policy cell, see :func:`.metrics.mean_rank_ci`); a summary without it (older)
    falls back to resampling the scenarios' ranks."""
    ci = summary.get("mean_rank_ci", {}).get(policy)
    if ci is not None:
        return float(summary["mean_rank"][policy]), float(ci[0]), float(ci[1])
    return bootstrap_ci([summary["ranks"][s][policy] for s in summary["scenarios"]])


def page_data(summary: dict, records: Sequence[dict], table_metrics: Sequence[str]) -> dict[str, Any]:
    """The JSON embedded in the page (what the JavaScript sorts on and what a reader can extract)."""
    prim = summary["primary"]
    policies = []
    for p in summary["policies"]:
        m, lo, hi = mean_rank_ci(summary, p)
        cells = {}
        for s in summary["scenarios"]:
            c = summary["cells"][s][p]
            cells[s] = {"status": c["status"], "n_ok": c["n_ok"], "n": c["n"], "reasons": c["reasons"],
                        "rank": summary["ranks"][s][p],
                        "metrics": {k: _ci(c["agg"].get(k)) for k in table_metrics}}
        policies.append({"name": p, "mean_rank": m, "mean_rank_low": lo, "mean_rank_high": hi, "cells": cells})
    return {
        "primary": prim,
        "lower_is_better": METRICS[prim][2],
        "scenarios": summary["scenarios"],
        "policies": policies,
        "vs_best_classical": summary.get("vs_best_classical", {}),
        "metrics": {k: {"label": v[0], "unit": v[1], "lower_is_better": v[2]} for k, v in METRICS.items()},
        "provenance": provenance(summary, records),
    }


# ---------------------------------------------------------------------------------------------------
# HTML pieces

_e = html.escape


def _ci_text(ci: dict | None) -> str:
    if ci is None or ci["mean"] is None:
        return "-"
    if ci["low"] is None or ci["high"] is None or ci["low"] == ci["high"]:
        return format_value(ci["mean"])
    return f"{format_value(ci['mean'])} <span class=ci>[{format_value(ci['low'])}, {format_value(ci['high'])}]</span>"


def _reason_text(cell: dict) -> str:
    why = "; ".join(r for r in cell["reasons"] if r)
    words = STATUS_WORDS.get(cell["status"], cell["status"])
    return f"{words} ({why})" if why else words


def _status_cell(cell: dict, anchor: str) -> str:
    return (f'<td class="status {cell["status"]}" title="{_e(_reason_text(cell))}">{_e(cell["status"])} '
            f'<a href="#{anchor}" class=why>why?</a></td>')


def _why_id(scenario: str, policy: str) -> str:
    return "why-" + re.sub(r"[^A-Za-z0-9_-]", "_", f"{scenario}-{policy}")


def ranking_table(data: dict) -> str:
    """The ranking table: rows in the summary's order (the JavaScript re-sorts them)."""
    prim = data["primary"]
    unit = data["metrics"][prim]["unit"]
    head = ['<th data-col="rank">#</th>', '<th data-col="policy" class=sortable>policy</th>',
            '<th data-col="mean_rank" class=sortable>mean rank <span class=ci>[95 % CI]</span></th>']
    head += [f'<th data-col="{_e(s)}" class=sortable>{_e(s).replace("_", "_<wbr>")}<br><span class=unit>{_e(prim)} '
             f"[{_e(unit)}]</span></th>" for s in data["scenarios"]]
    rows = []
    for i, p in enumerate(data["policies"], 1):
        cells = [f"<td class=pos>{i}</td>", f"<td class=policy><code>{_e(p['name'])}</code></td>",
                 f"<td>{p['mean_rank']:.2f} <span class=ci>[{p['mean_rank_low']:.2f}, "
                 f"{p['mean_rank_high']:.2f}]</span></td>"]
        for s in data["scenarios"]:
            c = p["cells"][s]
            if c["status"] != "ok":
                cells.append(_status_cell(c, _why_id(s, p["name"])))
            else:
                rank = c["rank"]
                cells.append(f'<td title="rank {rank:g} on {_e(s)}">{_ci_text(c["metrics"].get(prim))} '
                             f"<span class=rank>#{rank:g}</span></td>")
        rows.append(f'<tr data-policy="{_e(p["name"])}">' + "".join(cells) + "</tr>")
    return ('<table id="ranking"><thead><tr>' + "".join(head) + "</tr></thead><tbody>" + "\n".join(rows)
            + "</tbody></table>")


def metric_table(data: dict, scenario: str, table_metrics: Sequence[str]) -> str:
    """All table metrics of one scenario, one row per policy in rank order (skipped rows say why)."""
    head = "<th>policy</th>" + "".join(
        f'<th title="{_e(data["metrics"][m]["label"])}">{_e(m)}<br><span class=unit>[{_e(data["metrics"][m]["unit"])}]'
        "</span></th>" for m in table_metrics)
    pols = sorted(data["policies"], key=lambda p: p["cells"][scenario]["rank"])
    rows = []
    for p in pols:
        c = p["cells"][scenario]
        if c["status"] != "ok":
            body = f'<td colspan="{len(table_metrics)}" class="status {c["status"]}">{_e(_reason_text(c))}</td>'
        else:
            body = "".join(f"<td>{_ci_text(c['metrics'].get(m))}</td>" for m in table_metrics)
        rows.append(f"<tr><td class=policy><code>{_e(p['name'])}</code></td>{body}</tr>")
    return f'<table class="metrics"><thead><tr>{head}</tr></thead><tbody>' + "\n".join(rows) + "</tbody></table>"


def _downsample(a: np.ndarray, n: int) -> np.ndarray:
    idx = np.unique(np.linspace(0, a.shape[0] - 1, min(n, a.shape[0])).round().astype(int))
    return a[idx]


def trajectory_svg(xy: np.ndarray, xy_d: np.ndarray, size: int = SVG_SIZE) -> str:
    """An SVG x-y view (metres, equal aspect, y up): one polyline per AUV, its slot track dashed, start
    dots, and the axis ranges written in metres."""
    xy, xy_d = _downsample(np.asarray(xy, float), SVG_POINTS), _downsample(np.asarray(xy_d, float), SVG_POINTS)
    pts = np.concatenate([xy.reshape(-1, 2), xy_d.reshape(-1, 2)])
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if pts.size == 0:
        return '<p class=note>no finite positions</p>'
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = max(float((hi - lo).max()), 1.0) * 1.08
    centre = 0.5 * (lo + hi)
    x0, y1 = centre[0] - span / 2, centre[1] + span / 2
    pad = 18
    k = (size - 2 * pad) / span

    def points(track: np.ndarray) -> str:
        ok = np.all(np.isfinite(track), axis=1)
        return " ".join(f"{pad + (x - x0) * k:.1f},{pad + (y1 - y) * k:.1f}" for x, y in track[ok])

    parts = [f'<svg class=traj viewBox="0 0 {size} {size}" width="{size}" height="{size}" role="img">',
             f'<rect x="{pad}" y="{pad}" width="{size - 2 * pad}" height="{size - 2 * pad}" class=frame />']
    for i in range(xy.shape[1]):
        color = AUV_COLORS[i % len(AUV_COLORS)]
        parts.append(f'<polyline points="{points(xy_d[:, i])}" stroke="{color}" class=slot />')
        parts.append(f'<polyline points="{points(xy[:, i])}" stroke="{color}" class=track />')
        if np.all(np.isfinite(xy[0, i])):
            parts.append(f'<circle cx="{pad + (xy[0, i, 0] - x0) * k:.1f}" cy="{pad + (y1 - xy[0, i, 1]) * k:.1f}" '
                         f'r="2.5" fill="{color}" />')
    parts.append(f'<text x="{size / 2}" y="{size - 4}" class=axis>x: {x0:.0f} … {x0 + span:.0f} m</text>')
    parts.append(f'<text x="10" y="{size / 2}" class=axis transform="rotate(-90 10 {size / 2})">'
                 f"y: {y1 - span:.0f} … {y1:.0f} m</text></svg>")
    return "".join(parts)


def _episode_view(which: str, rec: dict, primary: str, out_dir: str) -> str:
    value = format_value(_primary_value(rec, primary))
    completion = (rec.get("metrics") or {}).get("completion")
    caption = (f"{which}: seed {rec['seed']}, {_e(primary)} {value} {_e(METRICS[primary][1])}, completion "
               f"{format_value(completion)}")
    path = trajectory_path(out_dir, rec["key"])
    if os.path.exists(path):
        with np.load(path) as z:
            view = trajectory_svg(z["xy"], z["xy_d"])
    else:
        view = ('<div class="missing note">no trajectory saved for this seed (the runner saves the first seed '
                "of each policy and scenario)</div>")
    return f"<figure>{view}<figcaption>{caption}</figcaption></figure>"


def episodes_section(data: dict, records: Sequence[dict], scenario: str, out_dir: str) -> str:
    """Best and worst episode of every policy in ``scenario`` (one figure when they coincide)."""
    prim = data["primary"]
    blocks = []
    for p in sorted(data["policies"], key=lambda p: p["cells"][scenario]["rank"]):
        ext = extreme_episodes(records, scenario, p["name"], prim)
        if not ext:
            continue
        views = [_episode_view("best", ext["best"], prim, out_dir)]
        if ext["worst"]["key"] != ext["best"]["key"]:
            views.append(_episode_view("worst", ext["worst"], prim, out_dir))
        else:
            views[0] = views[0].replace("<figcaption>best:", "<figcaption>only episode:", 1)
        blocks.append(f'<div class=episodes><h4><code>{_e(p["name"])}</code></h4>{"".join(views)}</div>')
    legend = ('<p class=note>Solid: AUV track (one colour per AUV); dashed: its desired slot; dot: start. '
              f"Best and worst on {_e(prim)} over the seeds.</p>")
    return legend + f'<div class=episode-grid>{"".join(blocks)}</div>' if blocks else \
        "<p class=note>no finished episode</p>"


def scenario_panel(data: dict, records: Sequence[dict], scenario: str, info: dict, plots: Sequence[str],
                   out_dir: str, table_metrics: Sequence[str]) -> str:
    imgs = []
    for kind, caption in (("bars", "metrics"), ("traj", "trajectories of the top policies")):
        name = f"{kind}_{scenario}.png"
        match = [p for p in plots if os.path.basename(p) == name]
        if match:
            rel = os.path.relpath(match[0], out_dir).replace(os.sep, "/")
            imgs.append(f'<figure class=plot><img src="{_e(rel)}" alt="{_e(scenario)} {caption}" loading="lazy">'
                        f"<figcaption>{caption}</figcaption></figure>")
    plots_html = "".join(imgs) or "<p class=note>no plots for this scenario (none written, or no finished run)</p>"
    return (f'<section class="scenario-panel" data-scenario="{_e(scenario)}" id="scenario-{_e(scenario)}">'
            f"<h2>{_e(scenario)}</h2><p>{_e(info['description'])}. Horizon {info['horizon']} steps "
            f"({info['horizon_s']:g} s), seeds {_e(str(list(info['seeds'])))}.</p>"
            f"{plots_html}<h3>All metrics</h3><div class=scroll>{metric_table(data, scenario, table_metrics)}</div>"
            f"<h3>Best and worst episode of each policy</h3>{episodes_section(data, records, scenario, out_dir)}"
            "</section>")


def definitions_section(table_metrics: Sequence[str]) -> str:
    defs = metric_definitions()
    items = []
    for m in dict.fromkeys(list(table_metrics) + list(METRICS)):
        label, unit, lower = METRICS[m]
        text = re.sub(r"``([^`]+)``", r"<code>\1</code>", _e(defs[m]))
        text = re.sub(r"(?<![\w*])\*([^*\s][^*]*)\*(?![\w*])", r"<i>\1</i>", text)
        items.append(f"<dt><code>{_e(m)}</code> [{_e(unit)}], {'lower' if lower else 'higher'} is better</dt>"
                     f"<dd>{text}</dd>")
    return '<dl id="definitions">' + "".join(items) + "</dl>"


def skipped_section(summary: dict) -> str:
    items = [f"<li>{_e(why)}</li>" for why in summary["skipped_sources"]]
    for s in summary["scenarios"]:
        for p in summary["policies"]:
            c = summary["cells"][s][p]
            if c["status"] != "ok":
                items.append(f'<li id="{_why_id(s, p)}"><code>{_e(p)}</code> on <code>{_e(s)}</code>: '
                             f"{_e(_reason_text(c))}</li>")
    if not items:
        return "<p>Every policy ran every scenario.</p>"
    return ('<p>A skipped policy is not broken: it cannot run that scenario (e.g. a checkpoint trained for another '
            'observation size) and ranks last there.</p><ul id="skipped">' + "".join(items) + "</ul>")


def provenance_section(prov: dict) -> str:
    def hms(x: float | None) -> str:
        return "unknown" if x is None else f"{x:.1f} s"

    eps = prov["episodes"]
    rows = [("generated", prov["generated_utc"]), ("git commit", prov["git_commit"]), ("python", prov["python"]),
            ("machine", prov["machine"]),
            ("episodes", f"{eps['ok']} finished, {eps['skipped']} skipped, {eps['error']} failed"),
            ("episode wall time (sum)", hms(prov["episode_wall_time_s"])),
            ("episode CPU time (sum)", hms(prov["episode_cpu_time_s"])),
            ("run wall time", hms(prov["run_wall_time_s"]))]
    rows += [(f"version of {d}", v) for d, v in prov["versions"].items()]
    rows += [(f"seeds of {s}", ", ".join(map(str, v))) for s, v in prov["seeds"].items()]
    return '<table id="provenance">' + "".join(f"<tr><th>{_e(k)}</th><td>{_e(str(v))}</td></tr>" for k, v in rows) \
        + "</table>"


# ---------------------------------------------------------------------------------------------------
# the page

CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0 auto;max-width:1400px;
padding:0 18px 40px;color:#1d2733;background:#fbfcfd}
h1{font-size:1.5em;margin:18px 0 4px}h2{margin-top:28px;border-bottom:1px solid #d6dde5;padding-bottom:4px}
table{border-collapse:collapse;font-size:13px;margin:8px 0}th,td{border:1px solid #d6dde5;padding:4px 7px;
text-align:left;vertical-align:top}thead th{background:#eef3f8;position:sticky;top:0}
th.sortable{cursor:pointer;user-select:none}
th.sortable:hover{background:#dde8f3}th[aria-sort=ascending]::after{content:" \\25B2"}
th[aria-sort=descending]::after{content:" \\25BC"}.ci,.unit,.rank{color:#6a7785;font-size:11px}
td.status{color:#8a5a00;background:#fff7e6}td.status.error{color:#a02020;background:#fdeeee}a.why{font-size:11px}
.scroll{overflow-x:auto}#ranking td .ci{display:block;white-space:nowrap}#ranking td{white-space:nowrap}
#ranking th{min-width:60px}.note{color:#5a6673;font-size:13px}nav{margin:12px 0}select{font-size:14px;padding:3px}
figure{display:inline-block;margin:4px 6px 4px 0;vertical-align:top;width:240px}figcaption{font-size:12px;color:#5a6673}
figure.plot{display:block;width:auto}figure.plot img{max-width:100%;border:1px solid #d6dde5}
.episode-grid{display:flex;flex-wrap:wrap;gap:8px}.missing{box-sizing:border-box;width:240px;height:240px;
padding:60px 20px;border:1px dashed #c3ccd6;text-align:center;background:#f7f9fb}
.episodes{border:1px solid #e1e6ec;padding:4px 6px;background:#fff}
.episodes h4{margin:2px 0;font-size:13px}svg.traj{background:#f4f8fb}svg .frame{fill:none;stroke:#b8c2cc}
svg .track{fill:none;stroke-width:1.3}svg .slot{fill:none;stroke-width:.8;stroke-dasharray:3 2;opacity:.6}
svg .axis{font-size:10px;fill:#5a6673;text-anchor:middle}dl dt{font-weight:600;margin-top:8px}dl dd{margin-left:18px}
"""

JS = r"""
(function () {
  "use strict";
  var DATA = JSON.parse(document.getElementById("leaderboard-data").textContent);
  var byName = {};
  DATA.policies.forEach(function (p) { byName[p.name] = p; });
  var DEFAULT = {sort: "mean_rank", dir: "asc", scenario: DATA.scenarios[0] || ""};

  function parseHash() {
    var st = {sort: DEFAULT.sort, dir: DEFAULT.dir, scenario: DEFAULT.scenario};
    location.hash.replace(/^#/, "").split("&").forEach(function (kv) {
      var i = kv.indexOf("=");
      if (i < 0) { return; }
      var k = decodeURIComponent(kv.slice(0, i)), v = decodeURIComponent(kv.slice(i + 1));
      if (k === "sort" && (v === "policy" || v === "mean_rank" || DATA.scenarios.indexOf(v) >= 0)) { st.sort = v; }
      if (k === "dir" && (v === "asc" || v === "desc")) { st.dir = v; }
      if (k === "scenario" && DATA.scenarios.indexOf(v) >= 0) { st.scenario = v; }
    });
    return st;
  }

  // a click or a switch writes the state into the hash (a link then reproduces the view) and applies it
  function writeHash(st) {
    var h = "#sort=" + encodeURIComponent(st.sort) + "&dir=" + st.dir + "&scenario=" + encodeURIComponent(st.scenario);
    history.replaceState(null, "", h);
    apply(parseHash());
  }

  // sort key of a policy for a column; null sorts last whatever the direction
  function key(p, col) {
    if (col === "policy") { return p.name; }
    if (col === "mean_rank") { return p.mean_rank; }
    var c = p.cells[col];
    if (!c || c.status !== "ok") { return null; }
    var m = c.metrics[DATA.primary];
    return m && m.mean !== null ? m.mean : null;
  }

  function compare(col, dir) {
    var sign = dir === "desc" ? -1 : 1;
    return function (a, b) {
      var ka = key(byName[a.getAttribute("data-policy")], col), kb = key(byName[b.getAttribute("data-policy")], col);
      if (ka === null || kb === null) { return (ka === null) - (kb === null); }
      if (ka < kb) { return -sign; }
      if (ka > kb) { return sign; }
      return 0;
    };
  }

  function apply(st) {
    var body = document.querySelector("#ranking tbody");
    var rows = Array.prototype.slice.call(body.querySelectorAll("tr"));
    rows.sort(compare(st.sort, st.dir));
    rows.forEach(function (r, i) { body.appendChild(r); r.querySelector("td.pos").textContent = String(i + 1); });
    document.querySelectorAll("#ranking th.sortable").forEach(function (th) {
      if (th.getAttribute("data-col") === st.sort) {
        th.setAttribute("aria-sort", st.dir === "asc" ? "ascending" : "descending");
      } else { th.removeAttribute("aria-sort"); }
    });
    document.querySelectorAll("section.scenario-panel").forEach(function (s) {
      s.hidden = s.getAttribute("data-scenario") !== st.scenario;
    });
    document.getElementById("scenario-select").value = st.scenario;
    document.body.setAttribute("data-state", "sort=" + st.sort + "&dir=" + st.dir + "&scenario=" + st.scenario);
  }

  function defaultDir(col) {
    if (col === "policy" || col === "mean_rank") { return "asc"; }
    return DATA.lower_is_better ? "asc" : "desc";
  }

  document.querySelectorAll("#ranking th.sortable").forEach(function (th) {
    th.addEventListener("click", function () {
      var st = parseHash(), col = th.getAttribute("data-col");
      st.dir = st.sort === col ? (st.dir === "asc" ? "desc" : "asc") : defaultDir(col);
      st.sort = col;
      writeHash(st);
    });
  });
  document.getElementById("scenario-select").addEventListener("change", function (ev) {
    var st = parseHash();
    st.scenario = ev.target.value;
    writeHash(st);
  });
  window.addEventListener("hashchange", function () { apply(parseHash()); });
  apply(parseHash());
})();
"""


def _json_script(data: dict) -> str:
    text = json.dumps(data, allow_nan=False, separators=(",", ":"), default=json_default)
    return text.replace("</", "<\\/").replace("<!--", "<\\!--")


def render_page(summary: dict, records: Sequence[dict], out_dir: str, plots: Sequence[str] = (),
                table_metrics: Sequence[str] | None = None) -> str:
    """The page as one HTML string (see the module docstring)."""
    tm = tuple(table_metrics or TABLE_METRICS)
    data = sanitize(page_data(summary, records, tm))
    prim = data["primary"]
    label, unit, lower = METRICS[prim]
    options = "".join(f'<option value="{_e(s)}">{_e(s)}</option>' for s in data["scenarios"])
    panels = "".join(scenario_panel(data, records, s, summary["scenario_info"][s], plots, out_dir, tm)
                     for s in data["scenarios"])
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width, initial-scale=1">
<title>AUV formation leaderboard</title><style>{CSS}</style></head>
<body data-state="">
<h1>AUV formation leaderboard</h1>
<p class=note>Primary metric <b>{_e(prim)}</b> ({_e(label)}, {_e(unit)}; {"lower" if lower else "higher"} is better):
mean over seeds with a 95 % bootstrap CI. Each scenario ranks the policies on the mean (a skipped or failed policy
ranks last there); <i>mean rank</i> averages the ranks over the scenarios, its CI resamples the scenarios.
Click a column header to sort (again to reverse). Generated {_e(data["provenance"]["generated_utc"])}.</p>
<div class=scroll>{ranking_table(data)}</div>
<nav><label for="scenario-select"><b>Scenario:</b></label> <select id="scenario-select">{options}</select></nav>
{panels}
<h2 id="skipped-why">Skipped and failed</h2>{skipped_section(summary)}
<h2>Metric definitions</h2>{definitions_section(tm)}
<h2>Provenance</h2>{provenance_section(data["provenance"])}
<script type="application/json" id="leaderboard-data">{_json_script(data)}</script>
<script>{JS}</script>
</body></html>
"""


def write_page(summary: dict, out_dir: str, records: Sequence[dict], plots: Sequence[str] = ()) -> str:
    """Write ``out_dir/leaderboard.html`` atomically; returns its path."""
    path = os.path.join(out_dir, PAGE_FILE)
    text = render_page(summary, records, out_dir, plots)
    tmp = path + ".tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
    os.replace(tmp, path)
    return path


# ---------------------------------------------------------------------------------------------------
# a headless browser on the page (the browser test and scripts/screenshot_leaderboard.py)

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--hide-scrollbars")


def find_chromium() -> str | None:
    """Path of a Chromium / Chrome executable on PATH (Debian: ``apt-get install -y chromium``), or None."""
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


def headless_chromium(page: str | os.PathLike, fragment: str = "", *, screenshot: str | os.PathLike | None = None,
                      window: tuple[int, int] = (1280, 1600), timeout: float = 120.0) -> str:
    """Load ``page`` (a local file) in headless Chromium, ``#fragment`` appended; returns the DOM after the
    page's scripts ran (``--dump-dom``), or, with ``screenshot``, writes that PNG and returns "".

    Raises FileNotFoundError when no browser is installed or the page does not exist, RuntimeError when
    the browser fails (its stderr tail in the message).
    """
    exe = find_chromium()
    if exe is None:
        raise FileNotFoundError(f"no Chromium found (looked for {', '.join(CHROMIUM_NAMES)} on PATH); "
                                "on Debian: apt-get install -y chromium")
    path = Path(page).resolve()
    if not path.is_file():
        raise FileNotFoundError(f"page not found: {path}")
    url = path.as_uri() + (f"#{fragment.lstrip('#')}" if fragment else "")
    with tempfile.TemporaryDirectory(prefix="auv-chromium-") as profile:
        cmd = [exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}"]
        if screenshot is not None:
            cmd += [f"--screenshot={Path(screenshot).resolve()}", f"--window-size={window[0]},{window[1]}"]
        else:
            cmd += ["--dump-dom"]
        proc = subprocess.run([*cmd, url], capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0 or (screenshot is not None and not Path(screenshot).is_file()):
        raise RuntimeError(f"{exe} failed (exit {proc.returncode}) on {url}: {proc.stderr[-1500:]}")
    return "" if screenshot is not None else proc.stdout
