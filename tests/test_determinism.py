"""Seeded reproducibility: same seed -> bit-identical episodes; different seeds -> different randomness."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import assert_traces_equal, rollout

from auv_formation_env import auv_formation_v0

STOCHASTIC = {
    "packet_loss": 0.3,
    "current": "gauss_markov",
    "payload_random_mass": 50.0,
    "max_cycles": 40,
    "dt": 1.0,
    "terminate_on_collision": False,
    "divergence_bound": 1e4,
}
N_STEPS = 40


def _env(**kw):
    return auv_formation_v0.parallel_env(**{**STOCHASTIC, "privileged_info": True, **kw})


@pytest.mark.parametrize("kw", [{}, {"packet_loss_model": "distance", "comm_range": 60.0}, {"n_agents": 6}],
                         ids=["constant_loss", "distance_loss", "n6"])
def test_same_seed_bit_identical(kw):
    a = rollout(_env(**kw), seed=11, n_steps=N_STEPS, action_seed=5)
    np.random.seed(123)  # noqa: NPY002 - the legacy global NumPy stream must play no part
    np.random.random(17)  # noqa: NPY002
    b = rollout(_env(**kw), seed=11, n_steps=N_STEPS, action_seed=5)
    assert len(a) == N_STEPS + 1
    assert_traces_equal(a, b)
    # the episode really exercised the random parts
    payload = np.stack([s["payload"] for s in a])
    assert np.any(payload[-1] != 0.0) and np.any(payload[0] != payload[-1])
    currents = np.stack([s["current"] for s in a])
    assert np.unique(currents[:, 0]).size == len(a)  # the Gauss-Markov current moves every step


def test_same_seed_identical_infos_in_full():
    env_a, env_b = _env(), _env()
    for env in (env_a, env_b):
        env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(10):
        acts = {a: rng.uniform(-1, 1, 3) for a in env_a.agents}
        out_a, out_b = env_a.step(acts), env_b.step(acts)
        for agent in env_a.possible_agents:
            ia, ib = out_a[4][agent], out_b[4][agent]
            assert ia.keys() == ib.keys()
            for key in ia:
                if isinstance(ia[key], dict):
                    for sub in ia[key]:
                        assert np.array_equal(ia[key][sub], ib[key][sub]), (key, sub)
                else:
                    assert np.array_equal(ia[key], ib[key]), key


def _stack(trace, key):
    return np.stack([s[key] for s in trace])


def test_different_seeds_differ_in_every_random_source():
    a = rollout(_env(), seed=1, n_steps=N_STEPS, action_seed=5)
    b = rollout(_env(), seed=2, n_steps=N_STEPS, action_seed=5)
    assert not np.array_equal(a[0]["eta"], b[0]["eta"])  # initial poses
    assert not np.array_equal(a[0]["nu"], b[0]["nu"])  # initial speeds
    assert not np.array_equal(_stack(a, "n_heard"), _stack(b, "n_heard"))  # packet-loss pattern
    assert not np.allclose(_stack(a, "current"), _stack(b, "current"))  # currents
    assert not np.array_equal(_stack(a, "payload")[-1], _stack(b, "payload")[-1])  # payload events


def test_unseeded_reset_continues_the_seed_reproducibly():
    def two_episodes():
        env = _env()
        first = rollout(env, seed=9, n_steps=N_STEPS, action_seed=1)
        second = rollout(env, seed=None, n_steps=N_STEPS, action_seed=1)
        third = rollout(env, seed=None, n_steps=5, action_seed=1)
        return first, second, third

    f1, s1, t1 = two_episodes()
    f2, s2, t2 = two_episodes()
    assert_traces_equal(s1, s2)
    assert_traces_equal(t1, t2)
    assert not np.array_equal(f1[0]["eta"], s1[0]["eta"])  # a new episode ...
    assert not np.array_equal(s1[0]["eta"], t1[0]["eta"])
    # ... and reseeding starts the sequence again
    env = _env()
    rollout(env, seed=9, n_steps=3, action_seed=1)
    assert_traces_equal(rollout(env, seed=9, n_steps=N_STEPS, action_seed=1), f1)


def test_unseeded_envs_differ():
    a = _env().reset()[1]["auv_0"]["eta"]
    b = _env().reset()[1]["auv_0"]["eta"]
    assert not np.array_equal(a, b)


def _aec_rollout(seed: int, n_steps: int) -> list:
    env = auv_formation_v0.env(**STOCHASTIC)
    env.reset(seed=seed)
    rng = np.random.default_rng(0)
    record = []
    for agent in env.agent_iter(max_iter=n_steps * env.num_agents):
        obs, reward, term, trunc, info = env.last()
        record.append((agent, obs.copy(), reward, term, trunc, info["eta"].copy(), info["n_heard"]))
        env.step(None if term or trunc else rng.uniform(-1, 1, 3))
    return record


def test_aec_env_deterministic():
    a, b = _aec_rollout(4, 20), _aec_rollout(4, 20)
    assert len(a) == len(b) == 60
    for ra, rb in zip(a, b, strict=True):
        assert ra[0] == rb[0] and ra[2:5] == rb[2:5] and ra[6] == rb[6]
        assert np.array_equal(ra[1], rb[1]) and np.array_equal(ra[5], rb[5])
    c = _aec_rollout(5, 20)
    assert not all(np.array_equal(ra[1], rc[1]) for ra, rc in zip(a, c, strict=True))


def test_parallel_and_aec_agree():
    """The AEC wrapper steps the same simulation: after one full cycle it reports the parallel env's obs."""
    par = _env()
    par.reset(seed=8)
    aec = auv_formation_v0.env(**STOCHASTIC)
    aec.reset(seed=8)
    rng = np.random.default_rng(1)
    for _ in range(5):
        acts = {a: rng.uniform(-1, 1, 3) for a in par.agents}
        obs, rewards, _, _, _ = par.step(acts)
        for agent in aec.possible_agents:
            aec.step(acts[agent])
        for agent in aec.possible_agents:
            assert np.array_equal(aec.observe(agent), obs[agent])
            assert aec.rewards[agent] == rewards[agent]
