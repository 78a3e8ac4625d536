"""Acceptance tests of the classical baselines (``baselines/``): convergence, invariants I9/I10 (spec §7),
payload estimation, chattering, no privileged reads, registry, and robustness (N = 5, wedge, lossy comms)."""

from __future__ import annotations

import ast
import copy
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]

from auv_formation_env.baselines import REGISTRY, BaseController, make_controller  # noqa: E402

from auv_formation_env import (  # noqa: E402
    auv_formation_v0,  # noqa: E402
    baselines,  # noqa: E402
)
from auv_formation_env.config import SCENARIOS  # noqa: E402

CIRCLE_PAYLOAD = SCENARIOS["paper_circle"]["payload_events"]


def _env(**kw):
    base = {"scenario": "paper_circle", "payload_events": (), "privileged_info": True}
    base.update(kw)
    return auv_formation_v0.parallel_env(**base)


def _check_actions(actions: dict, env) -> None:
    for ag, a in actions.items():
        assert a.dtype == np.float32
        assert a.shape == env.action_space(ag).shape
        assert np.all(np.isfinite(a)), f"non-finite action for {ag}"
        assert env.action_space(ag).contains(a), f"action out of the space for {ag}: {a}"


def run_loop(env, ctrl, steps=None, stop_within=None, hold=100.0, record=None, check=True):
    """Run the public parallel loop. stop_within: stop once every AUV stayed below that error for ``hold`` s.

    Returns (t_end, errors (K, N)). ``record(ctrl, infos)`` is called after each controller call.
    """
    obs, infos = env.reset(seed=0)
    ctrl.reset(seed=0)
    dt = env.config.dt
    need = int(round(hold / dt))
    streak = 0
    errs = []
    k = 0
    while env.agents and (steps is None or k < steps):
        actions = ctrl(obs, infos)
        if check:
            _check_actions(actions, env)
        if record is not None:
            record(ctrl, infos)
        obs, _, _, _, infos = env.step(actions)
        k += 1
        e = np.array([infos[a]["pos_error"] for a in env.possible_agents])
        errs.append(e)
        if stop_within is not None:
            streak = streak + 1 if np.all(e <= stop_within) else 0
            if streak >= need:
                break
    return k * dt, np.array(errs)


# ------------------------------------------------------------------------------------------ convergence
@pytest.mark.parametrize("name,formation", [("passivity", "paper"), ("pd", "paper")])
def test_tuned_converges_on_paper_circle(name, formation):
    """SMC and ASMC: see the two 600 s runs below (one run serves convergence, payload and chattering)."""
    env = _env(formation=formation)
    ctrl = make_controller(name, env.config, preset="tuned")
    t_end, errs = run_loop(env, ctrl, stop_within=1.0, hold=100.0)
    assert t_end < 1800.0, f"{name} did not keep every AUV within 1 m for 100 s before 1800 s"
    assert np.all(errs[-1] <= 1.0)


ASMC_HORIZON = 6000  # steps = 600 s: 150 s after the payload event at 450 s (the estimate settles in ~50 s)


@pytest.fixture(scope="module")
def asmc_circle_run():
    """ASMC tuned on the paper circle with the paper's payload events (+20/+30/+50 kg at 450 s), run to 600 s.

    The full 1800 s run is in the reproduction report (scripts/reproduce_paper.py); 600 s keeps the suite fast.
    """
    env = _env(formation="none", payload_events=CIRCLE_PAYLOAD, max_cycles=ASMC_HORIZON)
    ctrl = make_controller("asmc", env.config, preset="tuned")
    taus, truth = [], []

    def rec(c, infos):
        taus.append(c.last_tau.copy())
        truth.append([infos[a]["truth_payload_mass"] for a in env.possible_agents])  # test-side only

    t_end, errs = run_loop(env, ctrl, record=rec)
    return {"ctrl": ctrl, "errs": errs, "tau": np.array(taus), "truth": np.array(truth), "dt": env.config.dt}


def chattering_index(tau: np.ndarray, dt: float) -> np.ndarray:
    """mean |tau_k+1 - tau_k| / dt over the second half, summed over X, Y, N, per AUV (spec §6.3)."""
    half = tau.shape[0] // 2
    return np.mean(np.abs(np.diff(tau[half:], axis=0)), axis=0).sum(axis=-1) / dt


def test_asmc_tuned_converges_and_estimates_payload(asmc_circle_run):
    errs = asmc_circle_run["errs"]
    assert errs.shape[0] == ASMC_HORIZON
    # within 1 m for >= 100 s and at the end (the 20-50 kg payload barely perturbs tracking, spec §2)
    assert _stayed_within(errs, 1.0, 1000)
    est = asmc_circle_run["ctrl"].estimate
    truth = np.array([20.0, 30.0, 50.0])
    assert np.all(np.abs(est - truth) <= 0.1 * truth), f"estimate {est} vs truth {truth}"


def _stayed_within(errs: np.ndarray, tol: float, hold_steps: int) -> bool:
    """Every AUV within tol for hold_steps consecutive steps at some point (and at the end)."""
    ok = np.all(errs <= tol, axis=1).astype(int)
    run = np.convolve(ok, np.ones(hold_steps, dtype=int), mode="valid")
    return bool(run.max() == hold_steps and ok[-1])


def test_smc_tuned_converges_and_chatters_far_more_than_asmc(asmc_circle_run):
    env = _env(formation="none", payload_events=CIRCLE_PAYLOAD, max_cycles=ASMC_HORIZON)
    smc = make_controller("smc", env.config, preset="tuned", switch="sgn")
    taus = []
    _, errs = run_loop(env, smc, record=lambda c, i: taus.append(c.last_tau.copy()))
    assert _stayed_within(errs, 1.0, 1000), "SMC tuned: not within 1 m for 100 s"
    dt = asmc_circle_run["dt"]
    c_sgn = chattering_index(np.array(taus), dt)
    c_asmc = chattering_index(asmc_circle_run["tau"], dt)
    assert np.all(c_asmc * 100.0 <= c_sgn), f"chattering ASMC {c_asmc} vs SMC-sgn {c_sgn}"


# ------------------------------------------------------------------------------------------ invariants
def test_i9_smc_reaching_law_paper_gains():
    """|s_j(t)| = (|s_j0| + k/w) e^{-w t} - k/w until 0 (Eq. 46, corrected Eq. 47), exact model, no limits."""
    env = _env(formation="none", max_cycles=1000)
    ctrl = make_controller("smc", env.config, preset="paper")
    ss = []
    run_loop(env, ctrl, record=lambda c, i: ss.append(c.s.copy()))
    s = np.array(ss)
    t = np.arange(len(s)) * env.config.dt
    w, k = ctrl.W, ctrl.K
    s0 = np.abs(s[0])
    pred = np.maximum((s0 + k / w) * np.exp(-w * t[:, None, None]) - k / w, 0.0)
    dev = np.abs(np.abs(s) - pred)
    # zero-order-hold error at dt = 0.1: a relative 1e-4 of |s0| plus a few k dt once s_j reaches zero
    assert np.all(dev <= 2e-4 * s0 + 5e-3), dev.max(axis=0)
    assert np.abs(s[-1, :, 2]).max() < 1e-2  # the heading surface is reached after ~7 s and held


def _i10_pair(dt: float, steps: int):
    ev = tuple((0.0, i, m) for i, m in enumerate((20.0, 30.0, 50.0)))
    out = []
    for name, pe, kw in (("asmc", ev, {"frozen_estimate": (20.0, 30.0, 50.0)}), ("smc", (), {"switch": "sat"})):
        env = _env(formation="none", payload_events=pe, dt=dt, max_cycles=steps)
        ctrl = make_controller(name, env.config, preset="tuned", action_dtype=np.float64, **kw)
        etas, taus = [], []

        def rec(c, infos, etas=etas, taus=taus):
            etas.append(np.array([infos[a]["eta"] for a in sorted(infos)]))
            taus.append(c.last_tau.copy())

        run_loop(env, ctrl, record=rec, check=False)
        out.append((ctrl, np.array(etas), np.array(taus)))
    return out


def test_i10_frozen_asmc_equals_smc_sat():
    """I10: with Delta^ frozen at the true payload, the certainty-equivalence cancellation is exact.

    White-box, exact to 1e-9: on the same state, tau_ASMC = tau_SMC-sat + Delta (B a_b + C_B(nu) nu), so
    M~^-1 (tau_ASMC - C~ nu - D nu) = M^-1 (tau_SMC - C nu - D nu) = a_b. Closed loop: identical up to the
    zero-order hold (the held tau meets M~^-1 vs M^-1 inside a step), i.e. O(dt): the trajectory gap halves
    when dt halves.
    """
    from auv_formation_env.core.vehicle import coriolis_matrix, damping_matrix, mass_diagonal

    (asmc, eta_a, tau_a), (smc, eta_s, tau_s) = _i10_pair(0.1, 300)
    # white-box exactness on states of the run
    env = _env(formation="none")
    a2 = make_controller("asmc", env.config, preset="tuned", frozen_estimate=(20.0, 30.0, 50.0))
    s2 = make_controller("smc", env.config, preset="tuned", switch="sat")
    obs, infos = env.reset(seed=0)
    vp = env.config.vehicle
    dm = np.array([20.0, 30.0, 50.0])
    for _ in range(50):
        a2.act(None, infos)
        s2.act(None, infos)
        nu = a2.last_state.nu
        acc_a = (a2.last_tau - np.einsum("nij,nj->ni", coriolis_matrix(vp, nu, dm) + damping_matrix(vp, nu),
                                         nu)) / mass_diagonal(vp, dm)
        acc_s = (s2.last_tau - np.einsum("nij,nj->ni", coriolis_matrix(vp, nu) + damping_matrix(vp, nu), nu)) / (
            mass_diagonal(vp)
        )
        np.testing.assert_allclose(acc_a, acc_s, rtol=0, atol=1e-9 * (1 + np.abs(acc_s).max()))
        obs, _, _, _, infos = env.step(s2(obs, infos))
    gap1 = np.abs(eta_a - eta_s).max()
    (_, eta_a2, _), (_, eta_s2, _) = _i10_pair(0.05, 600)
    gap2 = np.abs(eta_a2 - eta_s2).max()
    assert gap1 < 1e-3
    assert 1.6 < gap1 / gap2 < 2.5, (gap1, gap2)


# ------------------------------------------------------------------------------------------ privileged data
def _poison(infos: dict) -> dict:
    bad = copy.deepcopy(infos)
    for a in bad:
        bad[a].update(truth_payload_mass=np.nan, truth_current=np.array([np.nan, 1e9]), truth_theta_leader=-1e9)
        bad[a].update({k: np.nan for k in bad[a] if k.startswith("reward_")})
    return bad


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_controllers_never_read_privileged_fields(name):
    env = _env(scenario="default", payload_events=((5.0, 0, 80.0),), current="constant", current_speed=0.3)
    cfg_other = env.config.replace(payload_events=((1.0, 1, -40.0),), current="gauss_markov", current_speed=0.7)
    c1 = make_controller(name, env.config)
    c2 = make_controller(name, env.config)
    c3 = make_controller(name, cfg_other)  # the payload schedule and the current of the config are not read
    obs, infos = env.reset(seed=3)
    for c in (c1, c2, c3):
        c.reset(seed=3)
    for _ in range(60):
        a1 = c1(obs, infos)
        a2 = c2(obs, _poison(infos))
        a3 = c3(obs, infos)
        for ag in a1:
            assert np.array_equal(a1[ag], a2[ag]) and np.array_equal(a1[ag], a3[ag])
        obs, _, _, _, infos = env.step(a1)


# ------------------------------------------------------------------------------------------ API
def test_registry_matches_controller_files():
    folder = Path(baselines.__file__).parent
    found = {}
    for f in sorted(folder.glob("*.py")):
        if f.name in ("__init__.py", "base.py"):
            continue
        tree = ast.parse(f.read_text())
        classes = [n.name for n in tree.body if isinstance(n, ast.ClassDef)]
        assert len(classes) == 1, f"{f.name} must define exactly one controller class, has {classes}"
        found[f.stem] = classes[0]
    reg = {cls.__module__.rsplit(".", 1)[-1]: cls.__name__ for cls in REGISTRY.values()}
    assert reg == found
    for name, cls in REGISTRY.items():
        assert issubclass(cls, BaseController) and cls.name == name
        assert {"paper", "tuned"} <= set(cls.PRESETS)


def test_predict_and_errors():
    env = _env(scenario="default")
    ctrl = make_controller("smc", env.config)
    obs, infos = env.reset(seed=0)
    arr = np.stack([obs[a] for a in env.possible_agents])
    with pytest.raises(ValueError, match="info"):
        ctrl.predict(arr)
    actions, state = ctrl.predict(arr, info=infos)
    assert actions.shape == (3, 3) and actions.dtype == np.float32 and state is None
    d, _ = ctrl.predict(obs, info=infos)
    assert set(d) == set(env.possible_agents)
    with pytest.raises(TypeError):
        make_controller("smc", env.config, bogus=1)
    with pytest.raises(ValueError):
        make_controller("nope", env.config)
    # tau -> action is the inverse of the env's map
    tau = np.array([[100.0, -50.0, 250.0], [-125.0, 250.0, -1000.0], [0.0, 0.0, 0.0]])
    a = ctrl.tau_to_action(tau)
    np.testing.assert_allclose(a, [[0.4, -0.2, 0.5], [-1.0, 1.0, -1.0], [0, 0, 0]])


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_n5_wedge_lossy_acoustics(name):
    kw = {"n_agents": 5, "formation": "wedge", "comms": "acoustic", "packet_loss": 0.4, "max_cycles": 300}
    if name == "pd":
        kw["action_mode"] = "thrust_yaw"
    env = auv_formation_v0.parallel_env(**kw)
    ctrl = make_controller(name, env.config)
    _, errs = run_loop(env, ctrl)
    assert np.all(np.isfinite(errs))
    assert errs[-1].max() < 20.0  # 150 s from within 10 m of the slots, under actuator limits


def test_pd_thrust_yaw_tracks_default_env():
    env = auv_formation_v0.parallel_env(action_mode="thrust_yaw", max_cycles=400)
    ctrl = make_controller("pd", env.config)
    _, errs = run_loop(env, ctrl)
    assert errs[-1].max() < 1.0
