"""The static leaderboard page in a real browser (headless Chromium), its plots and output folders.

A tiny leaderboard (2 policies x 2 scenarios x 2 seeds, horizons x 0.1) is run once; the browser loads
``leaderboard.html`` from ``file://`` with ``--dump-dom`` and the test reads the DOM after the page's
scripts ran: rows, sorting (from the URL hash and from real header clicks), the scenario switch and a
skipped cell's reason. The browser tests skip only when no Chromium is installed
(``apt-get install -y chromium``).
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import shutil
import textwrap
from html.parser import HTMLParser

import numpy as np
import pytest

from auv_formation_env.leaderboard import page as H
from auv_formation_env.leaderboard import report
from auv_formation_env.leaderboard import runner as R

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENARIOS = ["payload_step", "underactuated"]
HOLD = "lb_page_policy:HoldPolicy"
POLICIES = ["zero", HOLD]
HOLD_MODULE = '''
import numpy as np


class HoldPolicy:
    """A constant 3-D surge push: runs fully actuated scenarios, is skipped on thrust_yaw (2-D actions)."""

    def __init__(self, config):
        self.agents = [f"auv_{i}" for i in range(config.n_agents)]

    def __call__(self, observations, infos):
        return {a: np.array([0.3, 0.0, 0.0]) for a in observations}
'''
needs_chromium = pytest.mark.skipif(H.find_chromium() is None,
                                    reason="Chromium is not installed (Debian: apt-get install -y chromium)")


@pytest.fixture(scope="module")
def board(tmp_path_factory):
    """Run the tiny leaderboard once; a stale plot and a foreign file are planted in plots/ first."""
    base = tmp_path_factory.mktemp("page")
    (base / "mods").mkdir()
    (base / "mods" / "lb_page_policy.py").write_text(textwrap.dedent(HOLD_MODULE))
    out = base / "board"
    (out / "plots").mkdir(parents=True)
    (out / "plots" / "bars_gone_scenario.png").write_bytes(b"stale")
    (out / "plots" / "notes.txt").write_text("not a report file")
    with pytest.MonkeyPatch.context() as mp:
        mp.syspath_prepend(str(base / "mods"))
        summary = R.run_leaderboard(POLICIES, SCENARIOS, seeds=2, horizon_scale=0.1, workers=1, out_dir=str(out),
                                    progress=False, plots=True)
    return summary, out


def primary_mean(summary: dict, scenario: str, policy: str) -> float | None:
    cell = summary["cells"][scenario][policy]
    return cell["agg"][summary["primary"]]["mean"] if cell["status"] == "ok" else None


class PageDom(HTMLParser):
    """What the tests read from a DOM dump: ranking row order, scenario panels, headers, skipped cells."""

    def __init__(self, text: str) -> None:
        super().__init__()
        self.rows: list[str] = []
        self.panels: dict[str, bool] = {}  # scenario -> visible
        self.sorted_by: dict[str, str] = {}  # header column -> aria-sort
        self.body: dict[str, str] = {}
        self.status_titles: list[str] = []
        self.feed(text)

    def handle_starttag(self, tag: str, attrs: list) -> None:
        a = {k: (v or "") for k, v in attrs}
        if tag == "tr" and "data-policy" in a:
            self.rows.append(a["data-policy"])
        elif tag == "section" and "scenario-panel" in a.get("class", ""):
            self.panels[a["data-scenario"]] = "hidden" not in a
        elif tag == "th" and "aria-sort" in a:
            self.sorted_by[a["data-col"]] = a["aria-sort"]
        elif tag == "body":
            self.body = a
        elif tag == "td" and "status" in a.get("class", "").split():
            self.status_titles.append(a.get("title", ""))


# ---------------------------------------------------------------------------------------------------
# the files (no browser)


def test_page_files_and_embedded_data(board):
    summary, out = board
    page = out / H.PAGE_FILE
    assert page.is_file() and (out / "leaderboard.md").is_file()  # next to the Markdown
    text = page.read_text(encoding="utf-8")
    # offline: nothing is fetched from the network, the images are files beside the page
    assert not re.search(r"""(?:src|href)\s*=\s*["']?(?:https?:)?//""", text)
    srcs = re.findall(r'<img src="([^"]+)"', text)
    assert srcs and all((out / s).is_file() for s in srcs)
    data = json.loads(re.search(r'<script type="application/json" id="leaderboard-data">(.*?)</script>', text,
                                re.S).group(1))
    assert data["scenarios"] == SCENARIOS
    assert [p["name"] for p in data["policies"]] == summary["policies"]
    for p in data["policies"]:
        ranks = [summary["ranks"][s][p["name"]] for s in SCENARIOS]
        assert p["mean_rank"] == pytest.approx(np.mean(ranks))
        assert p["mean_rank_low"] <= p["mean_rank"] <= p["mean_rank_high"]
    hold = next(p for p in data["policies"] if p["name"] == HOLD)
    assert hold["cells"]["underactuated"]["status"] == "skipped"
    assert "shape" in " ".join(hold["cells"]["underactuated"]["reasons"])
    prov = data["provenance"]
    assert re.fullmatch(r"[0-9a-f]{40}( \(\+ uncommitted changes\))?|unknown", prov["git_commit"])
    assert prov["seeds"] == {s: summary["scenario_info"][s]["seeds"] for s in SCENARIOS}
    assert prov["episodes"]["ok"] + prov["episodes"]["skipped"] == len(summary["records"]) == 8
    assert prov["versions"]["numpy"] == np.__version__
    # definitions come from the metrics docstring, trajectories are SVG polylines of saved episodes
    assert "first sample time" in text and "Caveat: every step" in text
    assert text.count("<svg class=traj") >= 2 and "<polyline" in text


def test_stale_plots_removed_foreign_files_kept(board):
    _, out = board
    assert not (out / "plots" / "bars_gone_scenario.png").exists()
    assert (out / "plots" / "notes.txt").read_text() == "not a report file"
    assert sorted(os.listdir(out / "plots")) == sorted(
        ["notes.txt"] + [f"{k}_{s}.png" for s in SCENARIOS for k in ("bars", "traj")
                         if k == "bars" or os.path.exists(out / "plots" / f"traj_{s}.png")])


def test_trajectory_svg_units_and_tracks():
    t = np.linspace(0, 1, 50)
    xy = np.stack([np.stack([10 * t, 5 * t + i], axis=-1) for i in range(3)], axis=1)  # (50, 3, 2)
    svg = H.trajectory_svg(xy, xy + 1.0)
    assert svg.count('class=track') == 3 and svg.count('class=slot') == 3
    assert " m</text>" in svg and "x: " in svg and "y: " in svg
    assert "no finite" in H.trajectory_svg(np.full((5, 1, 2), np.nan), np.full((5, 1, 2), np.nan))


def test_axis_scale_choices():
    assert report.axis_scale([0.0, 1.3e5, 3.7e11]) == ("log", None)  # energy: zero policy beside random
    assert report.axis_scale([1.0, 2.0, 30.0]) == ("linear", None)
    assert report.axis_scale([-1735.0, -4.7]) == ("symlog", 4.7)  # return of an early-terminated run
    assert report.axis_scale([0.0, 0.0]) == ("zero", None)
    assert report.axis_scale([float("nan"), None]) == ("empty", None)


def test_quick_run_gets_its_own_folder():
    spec = importlib.util.spec_from_file_location("_lb_page_script", os.path.join(ROOT, "scripts", "leaderboard.py"))
    lb = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(lb)
    argv, out = lb.resolve_out(["--quick"])
    assert out == lb.QUICK_OUT != R.DEFAULT_OUT and argv[-2:] == ["--out", lb.QUICK_OUT]
    assert lb.resolve_out(["--quick", "--out", "elsewhere"]) == (["--quick", "--out", "elsewhere"], "elsewhere")
    assert lb.resolve_out(["-p", "zero"]) == (["-p", "zero"], R.DEFAULT_OUT)


# ---------------------------------------------------------------------------------------------------
# in the browser


@needs_chromium
def test_browser_rows_default_order_and_skipped_reason(board):
    summary, out = board
    dom = PageDom(H.headless_chromium(out / H.PAGE_FILE))
    assert dom.rows == summary["policies"]  # mean rank ascending
    assert dom.body["data-state"] == f"sort=mean_rank&dir=asc&scenario={SCENARIOS[0]}"
    assert dom.sorted_by == {"mean_rank": "ascending"}
    assert dom.panels == {SCENARIOS[0]: True, SCENARIOS[1]: False}
    assert any(t.startswith("skipped: the policy cannot run this scenario") and "shape" in t
               for t in dom.status_titles)


@needs_chromium
@pytest.mark.parametrize("direction", ["asc", "desc"])
def test_browser_sort_from_hash(board, direction):
    summary, out = board
    scen = SCENARIOS[0]
    dom = PageDom(H.headless_chromium(out / H.PAGE_FILE, f"sort={scen}&dir={direction}&scenario={SCENARIOS[1]}"))
    expected = sorted(POLICIES, key=lambda p: primary_mean(summary, scen, p), reverse=direction == "desc")
    assert dom.rows == expected
    assert dom.sorted_by == {scen: "ascending" if direction == "asc" else "descending"}
    assert dom.panels == {SCENARIOS[0]: False, SCENARIOS[1]: True}
    # a skipped policy sorts last in both directions
    dom = PageDom(H.headless_chromium(out / H.PAGE_FILE, f"sort={SCENARIOS[1]}&dir={direction}"))
    assert dom.rows[-1] == HOLD


@needs_chromium
def test_browser_clicks_and_switcher(board, tmp_path):
    """Real click / change events (dispatched by a harness script in a copy of the page) run the handlers."""
    summary, out = board
    harness = textwrap.dedent("""
        <script>
        var th = document.querySelector('#ranking th[data-col="payload_step"]');
        th.click(); th.click();  // first click: ascending (lower is better), second: descending
        var sel = document.getElementById("scenario-select");
        sel.value = "underactuated"; sel.dispatchEvent(new Event("change"));
        document.body.setAttribute("data-hash", location.hash);
        </script>
        """)
    copy = out / "page_clicks.html"
    copy.write_text((out / H.PAGE_FILE).read_text(encoding="utf-8").replace("</body>", harness + "</body>"),
                    encoding="utf-8")
    dom = PageDom(H.headless_chromium(copy))
    copy.unlink()
    expected = sorted(POLICIES, key=lambda p: primary_mean(summary, "payload_step", p), reverse=True)
    assert dom.rows == expected
    assert dom.sorted_by == {"payload_step": "descending"}
    assert dom.panels == {"payload_step": False, "underactuated": True}
    assert dom.body["data-hash"] == "#sort=payload_step&dir=desc&scenario=underactuated"


@needs_chromium
def test_browser_screenshot(board, tmp_path):
    from PIL import Image

    _, out = board
    shot = tmp_path / "leaderboard.png"
    assert H.headless_chromium(out / H.PAGE_FILE, screenshot=shot, window=(1280, 1600)) == ""
    with Image.open(shot) as im:
        assert im.size == (1280, 1600)
        assert len(np.unique(np.asarray(im.convert("RGB")).reshape(-1, 3), axis=0)) > 50, "blank screenshot"


@needs_chromium
def test_missing_page_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="page not found.*nope.html"):
        H.headless_chromium(tmp_path / "nope.html")


def test_missing_browser_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setattr(shutil, "which", lambda name: None)
    with pytest.raises(FileNotFoundError, match="no Chromium found.*apt-get install -y chromium"):
        H.headless_chromium(tmp_path / "nope.html")
