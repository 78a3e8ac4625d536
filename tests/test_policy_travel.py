"""One learned policy travels: other fleet sizes, other actuator envelopes, other action modes.

* observation adapter: a checkpoint trained on ``18 + 8 k`` features runs on ``18 + 8 K`` (K >= k) through
  the first ``18 + 8 k`` entries; more slots than the env offers is refused with the reason;
* action conversion through the physical tau (training ``tau_scale()`` -> target ``tau_scale()``), force
  <-> thrust_yaw;
* ``can_run(config) -> (ok, reason)`` on the FleetPolicy interface, and the leaderboard's skipped reason;
* every shipped agent constructs and steps on every default scenario.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from auv_formation_env.agents.sb3_policy import ActionConverter, CheckpointError, obs_slots  # noqa: E402

from auv_formation_env import (  # noqa: E402
    agents,  # noqa: E402
    auv_formation_v0,  # noqa: E402
    baselines,  # noqa: E402
)
from auv_formation_env.config import make_config  # noqa: E402
from auv_formation_env.core.task import observation_dim  # noqa: E402
from auv_formation_env.leaderboard import episode as E  # noqa: E402
from auv_formation_env.leaderboard import registry as P  # noqa: E402
from auv_formation_env.leaderboard.scenarios import LEADERBOARD_SCENARIOS, Scenario  # noqa: E402

SHIPPED = agents.available(".zip")  # the SB3 models (the torch-only exports: tests/test_mlp_policy.py)


def _steps(policy, config, n: int = 3, seed: int = 0) -> dict:
    env = auv_formation_v0.parallel_env(config=config)
    obs, infos = env.reset(seed=seed)
    policy.reset(seed)
    for _ in range(n):
        actions = policy(obs, infos)
        assert set(actions) == set(env.possible_agents)
        assert all(np.shape(a) == (config.action_dim,) and np.all(np.abs(a) <= 1.0) for a in actions.values())
        obs, _, _, _, infos = env.step(actions)
    return infos


def test_shipped_checkpoints_record_or_imply_their_slot_count():
    for name in SHIPPED:
        model, meta = agents.sb3_policy.load_model(agents.CHECKPOINT_DIR / f"{name}.zip")
        want = meta.get("obs_slots", 2)  # 0.1.0 checkpoints (N = 3): 2 slots, implied by the observation size
        assert obs_slots(int(model.observation_space.shape[0]), meta) == want
        assert obs_slots(int(model.observation_space.shape[0]), {k: v for k, v in meta.items()
                                                                  if k != "obs_slots"}) == want


@pytest.mark.parametrize("n_agents", [1, 5, 10, 64])
def test_policy_trained_at_n3_runs_at_other_fleet_sizes(n_agents):
    cfg = make_config(n_agents=n_agents, formation="line_abreast", max_cycles=5)
    policy = agents.load("ppo", config=cfg)
    assert policy.can_run(cfg) == (True, "")
    infos = _steps(policy, cfg)
    assert len(infos) == n_agents and all(np.all(np.isfinite(i["tau"])) for i in infos.values())


def test_policy_reads_the_first_slots_only():
    cfg = make_config(n_agents=5, max_cycles=5)
    policy = agents.load("ppo", config=cfg)
    obs = np.random.default_rng(0).uniform(-1, 1, (5, observation_dim(cfg.n_neighbors))).astype(np.float32)
    far = obs.copy()
    far[:, observation_dim(2):] = 9.0  # the third slot: not read by a 2-slot model
    np.testing.assert_array_equal(policy.act(obs, None), policy.act(far, None))
    near = obs.copy()
    near[:, observation_dim(1):observation_dim(2)] = 9.0  # the second slot: read
    assert not np.array_equal(policy.act(obs, None), policy.act(near, None))


def test_more_slots_than_the_env_offers_is_refused_with_the_reason():
    cfg = make_config(n_neighbors=1)
    with pytest.raises(CheckpointError, match=r"^model 'ppo' cannot run this config: the observation offers 1 "
                                              r"neighbour slot\(s\) \(n_neighbors=1\) but this policy reads 2"):
        agents.load("ppo", config=cfg)
    policy = agents.load("ppo")
    ok, why = policy.can_run(cfg)
    assert not ok and "n_neighbors >= 2" in why


def test_converter_keeps_the_physical_force():
    trained = make_config()
    paper = make_config(actuator_limits=False)
    conv = ActionConverter(trained, paper)
    a = np.array([[0.5, -0.25, 1.0], [-1.0, 0.0, -0.5]])
    got = conv.to_target(a)
    pos, neg = trained.tau_scale()
    tau = np.where(a >= 0, a * pos, a * neg)
    big = paper.tau_scale()[0]
    np.testing.assert_allclose(got * big, tau)
    np.testing.assert_allclose(conv.to_trained(got), a)
    # a wider training envelope than the target's saturates at the target box
    narrow = make_config(tau_max=tuple(np.asarray(trained.tau_max) / 4), tau_min=tuple(np.asarray(trained.tau_min) / 4))
    np.testing.assert_allclose(ActionConverter(trained, narrow).to_target(a), np.clip(4 * a, -1, 1))


def test_converter_between_force_and_thrust_yaw():
    force, ty = make_config(), make_config(action_mode="thrust_yaw")
    a3 = np.array([[0.3, 0.7, -0.2]])
    np.testing.assert_allclose(ActionConverter(force, ty).to_target(a3), [[0.3, -0.2]])  # drops Y
    np.testing.assert_allclose(ActionConverter(ty, force).to_target(np.array([[0.3, -0.2]])), [[0.3, 0.0, -0.2]])
    assert ActionConverter(force, force).identity and not ActionConverter(force, ty).identity


def test_force_agent_on_a_paper_preset_applies_the_trained_force():
    paper = LEADERBOARD_SCENARIOS["paper_circle"].config(horizon=5)
    assert not paper.actuator_limits
    policy = agents.load("ppo", config=paper)
    env = auv_formation_v0.parallel_env(config=paper)
    obs, infos = env.reset(seed=0)
    raw = np.clip(policy.model.predict(policy.adapt_observation(policy._stack(obs)), deterministic=True)[0], -1, 1)
    _, _, _, _, infos = env.step(policy(obs, infos))
    pos, neg = policy.trained.tau_scale()
    want = np.where(raw >= 0, raw * pos, raw * neg)
    got = np.stack([infos[a]["tau"] for a in env.possible_agents])
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-3)


def test_residual_agent_on_a_paper_preset_adds_its_trained_force_to_the_unlimited_base():
    paper = LEADERBOARD_SCENARIOS["paper_circle"].config(horizon=5)
    policy = agents.load("residual_ppo_asmc", config=paper)
    base = baselines.make_controller("asmc", paper, preset="tuned")
    env = auv_formation_v0.parallel_env(config=paper)
    obs, infos = env.reset(seed=0)
    policy.reset(0)
    base_action = base.act(None, infos).astype(np.float64)
    base_tau = base.last_tau  # the base's own force: unlimited actuators, not clipped to the training box
    seen = policy.converter.to_trained(np.clip(base_action, -1, 1))
    assert np.abs(base_tau).max() > 500.0, "the test needs a base force beyond the training envelope"
    from auv_formation_env.agents.features import policy_input

    model_in = policy_input(policy.adapt_observation(policy._stack(obs)), seen, policy.features)
    raw = policy.model.predict(model_in, deterministic=True)[0]
    corr = policy.residual_scale * np.clip(raw, -1, 1)
    pos, neg = policy.trained.tau_scale()
    _, _, _, _, infos = env.step(policy(obs, infos))
    got = np.stack([infos[a]["tau"] for a in env.possible_agents])
    np.testing.assert_allclose(got, base_tau + np.where(corr >= 0, corr * pos, corr * neg), rtol=1e-4, atol=1e-2)


def test_classical_controllers_declare_they_run_anywhere():
    for cfg in (make_config(action_mode="thrust_yaw"), make_config(n_agents=10, n_neighbors=0),
                make_config(actuator_limits=False)):
        ctrl = baselines.make_controller("pd", cfg)
        assert ctrl.can_run(cfg) == (True, "")
    assert baselines.REGISTRY["asmc"].capabilities["action_modes"] == ("force", "thrust_yaw")


@pytest.mark.parametrize("name", agents.available())  # the SB3 models and the torch-only exports
@pytest.mark.parametrize("scenario", list(LEADERBOARD_SCENARIOS))
def test_shipped_agents_run_on_every_default_scenario(name, scenario):
    cfg = LEADERBOARD_SCENARIOS[scenario].config(horizon=5)
    policy = P.make_policy(f"agent:{name}", cfg)  # PolicyUnsupported would be a skipped leaderboard cell
    _steps(policy, cfg)


def test_leaderboard_records_the_policy_reason_when_it_cannot_run():
    s = Scenario("one_slot", "one neighbour slot", (("n_neighbors", 1),), (0,), 3)
    rec, _ = E.run_episode("agent:ppo", s, 0)
    assert rec["status"] == "skipped"
    assert "cannot run this config: the observation offers 1 neighbour slot" in rec["reason"]
    ok, _ = E.run_episode("pd:tuned", s, 0)
    assert ok["status"] == "ok"


def test_save_model_records_the_slot_count_and_old_checkpoints_still_load(tmp_path):
    from auv_formation_env.agents.sb3_policy import load_model, read_meta, save_model

    for name in SHIPPED:
        model, meta = load_model(agents.CHECKPOINT_DIR / f"{name}.zip")
        old = "obs_slots" not in meta  # saved by 0.1.0: the count comes from the observation size
        want = 2 if old else meta["obs_slots"]
        path = save_model(model, tmp_path / name, {k: v for k, v in meta.items() if k not in ("format", "obs_slots")})
        assert read_meta(path)["obs_slots"] == want
        assert agents.load(path, config=make_config(n_agents=4)).slots == want
