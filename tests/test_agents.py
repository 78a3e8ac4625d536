"""SB3 adapter, centralised wrapper, training CLI, checkpoint loading (agents/)."""

from __future__ import annotations

import json
import warnings
import zipfile

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from auv_formation_env.agents.centralized import CentralizedAUVFormationEnv  # noqa: E402
from auv_formation_env.agents.vec_env import (  # noqa: E402
    STEP_INFO_KEYS,
    AUVFormationSB3VecEnv,
    batched_messages,
    copy_dicts,
)

from auv_formation_env import (  # noqa: E402
    agents,  # noqa: E402
    auv_formation_v0,  # noqa: E402
)
from auv_formation_env.config import make_config  # noqa: E402
from auv_formation_env.core.task import observation_dim  # noqa: E402
from auv_formation_env.vector import AUVFormationVectorEnv  # noqa: E402

# zero thrust drifts off the slot: with a small divergence bound copies terminate at different steps,
# the others are truncated by max_cycles, so both kinds of ending and staggered auto-resets occur
ENDINGS = {"max_cycles": 12, "divergence_bound": 11.0}


def _actions(rng, b, n, a):
    return rng.uniform(-0.3, 0.3, (b, n, a)).astype(np.float32)


def test_adapter_matches_single_pettingzoo_envs():
    cfg = make_config(**ENDINGS)
    seeds = [3, 4, 5]
    b, n, a_dim = len(seeds), cfg.n_agents, cfg.action_dim
    ad = AUVFormationSB3VecEnv(b, config=cfg)
    ad.set_copy_seeds(seeds)
    obs = ad.reset()
    envs = [auv_formation_v0.parallel_env(config=cfg) for _ in seeds]
    ref = [e.reset(seed=s)[0] for e, s in zip(envs, seeds, strict=True)]
    names = envs[0].possible_agents
    np.testing.assert_array_equal(obs, np.stack([[r[ag] for ag in names] for r in ref]).reshape(b * n, -1))
    rng = np.random.default_rng(0)
    n_term = n_trunc = 0
    for _ in range(40):
        act = _actions(rng, b, n, a_dim)
        obs, rew, done, infos = ad.step(act.reshape(b * n, a_dim))
        assert obs.shape == (b * n, ad.observation_space.shape[0]) and obs.dtype == np.float32
        for k, e in enumerate(envs):
            o, r, te, tr, inf = e.step({ag: act[k, i] for i, ag in enumerate(names)})
            for i, ag in enumerate(names):
                j = k * n + i
                assert rew[j] == pytest.approx(r[ag], rel=1e-6, abs=1e-6)
                assert done[j] == (te[ag] or tr[ag])
                if done[j]:
                    np.testing.assert_array_equal(infos[j]["terminal_observation"], o[ag])
                    assert infos[j]["TimeLimit.truncated"] == (tr[ag] and not te[ag])
                else:
                    assert "terminal_observation" not in infos[j]
                    np.testing.assert_array_equal(obs[j], o[ag])
                # flat, the env's own keys and values (the finished episode's last step where it ended)
                assert {key: infos[j][key] for key in STEP_INFO_KEYS} == {key: inf[ag][key] for key in STEP_INFO_KEYS}
                assert all(type(infos[j][key]) is float for key in STEP_INFO_KEYS) and "reward_terms" not in infos[j]
            if te[names[0]] or tr[names[0]]:
                n_term += te[names[0]]
                n_trunc += tr[names[0]]
                o, _ = e.reset()  # k-th plain reset == the adapter's k-th auto-reset
                np.testing.assert_array_equal(obs[k * n:(k + 1) * n], np.stack([o[ag] for ag in names]))
    assert n_term > 0 and n_trunc > 0


def test_adapter_matches_vector_env_final_obs_and_seeding():
    cfg = make_config(**ENDINGS)
    b, n = 4, cfg.n_agents
    ad = AUVFormationSB3VecEnv(b, config=cfg)
    assert ad.seed(7) == [7 + i for i in range(b * n)]
    obs = ad.reset()
    ref = AUVFormationVectorEnv(b, config=cfg)
    ref_obs, _ = ref.reset(seed=[7 + k * n for k in range(b)])  # copy k takes its first sub-env's seed
    np.testing.assert_array_equal(obs, ref_obs.reshape(b * n, -1))
    assert ad._seeds == [None] * (b * n)  # seeds are used once
    rng = np.random.default_rng(1)
    for _ in range(30):
        act = _actions(rng, b, n, cfg.action_dim)
        obs, rew, done, infos = ad.step(act.reshape(b * n, -1))
        r_obs, r_rew, r_te, r_tr, r_inf = ref.step(act)
        np.testing.assert_array_equal(obs, r_obs.reshape(b * n, -1))
        np.testing.assert_array_equal(rew, r_rew.reshape(-1).astype(np.float32))
        np.testing.assert_array_equal(done, (r_te | r_tr).reshape(-1))
        for j in np.flatnonzero(done):
            np.testing.assert_array_equal(infos[j]["terminal_observation"], r_inf["final_obs"].reshape(b * n, -1)[j])
    # a partial seeding: copy 0 reseeded, the others continue their sequence
    ad._seeds = [11] * n + [None] * (b - 1) * n
    obs = ad.reset()
    single = auv_formation_v0.parallel_env(config=cfg)
    o, _ = single.reset(seed=11)
    np.testing.assert_array_equal(obs[:n], np.stack([o[ag] for ag in single.possible_agents]))


def test_vecmonitor_episode_statistics():
    from stable_baselines3.common.vec_env import VecMonitor

    cfg = make_config(max_cycles=10)
    ad = AUVFormationSB3VecEnv(2, config=cfg)
    env = VecMonitor(ad)
    env.seed(0)
    env.reset()
    total = np.zeros(env.num_envs)
    for step in range(10):
        _, rew, done, infos = env.step(np.zeros((env.num_envs, 3), np.float32))
        total += rew
        assert done.all() == (step == 9)
    for j, info in enumerate(infos):
        assert info["episode"]["l"] == 10
        assert info["episode"]["r"] == pytest.approx(total[j], abs=1e-4)
    assert env.get_attr("render_mode") == [None] * env.num_envs
    assert env.env_is_wrapped(VecMonitor) == [False] * env.num_envs
    assert env.get_attr("n_agents", indices=0) == [3]


class _ConstantController:
    """A tiny stand-in with the baselines' interface (residual mode, independent of baselines/)."""

    def __init__(self, config, value=0.2):
        self.agents = [f"auv_{i}" for i in range(config.n_agents)]
        self.value, self.dim, self.resets, self.calls = value, config.action_dim, 0, []

    def reset(self, seed=None):
        self.resets += 1

    def __call__(self, observations, infos):
        self.calls.append(infos)
        return {ag: np.full(self.dim, self.value, np.float32) for ag in self.agents}


def test_residual_mode_with_stand_in_controller():
    cfg = make_config(max_cycles=5)
    made = []

    def factory(c):
        made.append(_ConstantController(c))
        return made[-1]

    ad = AUVFormationSB3VecEnv(2, config=cfg, base=factory, residual_scale=0.5)
    d = observation_dim(cfg.n_neighbors_observed)
    assert len(made) == 2 and ad.observation_space.shape == (d + 3,)
    obs = ad.reset()
    np.testing.assert_allclose(obs[:, d:], 0.2)
    pol = np.full((6, 3), 0.4, np.float32)
    for _ in range(5):
        obs, _, done, infos = ad.step(pol)
    np.testing.assert_allclose(ad.last_infos["final_info"]["action"], 0.2 + 0.5 * 0.4, atol=1e-12)
    assert done.all() and infos[0]["terminal_observation"].shape == (d + 3,)
    info0 = made[0].calls[0]["auv_0"]
    for key in ("eta", "nu", "eta_d", "eta_d_dot", "eta_d_ddot", "theta", "theta_dot", "theta_ddot", "pos_error",
                "heading_error", "consensus_error", "formation_offset", "messages", "t", "reward_tracking"):
        assert key in info0
    assert info0["messages"].shape == (3, 10) and made[0].resets >= 2


def test_copy_dicts_match_pettingzoo_infos():
    cfg = make_config()
    venv = AUVFormationVectorEnv(2, config=cfg)
    obs, infos = venv.reset(seed=[21, 22])
    env = auv_formation_v0.parallel_env(config=cfg)
    o_ref, i_ref = env.reset(seed=22)
    act = np.full((2, 3, 3), 0.1)
    for _ in range(6):
        obs, _, _, _, infos = venv.step(act)
        o_ref, _, _, _, i_ref = env.step({ag: act[1, i] for i, ag in enumerate(env.possible_agents)})
    if "messages" in infos:  # the adapter's own computation agrees with the vector env's export
        np.testing.assert_array_equal(batched_messages(venv), infos["messages"])
    o, inf = copy_dicts(venv, obs, infos, 1)
    for ag in env.possible_agents:
        np.testing.assert_array_equal(o[ag], o_ref[ag])
        for key, val in i_ref[ag].items():
            if key.startswith("truth_"):
                continue
            if isinstance(val, dict):
                assert val == pytest.approx(inf[ag][key])
            else:
                np.testing.assert_array_equal(np.asarray(inf[ag][key]), np.asarray(val), err_msg=key)


def test_residual_over_named_baseline_equals_controller_when_policy_is_zero():
    baselines = pytest.importorskip("baselines")
    if not hasattr(baselines, "make_controller"):
        pytest.skip("baselines.make_controller not available")
    cfg = make_config(max_cycles=30)
    ad = AUVFormationSB3VecEnv(1, config=cfg, base="pd")
    ad.set_copy_seeds([9])
    ad.reset()
    env = auv_formation_v0.parallel_env(config=cfg)
    obs, infos = env.reset(seed=9)
    ctrl = baselines.make_controller("pd", cfg, preset="tuned")
    ctrl.reset(9)
    for _ in range(30):
        o, rew, _, _ = ad.step(np.zeros((3, 3), np.float32))
        obs, r, _, _, infos = env.step(ctrl(obs, infos))
        np.testing.assert_allclose(rew, [r[ag] for ag in env.possible_agents], rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="unknown"):
        AUVFormationSB3VecEnv(1, config=cfg, base="no_such_controller")


def test_centralized_env_passes_both_checkers():
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any checker warning fails the test
        gym_check(CentralizedAUVFormationEnv(max_cycles=50), skip_render_check=True)
        sb3_check(CentralizedAUVFormationEnv(max_cycles=50), warn=True)
    env = CentralizedAUVFormationEnv(n_agents=4)
    obs, _ = env.reset(seed=3)
    pz = auv_formation_v0.parallel_env(n_agents=4)
    o, _ = pz.reset(seed=3)
    np.testing.assert_array_equal(obs, np.concatenate([o[ag] for ag in pz.possible_agents]))
    act = np.full(12, 0.2, np.float32)
    obs, rew, *_ = env.step(act)
    o, r, *_ = pz.step({ag: act[3 * i:3 * i + 3] for i, ag in enumerate(pz.possible_agents)})
    assert rew == pytest.approx(np.mean(list(r.values())))


def _run_policy(policy, config, steps=15, seed=0):
    env = auv_formation_v0.parallel_env(config=config)
    obs, infos = env.reset(seed=seed)
    policy.reset(seed)
    for _ in range(steps):
        actions = policy(obs, infos)
        for a in actions.values():
            assert np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1.0)
        obs, _, _, _, infos = env.step(actions)
        if not env.agents:
            obs, infos = env.reset()
    arr, _ = policy.predict(np.stack([obs[ag] for ag in env.possible_agents]), info=infos)
    assert arr.shape == (config.n_agents, config.action_dim) and np.all(np.isfinite(arr))


TRAIN_FLAGS = ["--copies", "4", "--n-steps", "64", "--batch-size", "256", "--n-epochs", "2", "--max-cycles", "100",
               "--eval-freq", "1500", "--eval-episodes", "2", "--eval-baseline", "zero", "--checkpoint-freq", "1500",
               "--progress-bar", "false", "--net-arch", "32,32"]


def test_train_end_to_end_load_and_resume(tmp_path):
    from auv_formation_env.agents.train import main

    assert main(TRAIN_FLAGS + ["--total-steps", "3000", "--out", str(tmp_path), "--run-name", "run"]) == 0
    run = tmp_path / "run"
    for f in ("final.zip", "best.zip", "config.json", "evaluations.json", "summary.json", "curve.png"):
        assert (run / f).exists(), f
    assert list((run / "checkpoints").glob("step_*.zip")) and list((run / "tb").iterdir())
    evals = json.loads((run / "evaluations.json").read_text())
    assert evals["baseline"]["mean_return"] < 0 and evals["history"]
    policy = agents.load(run / "final.zip")
    _run_policy(policy, make_config())
    # resume continues the step count
    assert main(TRAIN_FLAGS + ["--total-steps", "4500", "--out", str(tmp_path), "--run-name", "run2",
                               "--resume", str(run / "final.zip")]) == 0
    steps = json.loads((tmp_path / "run2" / "summary.json").read_text())["steps"]
    assert steps >= 4500


def test_residual_training_starts_near_base_and_loads(tmp_path):
    pytest.importorskip("baselines")
    from auv_formation_env.agents.train import TrainConfig, _build_model, main

    cfg = TrainConfig(residual="pd", copies=2, n_steps=32, batch_size=64)
    env = AUVFormationSB3VecEnv(2, base="pd")
    model = _build_model(cfg, env, tmp_path / "tb")
    a, _ = model.predict(env.reset(), deterministic=True)
    assert np.abs(a).max() < 0.05  # the residual starts at ~0: the policy starts as the base
    flags = TRAIN_FLAGS + ["--residual", "pd", "--total-steps", "1000", "--critic-warmup", "500", "--eval-freq", "0",
                           "--out", str(tmp_path),
                           "--run-name", "res"]
    assert main(flags) == 0
    policy = agents.load(str(tmp_path / "res" / "final.zip"))
    assert policy.base_name == "pd"
    _run_policy(policy, make_config())
    with pytest.raises(ValueError, match="infos"):
        policy.predict(np.zeros((3, observation_dim(3)), np.float32))


def test_keyboard_interrupt_saves_model(tmp_path, monkeypatch):
    import stable_baselines3
    from auv_formation_env.agents.train import main

    def interrupted(self, *args, **kwargs):
        self.num_timesteps = 123
        raise KeyboardInterrupt

    monkeypatch.setattr(stable_baselines3.PPO, "learn", interrupted)
    assert main(TRAIN_FLAGS + ["--total-steps", "1000", "--out", str(tmp_path), "--run-name", "int"]) == 130
    assert agents.load(tmp_path / "int" / "interrupted.zip")


def test_shipped_checkpoints_load_and_act():
    names = agents.available(".zip")  # the SB3 models (the torch-only exports: tests/test_cards.py)
    assert "ppo" in names
    for name in names:
        path = agents.CHECKPOINT_DIR / f"{name}.zip"
        assert path.stat().st_size < 2_000_000
        card = json.loads((agents.CHECKPOINT_DIR / f"{name}.json").read_text())
        assert card["evaluation"]["mean_return"]["checkpoint"] is not None
        assert (agents.CHECKPOINT_DIR / f"{name}.png").exists()
        policy = agents.load(name)  # on the config it was trained for (its action mode)
        _run_policy(policy, policy.config, steps=10)
        _run_policy(agents.load(name, config=make_config()), make_config(), steps=10)  # and on the default one


def test_load_errors_are_clear(tmp_path):
    with pytest.raises(ValueError, match="unknown checkpoint"):
        agents.load("no_such_model")
    with pytest.raises(FileNotFoundError):
        agents.load(tmp_path / "missing.zip")
    bad = tmp_path / "corrupt.zip"
    bad.write_bytes(b"this is not a zip file")
    with pytest.raises(ValueError, match="not a valid model"):
        agents.load(bad)
    foreign = tmp_path / "foreign.zip"
    with zipfile.ZipFile(foreign, "w") as z:
        z.writestr("hello.txt", "hi")
    with pytest.raises(ValueError, match="not a stable-baselines3 model"):
        agents.load(foreign)
    with pytest.raises(TypeError):
        agents.load(42)
    with pytest.raises(ValueError, match="offers 1 neighbour slot.* reads 2; use n_neighbors >= 2"):
        agents.load("ppo", config=make_config(n_neighbors=1))


def test_checkpoint_selection_runs_under_its_old_module_path_too():
    """``agents.select`` was renamed ``agents.selection`` (``select`` is a standard-library module); the old
    ``python -m`` path, which the shipped cards name, still runs the same command."""
    import subprocess
    import sys

    for module in ("auv_formation_env.agents.selection", "auv_formation_env.agents.select"):
        proc = subprocess.run([sys.executable, "-m", module, "--help"], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        assert "run folders or checkpoint files" in proc.stdout
