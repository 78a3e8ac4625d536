"""Leaderboard: metrics on hand-made series, reproducibility, resume, user policies, errors, reward report."""

from __future__ import annotations

import importlib.util
import json
import math
import os
import sys
import textwrap

import numpy as np
import pytest

from auv_formation_env.leaderboard import episode as E
from auv_formation_env.leaderboard import metrics as M
from auv_formation_env.leaderboard import registry as P
from auv_formation_env.leaderboard import runner as R
from auv_formation_env.leaderboard import store as S
from auv_formation_env.leaderboard.scenarios import LEADERBOARD_SCENARIOS, Scenario, get_scenario, resolve_scenarios

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HAS_PD = "pd:tuned" in P.available_policies()


def _load_script(name):
    spec = importlib.util.spec_from_file_location(f"_lb_script_{name}", os.path.join(ROOT, "scripts", f"{name}.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _strip_timing(records):
    return {r["key"]: {k: v for k, v in r.items() if k != "timing"} for r in records}


# ---------------------------------------------------------------------------------------------------
# metrics on hand-made trajectories


def test_convergence_time_cases():
    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    # re-excursion: below at t=1, above again at t=2, below for good from t=3
    assert M.convergence_time(t, [5.0, 0.5, 2.0, 0.8, 0.9]) == 3.0
    # never: the last sample is above tol
    assert M.convergence_time(t, [5.0, 0.5, 0.2, 0.1, 1.5]) == math.inf
    # always below: the first sample time; exactly tol counts as converged
    assert M.convergence_time(t, [1.0, 0.5, 0.2, 0.1, 0.0]) == 0.0
    # NaN counts as above
    assert M.convergence_time(t, [0.1, np.nan, 0.2, 0.1, 0.0]) == 2.0
    # per AUV, other tol
    err = np.array([[5.0, 0.1], [4.0, 0.1], [1.9, 3.0], [1.5, 0.1], [1.2, 0.1]])
    np.testing.assert_array_equal(M.convergence_time(t, err, tol=2.0), [2.0, 3.0])


def test_rms_iae_window():
    t = np.arange(5) * 0.5
    err = np.array([[5.0, 5.0], [0.5, 4.0], [2.0, 3.0], [0.8, 2.0], [0.9, 1.5]])
    tc = M.convergence_time(t, err)
    assert tc[0] == 1.5 and tc[1] == math.inf
    w = M.evaluation_window(t, tc)
    # converged AUV: from t_conv on; unconverged: the last half (samples 2, 3, 4 of 5)
    np.testing.assert_array_equal(w[:, 0], [False, False, False, True, True])
    np.testing.assert_array_equal(w[:, 1], [False, False, True, True, True])
    rms = M.rms_error(err, w)
    assert rms[0] == pytest.approx(math.sqrt((0.8**2 + 0.9**2) / 2))
    assert rms[1] == pytest.approx(math.sqrt((9 + 4 + 2.25) / 3))
    ia = M.iae(err, w, dt=0.5)
    np.testing.assert_allclose(ia, [(0.8 + 0.9) * 0.5, (3.0 + 2.0 + 1.5) * 0.5])


def test_effort_metrics():
    dt = 0.5
    tau = np.zeros((5, 1, 3))
    tau[:, 0, 0] = [0.0, 1.0, 3.0, 6.0, 10.0]
    tau[:, 0, 2] = [0.0, 0.0, 0.0, -1.0, 0.0]
    # second half tau[5 // 2:]: X 3, 6, 10 -> |dX| / dt = 6, 8; N 0, -1, 0 -> 2, 2; L1 sum 8, 10 -> mean 9
    assert M.chattering_index(tau, dt)[0] == pytest.approx(9.0)
    const = np.tile(np.array([1.0, 2.0, 2.0]), (3, 2, 1))  # |tau|^2 = 9, 3 steps, 2 AUVs
    np.testing.assert_allclose(M.control_energy(const, dt), [13.5, 13.5])
    nu = np.zeros((3, 2, 3))
    nu[..., 0] = 1.0
    nu[:, 1, 0] = -1.0  # negative power counts by its magnitude
    np.testing.assert_allclose(M.control_work(const, nu, dt), [1.5, 1.5])
    action = np.zeros((4, 2, 3))
    action[0, 0, 1] = 0.9995
    action[1, 1, 2] = -1.0
    action[2, 0, 0] = 0.998  # below the 0.999 level
    assert M.saturation_fraction(action) == pytest.approx(2 / 8)
    coll = np.array([[False, False], [True, True], [False, True]])
    assert M.collision_count(coll) == 2
    assert M.episode_return(np.array([[-1.0, -2.0], [-1.0, -2.0]])) == pytest.approx(-3.0)


def test_episode_metrics_and_termination():
    t = np.arange(4) * 1.0
    err = np.array([[3.0], [0.5], [0.4], [0.3]])
    k = 3
    series = {
        "t": t, "pos_error": err, "formation_error": np.zeros((4, 1)), "consensus_error": -np.ones((4, 1)),
        "tau": np.ones((k, 1, 3)), "action": np.zeros((k, 1, 3)), "nu": np.zeros((k, 1, 3)),
        "collision": np.zeros((k, 1), bool), "reward": -np.ones((k, 1)), "horizon_s": 3.0,
    }
    m = M.episode_metrics(series, dt=1.0)
    assert m["t_conv_per_auv"] == [1.0] and m["conv_frac"] == 1.0 and m["t_conv"] == 1.0
    assert m["consensus_error"] == 1.0 and m["energy"] == pytest.approx(9.0) and m["return"] == -3.0
    assert m["completion"] == 1.0
    m = M.episode_metrics(series, dt=1.0, terminated=True)  # a terminated episode never converged
    assert m["t_conv_per_auv"] == [None] and m["conv_frac"] == 0.0 and m["t_conv"] == 3.0


def test_bootstrap_and_ranks():
    m, lo, hi = M.bootstrap_ci([1.0, 2.0, 3.0, 4.0])
    assert m == 2.5 and lo <= m <= hi and (lo, hi) == M.bootstrap_ci([1.0, 2.0, 3.0, 4.0])[1:]
    assert M.bootstrap_ci([2.0]) == (2.0, 2.0, 2.0)
    assert all(math.isnan(x) for x in M.bootstrap_ci([None, float("inf")]))
    ranks = M.rank_table({"a": {"x": 1.0, "y": 1.0, "z": 3.0, "w": None}, "b": {"x": 5.0, "y": 1.0}})
    assert ranks["a"] == {"w": 4.0, "x": 1.5, "y": 1.5, "z": 3.0}
    assert ranks["b"] == {"w": 3.5, "x": 2.0, "y": 1.0, "z": 3.5}
    assert M.mean_rank(ranks)["y"] == 1.25


# ---------------------------------------------------------------------------------------------------
# scenarios and policies


def test_scenario_suite():
    expected = {"paper_circle", "paper_sinusoid", "payload_step", "current_constant", "current_turbulent",
                "lossy_acoustics", "sparse_range_limited", "fleet_wedge_10", "underactuated"}
    assert expected <= set(LEADERBOARD_SCENARIOS)
    for s in LEADERBOARD_SCENARIOS.values():
        cfg = s.config()
        assert cfg.max_cycles == s.horizon and len(s.seeds) >= 1
        if not s.name.startswith("paper"):
            assert cfg.dt == 0.5 and cfg.actuator_limits
    assert LEADERBOARD_SCENARIOS["underactuated"].config().action_mode == "thrust_yaw"
    assert LEADERBOARD_SCENARIOS["fleet_wedge_10"].config().n_agents == 10
    quick = resolve_scenarios(quick=True)
    assert all(len(s.seeds) <= 2 for s in quick)
    assert quick[0].fingerprint() != get_scenario(quick[0].name).fingerprint()


def test_bad_input_errors(tmp_path):
    with pytest.raises(ValueError, match="unknown policy 'nope'.*zero"):
        P.check_policy("nope")
    with pytest.raises(ValueError, match="unknown scenario 'nowhere'.*payload_step"):
        get_scenario("nowhere")
    with pytest.raises(ValueError, match="cannot import module"):
        P.check_policy("no_such_module_xyz:Policy")
    with pytest.raises(ValueError, match="unknown agent .no_such_agent."):
        P.check_policy("agent:no_such_agent")
    missing = str(tmp_path / "missing.zip")
    with pytest.raises(FileNotFoundError, match="missing.zip"):
        P.check_policy(missing)
    corrupt = tmp_path / "corrupt.zip"
    corrupt.write_bytes(b"this is not a zip file")
    with pytest.raises(ValueError, match="corrupt.zip"):
        P.check_policy(str(corrupt))
    with pytest.raises(ValueError, match="unknown policy"):
        R.run_leaderboard(["zero", "nope"], ["payload_step"], out_dir=str(tmp_path / "o"), progress=False)
    lb = _load_script("leaderboard")
    assert lb.main(["--policies", "zero", "--scenarios", "nowhere", "--out", str(tmp_path / "o")]) == 2
    assert lb.main(["--policies", str(corrupt), "--out", str(tmp_path / "o")]) == 2


# ---------------------------------------------------------------------------------------------------
# runner: reproducibility, resume, user policies


def _policies():
    return ["zero", "random"] + (["pd:tuned"] if HAS_PD else [])


def test_same_seeds_identical_records(tmp_path):
    kw = dict(seeds=2, horizon_scale=0.1, progress=False, plots=False)
    a = R.run_leaderboard(_policies(), ["payload_step", "underactuated"], out_dir=str(tmp_path / "a"), workers=1,
                          **kw)
    b = R.run_leaderboard(_policies(), ["payload_step", "underactuated"], out_dir=str(tmp_path / "b"), workers=2,
                          **kw)
    ra, rb = _strip_timing(a["records"]), _strip_timing(b["records"])
    assert len(ra) == len(_policies()) * 2 * 2
    assert ra == rb
    assert all(r["status"] == "ok" for r in ra.values())
    assert a["table"] == b["table"]  # the ranking table holds no wall times
    for name in ("leaderboard.md", "leaderboard.csv", "episodes.jsonl"):
        assert os.path.getsize(tmp_path / "a" / name) > 0


def test_interrupted_run_resumes(tmp_path):
    out = str(tmp_path / "run")
    kw = dict(seeds=2, horizon_scale=0.1, progress=False, plots=False, workers=1, out_dir=out)
    part = R.run_leaderboard(["zero", "random"], ["payload_step", "lossy_acoustics"], max_episodes=3, **kw)
    assert len(part["records"]) == 3 and not part["complete"]
    path = os.path.join(out, S.EPISODES_FILE)
    with open(path) as fh:
        first = fh.read().splitlines()
    with open(path, "a") as fh:  # killed in the middle of writing a record
        fh.write('{"key": "payload_step|zero|1')
    full = R.run_leaderboard(["zero", "random"], ["payload_step", "lossy_acoustics"], **kw)
    assert full["complete"] and len(full["records"]) == 8
    lines = open(path).read().splitlines()
    keys = [json.loads(x)["key"] for x in lines]
    assert len(keys) == len(set(keys)) == 8  # nothing duplicated or lost, the torn line dropped
    assert lines[:3] == first  # finished episodes were kept, not re-run
    again = R.run_leaderboard(["zero", "random"], ["payload_step", "lossy_acoustics"], **kw)
    assert len(open(path).read().splitlines()) == 8 and again["complete"]


USER_MODULE = """
import numpy as np


class HoldPolicy:
    '''Constant surge thrust, 3-D actions only.'''

    def __init__(self, config):
        self.agents = [f"auv_{i}" for i in range(config.n_agents)]

    def reset(self, seed=None):
        pass

    def __call__(self, observations, infos):
        return {a: np.array([0.2, 0.0, 0.0], dtype=np.float32) for a in self.agents}


class NoArgPolicy:
    def __call__(self, observations, infos):
        return {a: np.zeros(3, dtype=np.float32) for a in observations}
"""


def test_user_policy_in_table(tmp_path, monkeypatch):
    mod_dir = tmp_path / "mods"
    mod_dir.mkdir()
    (mod_dir / "lb_user_policy.py").write_text(textwrap.dedent(USER_MODULE))
    monkeypatch.syspath_prepend(str(mod_dir))
    pols = ["zero", "lb_user_policy:HoldPolicy", "lb_user_policy:NoArgPolicy"]
    s = R.run_leaderboard(pols, ["payload_step", "underactuated"], seeds=1, horizon_scale=0.05, workers=2,
                          out_dir=str(tmp_path / "o"), progress=False, plots=True)
    assert "`lb_user_policy:HoldPolicy`" in s["table"]
    assert "`lb_user_policy:HoldPolicy`" in open(tmp_path / "o" / "leaderboard.md").read()
    cells = s["cells"]["payload_step"]
    assert cells["lb_user_policy:HoldPolicy"]["status"] == "ok"
    assert cells["lb_user_policy:NoArgPolicy"]["status"] == "ok"
    # 3-D actions under thrust_yaw: reported as skipped, not crashed
    under = s["cells"]["underactuated"]["lb_user_policy:HoldPolicy"]
    assert under["status"] == "skipped" and "shape" in under["reasons"][0]
    assert "Skipped" in s["markdown"]
    assert any(p.endswith(".png") for p in s["paths"]["plots"])


# ---------------------------------------------------------------------------------------------------
# reward report


def test_reward_report_weights(tmp_path, monkeypatch):
    rr = _load_script("reward_report")
    (tmp_path / "lb_user_reward.py").write_text("def rew(terms):\n    return -2.0 * terms['cost_tracking']\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    base = rr.reward_report("zero", "payload_step", horizon=40)
    alt = rr.reward_report("zero", "payload_step", horizon=40, weights={"tracking": 2.0, "effort": 0.0},
                           reward_fn=rr.load_reward_fn("lb_user_reward:rew"))
    assert base["terms_check_max_abs_diff"] < 1e-12
    assert base["terms"]["total"]["sum_fleet_mean"] == pytest.approx(base["env_return_fleet_mean"])
    tr = base["terms"]["tracking"]["sum_fleet_mean"]
    assert tr < 0
    a = alt["alternative"]["terms"]
    assert a["tracking"]["sum_fleet_mean"] == pytest.approx(2 * tr)
    assert a["effort"]["sum_fleet_mean"] == 0.0
    expected = base["terms"]["total"]["sum_fleet_mean"] + tr - base["terms"]["effort"]["sum_fleet_mean"]
    assert a["total"]["sum_fleet_mean"] == pytest.approx(expected)
    assert alt["reward_fn"]["sum_fleet_mean"] == pytest.approx(2 * tr)
    out = tmp_path / "rep.json"
    assert rr.main(["--policy", "zero", "--scenario", "payload_step", "--horizon", "20", "--weights",
                    "tracking=2", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["alternative"]["weights"]["tracking"] == 2.0
    assert rr.main(["--policy", "zero", "--weights", "bogus=1", "--out", str(out)]) == 2
    assert "lb_user_reward" in sys.modules


@pytest.mark.skipif(not P.agent_names(), reason="agents ships no checkpoint")
def test_shipped_agent_runs_or_is_skipped():
    name = P.agent_names()[0]
    assert P.check_policy(name) == "agent"
    for scen in ("payload_step", "fleet_wedge_10", "underactuated"):
        s = get_scenario(scen).with_(seeds=(get_scenario(scen).seeds[0],), horizon=20)
        rec, _ = E.run_episode(name, s, s.seeds[0])
        assert rec["status"] in ("ok", "skipped"), rec["reason"]
        if rec["status"] == "skipped":
            assert rec["reason"]


# ---------------------------------------------------------------------------------------------------
# leader-referenced metric and confidence intervals


def test_leader_lag_metric_in_metres():
    theta = np.array([[0.0, 0.0], [1.0, 0.5], [2.0, 0.5]])
    lead = np.array([0.0, 1.0, 2.0])
    rate = np.array([0.1, 0.1, 0.0])  # a stopped leader's samples count 0
    # |dtheta| * speed / rate: [0, 0] [0, 0.5 * 10] [0, 0] (stopped) -> mean 5 / 6
    assert M.leader_lag(theta, lead, rate, speed=1.0) == pytest.approx(5.0 / 6.0)
    assert M.leader_lag(theta, np.repeat(lead[:, None], 2, axis=1), np.repeat(rate[:, None], 2, axis=1), 2.0) \
        == pytest.approx(10.0 / 6.0)


def _frozen_and_live(horizon=150):
    env = (("leader_access", "first"), ("packet_loss", 0.999999))
    frozen = Scenario("frozen", "followers hear nothing", env, (7,), horizon)
    live = Scenario("live", "every follower sees the leader", (("leader_access", "all"), env[1]), (7,), horizon)
    return frozen, live


def test_followers_on_a_frozen_reference_score_badly_on_leader_lag():
    frozen, live = _frozen_and_live()
    rf, _ = E.run_episode("pd:tuned", frozen, 7)
    rl, _ = E.run_episode("pd:tuned", live, 7)
    assert rf["status"] == rl["status"] == "ok", (rf["reason"], rl["reason"])
    mf, ml = rf["metrics"], rl["metrics"]
    # the frozen fleet tracks its own (frozen) slots about as well, yet trails the leader by metres
    assert mf["final_error"] < 5.0
    assert mf["leader_lag"] > 5.0 and mf["leader_lag"] > 10 * ml["leader_lag"]


def test_mean_rank_ci_is_a_stratified_bootstrap():
    values = {"s1": {"a": [1.0, 1.1, 0.9], "b": [2.0, 2.1, 1.9], "c": []},
              "s2": {"a": [1.0, 3.0, 1.0], "b": [2.0, 1.5, 2.5], "c": [5.0]}}
    ci = M.mean_rank_ci(values, n_boot=400)
    assert ci["a"] == (1.0, pytest.approx(ci["a"][1])) and ci["a"][0] <= 1.5 <= ci["a"][1] + 1e-9
    assert ci["c"] == (3.0, 3.0)  # last everywhere whatever the resample
    assert ci["a"][0] < ci["b"][1]
    higher = M.mean_rank_ci(values, lower_is_better=False, n_boot=400)
    assert higher["c"] == (2.0, 2.0)  # best in s2 (5.0), last in s1 (skipped)


def test_paired_difference_ci():
    a = {1: 1.0, 2: 2.0, 3: 3.0, 4: None}
    b = {1: 2.0, 2: 3.0, 3: 4.1, 5: 9.0}
    d = M.paired_difference_ci(a, b, n_boot=500)
    assert d["paired"] and d["n"] == 3 and d["mean"] == pytest.approx(-1.0333333)
    assert d["high"] < 0.0
    u = M.paired_difference_ci({1: 1.0, 2: 3.0}, {7: 2.0, 8: 2.0}, n_boot=500)
    assert not u["paired"] and u["mean"] == pytest.approx(0.0) and u["low"] < 0.0 < u["high"]
    assert M.paired_difference_ci({}, b)["n"] == 0


def test_report_shows_mean_rank_ci_and_learned_vs_best_classical():
    from auv_formation_env.leaderboard import report

    scen = [get_scenario("payload_step"), get_scenario("current_constant")]

    def rec(s, p, seed, v):
        return {"scenario": s, "policy": p, "seed": seed, "status": "ok", "reason": "",
                "metrics": {"rms_error": v}}

    records = [rec(s.name, p, seed, v + 0.01 * seed) for s in scen for seed in range(5)
               for p, v in (("pd:tuned", 1.0), ("asmc:tuned", 2.0), ("agent:ppo", 0.5))]
    summary = report.summarize(records, scen, ["pd:tuned", "asmc:tuned", "agent:ppo"])
    assert summary["mean_rank"]["agent:ppo"] == 1.0 and summary["mean_rank_ci"]["agent:ppo"] == (1.0, 1.0)
    vs = summary["vs_best_classical"]["payload_step"]["agent:ppo"]
    assert vs["best_classical"] == "pd:tuned" and vs["paired"] and vs["n"] == 5
    assert vs["mean"] == pytest.approx(-0.5) and vs["better"] is True
    md = report.to_markdown(summary)
    assert "mean rank 95 % CI" in md and "## Learned vs best classical" in md
    assert "| payload_step | `agent:ppo` | `pd:tuned` | -0.5 [-0.5, -0.5] | 5 | better |" in md


def test_one_seed_gives_no_verdict():
    from auv_formation_env.leaderboard import report

    scen = [get_scenario("paper_circle")]
    records = [{"scenario": "paper_circle", "policy": p, "seed": 0, "status": "ok", "reason": "",
                "metrics": {"rms_error": v}} for p, v in (("pd:tuned", 0.1), ("agent:ppo", 4.0))]
    summary = report.summarize(records, scen, ["pd:tuned", "agent:ppo"])
    vs = summary["vs_best_classical"]["paper_circle"]["agent:ppo"]
    assert vs["n"] == 1 and vs["better"] is None and vs["mean"] == pytest.approx(3.9)
    assert "| 1 | no verdict (1 seed) |" in report.to_markdown(summary)
