"""Domain-randomised training env (agents.mixture), the batched per-vehicle base and the fine features."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from auv_formation_env.agents.features import FINE_DIM, fine_errors, policy_input  # noqa: E402
from auv_formation_env.agents.mixture import GENERALIST, DomainRandomization, MixtureVecEnv  # noqa: E402
from auv_formation_env.agents.sb3_policy import obs_slots  # noqa: E402
from auv_formation_env.agents.vec_env import AUVFormationSB3VecEnv  # noqa: E402

from auv_formation_env.config import PATH_NAMES  # noqa: E402

SMALL = DomainRandomization(fleet_sizes=(2, 3), episode_s=10.0, dts=(0.5,), dt_probs=(1.0,))  # 20-step episodes


def _rollout(env, steps: int, seed: int = 3) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    rng = np.random.default_rng(seed)
    obs = [env.reset()]
    rews, dones = [], []
    for _ in range(steps):
        o, r, d, _ = env.step(rng.uniform(-1, 1, (env.num_envs, env.action_space.shape[0])).astype(np.float32))
        obs.append(o)
        rews.append(r)
        dones.append(d)
    return obs, rews, dones


def test_batched_pd_base_equals_the_per_copy_controller():
    fast = AUVFormationSB3VecEnv(3, base="pd", max_cycles=30)
    slow = AUVFormationSB3VecEnv(3, base="pd", max_cycles=30)
    for ctrl in slow.controllers:
        ctrl.per_vehicle = False  # force the per-copy dict path
    assert fast.per_vehicle and not slow.per_vehicle
    for env in (fast, slow):
        env.set_copy_seeds([5, 6, 7])
    a = _rollout(fast, 40)
    b = _rollout(slow, 40)
    for x, y in zip(a[0], b[0], strict=True):  # includes the terminal/auto-reset step at 30
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(np.concatenate(a[1]), np.concatenate(b[1]))


def test_mixture_is_deterministic_per_seed_and_redraws_every_episode():
    runs = [MixtureVecEnv(SMALL, n_groups=3, base="pd", features="fine", seed=s) for s in (11, 11, 12)]
    out = [_rollout(env, 45) for env in runs]
    for x, y in zip(out[0][0], out[1][0], strict=True):
        np.testing.assert_array_equal(x, y)
    assert not all(np.array_equal(x, y) for x, y in zip(out[0][0], out[2][0], strict=True))
    env = runs[0]
    assert env.num_envs == 2 + 3 + 2 and [g.n for g in env.groups] == [2, 3, 2]
    assert env.observation_space.shape == (18 + 8 * 3 + 3 + FINE_DIM,)
    assert env.episodes >= 6  # 20-step episodes, 45 steps, 3 groups
    assert all(np.isfinite(o).all() for o in out[0][0])
    # each group keeps its fleet size; the configs it played differ
    configs = {g.venv.config.n_agents for g in env.groups}
    assert configs == {2, 3}


def test_mixture_done_steps_carry_terminal_observations():
    env = MixtureVecEnv(SMALL, n_groups=2, base="pd", seed=1)
    env.reset()
    zero = np.zeros((env.num_envs, 3), np.float32)
    for _ in range(20):
        obs, _, done, infos = env.step(zero)
    assert done.all()  # 20-step episodes truncate together
    for i, info in enumerate(infos):
        term = info["terminal_observation"]
        assert term.shape == obs[i].shape and not np.array_equal(term, obs[i])
        assert info["TimeLimit.truncated"] is True
        assert {"reward_tracking", "reward_effort", "pos_error"} <= set(info) and "reward_terms" not in info


def test_generalist_draws_cover_the_conditions_it_promises():
    rng = np.random.default_rng(0)
    cfgs = [GENERALIST.draw(rng, n)[0] for n in GENERALIST.fleet_sizes * 30]
    assert {c.path for c in cfgs} == set(PATH_NAMES)
    assert {c.formation for c in cfgs} == set(GENERALIST.formations)
    assert {c.current for c in cfgs} == {"none", "constant", "gauss_markov"}
    assert {c.comms for c in cfgs} == {"acoustic", "perfect"}
    assert {c.comm_graph for c in cfgs} == {"complete", "ring", "chain"}
    assert {c.leader_access for c in cfgs} == {"all", "first"}
    assert {c.dt for c in cfgs} == set(GENERALIST.dts)
    assert max(c.current_speed for c in cfgs if c.current == "constant") <= 0.5
    assert max(c.packet_loss for c in cfgs) <= 0.8 and max(c.packet_loss for c in cfgs) > 0.6
    assert any(c.payload_events for c in cfgs) and any(c.payload_random_mass > 0 for c in cfgs)
    assert all(c.tracking_scale == 1.0 and c.action_mode == "force" and c.actuator_limits for c in cfgs)


def test_inconsistent_randomisation_is_reported():
    bad = DomainRandomization(spacing=(-5.0, -1.0))  # negative formation spacing
    rng = np.random.default_rng(0)
    with pytest.raises(RuntimeError, match="rejected by the config validator"):
        for _ in range(20):
            bad.draw(rng, 3)


def test_unknown_mixture_name_suggests_the_closest():
    with pytest.raises(ValueError, match="did you mean 'generalist'"):
        MixtureVecEnv("generalst")


def test_fine_errors_resolve_centimetres_and_saturate():
    obs = np.zeros((2, 42))
    obs[0, 0] = 0.05 / 20.0  # 5 cm surge-axis error
    obs[1, 0] = 30.0 / 20.0  # 30 m
    obs[0, 4], obs[0, 7] = 1.02 / 2.0, 1.0 / 2.0  # 2 cm/s faster than the reference
    f = fine_errors(obs)
    assert f[0, 0] == pytest.approx(np.tanh(0.1)) and f[1, 0] == pytest.approx(1.0)
    assert f[0, 2] == pytest.approx(np.tanh(0.2))
    x = policy_input(obs, np.full((2, 3), 2.0), "fine")
    assert x.shape == (2, 42 + 3 + FINE_DIM) and x.dtype == np.float32
    assert np.all(x[:, 42:45] == 1.0)  # the base action is clipped to the box
    meta = {"residual": {"base": "pd"}, "action_dim": 3, "features": "fine"}
    assert obs_slots(42 + 3 + FINE_DIM, meta) == 3


def test_selection_score_is_a_geometric_mean_ratio_and_a_failure_is_infinite():
    import math

    from auv_formation_env.agents.selection import all_selection_seeds, score, selection_scenarios

    ref = {"a": [0.2, 0.2], "b": [1.0, 3.0]}
    assert score({"a": [0.1, 0.1], "b": [2.0, 2.0]}, ref) == pytest.approx(math.sqrt(0.5 * 1.0))
    assert score({"a": [0.1, None], "b": [2.0, 2.0]}, ref) == math.inf
    assert all("deterministic" not in s.tags for s in selection_scenarios())
    from auv_formation_env.agents.make_checkpoints import leaderboard_seeds

    board = {x for v in leaderboard_seeds().values() for x in v}
    seeds = all_selection_seeds(3)
    assert len(seeds) == 3 * len(selection_scenarios()) and not board & set(seeds)
    assert not set(seeds) & set(range(10_000, 30_010))  # training evaluations, card report blocks
