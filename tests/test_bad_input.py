"""Invalid configuration, actions and reset options are rejected clearly, and leave the env usable."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from conftest import random_actions, snapshot

from auv_formation_env import auv_formation_v0

# ---------------------------------------------------------------------------------------------- configuration
BAD_CONFIGS = [
    # (keywords, exception, fragments the message must contain)
    ({"n_agent": 3}, TypeError, ["n_agent", "n_agents"]),
    ({"n_agents": 0}, ValueError, ["n_agents", "[1, 256]"]),
    ({"n_agents": -1}, ValueError, ["n_agents", "[1, 256]"]),
    ({"n_agents": 2.5}, TypeError, ["n_agents", "integer"]),
    ({"n_agents": True}, TypeError, ["n_agents", "integer"]),
    ({"n_agents": 257}, ValueError, ["n_agents", "256"]),
    ({"dt": 0.0}, ValueError, ["dt", "(0.0, 10.0]"]),
    ({"dt": -0.5}, ValueError, ["dt", "(0.0, 10.0]"]),
    ({"dt": math.nan}, ValueError, ["dt"]),
    ({"dt": "0.5"}, TypeError, ["dt", "real number"]),
    ({"substeps": 0}, ValueError, ["substeps", "[1, 1000]"]),
    ({"packet_loss": 1.5}, ValueError, ["packet_loss", "[0.0, 0.999999]"]),
    ({"packet_loss": -0.1}, ValueError, ["packet_loss"]),
    ({"path": "spiral"}, ValueError, ["path", "circle", "lemniscate"]),
    ({"formation": "triangle"}, ValueError, ["formation", "wedge", "diamond"]),
    ({"formation": ((0, 0), (1, 1))}, ValueError, ["formation", "shape"]),
    ({"comm_graph": "star"}, ValueError, ["comm_graph", "ring", "chain"]),
    ({"comm_graph": ((0, 1), (1, 0))}, ValueError, ["comm_graph", "3 x 3"]),
    ({"comms": "radio"}, ValueError, ["comms", "acoustic", "perfect"]),
    ({"current": "tidal"}, ValueError, ["current", "gauss_markov"]),
    ({"action_mode": "rudder"}, ValueError, ["action_mode", "thrust_yaw"]),
    ({"scenario": "paper_spiral"}, ValueError, ["scenario", "paper_circle"]),
    ({"leader_access": (True, False)}, ValueError, ["leader_access", "3"]),
    ({"init_eta": ((0, 0, 0),)}, ValueError, ["init_eta", "(3, 3)"]),
    ({"tau_max": (250.0, -1.0, 500.0)}, ValueError, ["tau_max", "> 0"]),
    ({"reward_weights": {"speed": 1.0}}, ValueError, ["reward_weights", "speed"]),
    ({"reward_weights": {"tracking": -1.0}}, ValueError, ["reward_weights", "tracking"]),
    ({"payload_events": ((10.0, 5, 20.0),)}, ValueError, ["payload_events", "agent in [0, 2]"]),
    ({"render_mode": "ansi"}, ValueError, ["render_mode", "rgb_array"]),
    ({"reward_fn": 3}, TypeError, ["reward_fn", "callable"]),
    # found by an independent run of bad inputs: unclear errors, silent acceptance, hangs
    ({"scenario": ["default"]}, TypeError, ["scenario", "paper_circle"]),
    ({"leader_access": 5}, TypeError, ["leader_access", "'all', 'first'", "3 bools"]),
    ({"terminate_on_collision": "no"}, TypeError, ["terminate_on_collision", "bool"]),
    ({"comm_stagger": 1}, TypeError, ["comm_stagger", "bool"]),
    ({"substeps": 2.0}, TypeError, ["substeps", "integer"]),
    ({"payload_events": (("450", 0, 20.0),)}, TypeError, ["payload_events", "time"]),
    ({"payload_events": ((10.0, 0, -2500.0),)}, ValueError, ["payload_events", "m + dm must stay > 0"]),
    ({"payload_random_mass": 5000.0}, ValueError, ["payload_random_mass", "m + dm must stay > 0"]),
    ({"message_timeout": math.inf}, ValueError, ["message_timeout", "1000000.0"]),
    ({"consensus_eps": 1e-8}, ValueError, ["consensus_eps", "sub-steps", "limit 10000"]),
    ({"consensus_eps": 1e-300}, ValueError, ["consensus_eps", "[1e-09, 10000.0]"]),
    ({"n_agents": 256, "comm_period": 1e-3}, ValueError, ["n_agents", "comm_period", "MiB"]),
    ({"current": "constant", "current_speed": 10.0, "dt": 1.0}, ValueError, ["substeps", "current_speed", "RK4"]),
    ({"path": "circel"}, ValueError, ["path", "did you mean 'circle'"]),
    ({"formation": "wegde"}, ValueError, ["formation", "did you mean 'wedge'"]),
]


@pytest.mark.parametrize(("kw", "exc", "fragments"), BAD_CONFIGS, ids=[str(c[0]) for c in BAD_CONFIGS])
@pytest.mark.parametrize("factory", [auv_formation_v0.parallel_env, auv_formation_v0.env, auv_formation_v0.raw_env],
                         ids=["parallel", "aec", "raw"])
def test_bad_config_rejected_with_a_clear_message(factory, kw, exc, fragments):
    with pytest.raises(exc) as info:
        factory(**kw)
    message = str(info.value)
    for fragment in fragments:
        assert fragment in message, f"{fragment!r} not in {message!r}"


def test_unknown_keyword_lists_the_allowed_ones():
    with pytest.raises(TypeError, match=re.escape("['packetloss']")) as info:
        auv_formation_v0.parallel_env(packetloss=0.2)
    assert "packet_loss" in str(info.value) and "n_agents" in str(info.value)


@pytest.mark.parametrize("factory", [auv_formation_v0.parallel_env, auv_formation_v0.env])
def test_config_that_is_not_an_env_config_is_rejected_clearly(factory):
    with pytest.raises(TypeError, match=r"config .*must be an auv_formation_env\.config\.EnvConfig"):
        factory(config="abc")


def test_scenario_keywords_can_be_overridden_but_still_validated():
    env = auv_formation_v0.parallel_env(scenario="paper_circle", max_cycles=7)
    assert env.config.max_cycles == 7 and env.config.formation == "paper"
    with pytest.raises(ValueError, match="n_agents"):
        auv_formation_v0.parallel_env(scenario="paper_circle", n_agents=0)


# ---------------------------------------------------------------------------------------------- bad steps
def _twins(**kw):
    """Two identically seeded envs: one gets the bad input, the other never does."""
    envs = [auv_formation_v0.parallel_env(max_cycles=20, privileged_info=True, **kw) for _ in range(2)]
    for env in envs:
        env.reset(seed=21)
    rng = np.random.default_rng(0)
    acts = random_actions(envs[0], rng)
    for env in envs:
        env.step(acts)
    return envs


def _assert_same_future(env, twin, n_steps=5):
    """Both envs continue identically (so the rejected call changed nothing)."""
    assert env.agents == twin.agents
    assert np.array_equal(env.state(), twin.state())
    rng = np.random.default_rng(99)
    for _ in range(n_steps):
        acts = random_actions(env, rng)
        obs_a, rew_a, _, _, inf_a = env.step(acts)
        obs_b, rew_b, _, _, inf_b = twin.step(acts)
        sa, sb = snapshot(obs_a, inf_a, rew_a), snapshot(obs_b, inf_b, rew_b)
        for key in sa:
            assert np.array_equal(sa[key], sb[key]), key


def _good():
    return {f"auv_{i}": np.zeros(3) for i in range(3)}


BAD_ACTIONS = [
    ("nan", {**_good(), "auv_1": np.array([0.0, np.nan, 0.0])}, ValueError, ["auv_1", "NaN"]),
    ("inf", {**_good(), "auv_2": np.array([np.inf, 0.0, 0.0])}, ValueError, ["auv_2", "inf"]),
    ("minus_inf", {**_good(), "auv_0": np.array([0.0, 0.0, -np.inf])}, ValueError, ["auv_0"]),
    ("two_nan", {**_good(), "auv_0": np.full(3, np.nan), "auv_2": np.full(3, np.nan)}, ValueError,
     ["auv_0", "auv_2"]),
    ("short", {**_good(), "auv_1": np.zeros(2)}, ValueError, ["auv_1", "(3,)"]),
    ("long", {**_good(), "auv_0": np.zeros(4)}, ValueError, ["auv_0", "(3,)"]),
    ("matrix", {**_good(), "auv_0": np.zeros((1, 3))}, ValueError, ["auv_0", "(3,)"]),
    ("missing", {"auv_0": np.zeros(3), "auv_2": np.zeros(3)}, ValueError, ["auv_1", "missing"]),
    ("unknown", {**_good(), "auv_7": np.zeros(3)}, ValueError, ["auv_7", "unknown"]),
    ("non_numeric", {**_good(), "auv_1": np.array(["a", "b", "c"])}, ValueError, ["auv_1"]),
]


def _case_id(case) -> str:
    return case.values[0] if hasattr(case, "values") else case[0]


@pytest.mark.parametrize(("name", "actions", "exc", "fragments"), BAD_ACTIONS, ids=[_case_id(b) for b in BAD_ACTIONS])
def test_bad_action_rejected_and_state_unchanged(name, actions, exc, fragments):
    env, twin = _twins()
    with pytest.raises(exc) as info:
        env.step(actions)
    for fragment in fragments:
        assert fragment in str(info.value), f"{fragment!r} not in {str(info.value)!r}"
    _assert_same_future(env, twin)


def test_thrust_yaw_rejects_force_shaped_actions():
    env, twin = _twins(action_mode="thrust_yaw")
    with pytest.raises(ValueError, match=re.escape("(2,)")):
        env.step(_good())
    _assert_same_future(env, twin)


def test_out_of_box_actions_are_clipped_not_rejected():
    env, twin = _twins()
    big = {a: np.array([7.0, -3.0, 1.5]) for a in env.agents}
    unit = {a: np.array([1.0, -1.0, 1.0]) for a in env.agents}
    out_a, out_b = env.step(big), twin.step(unit)
    for a in env.possible_agents:
        assert np.array_equal(out_a[0][a], out_b[0][a])
        assert np.array_equal(out_a[4][a]["tau"], [250.0, -250.0, 500.0])


# ---------------------------------------------------------------------------------------------- bad resets
BAD_OPTIONS = [
    ("eta_shape", {"eta": np.zeros((2, 3))}, ["eta", "(3, 3)"]),
    ("eta_flat", {"eta": np.zeros(9)}, ["eta", "(3, 3)"]),
    ("eta_text", {"eta": [["a", "b", "c"]] * 3}, ["eta", "numeric"]),
    ("eta_nan", {"eta": np.full((3, 3), np.nan)}, ["eta", "finite"]),
    ("eta_inf", {"eta": [[0, 0, 0], [0, np.inf, 0], [0, 0, 0]]}, ["eta", "finite"]),
    ("nu_shape", {"nu": np.zeros((3, 2))}, ["nu", "(3, 3)"]),
    ("eta_dict_missing_agent", {"eta": {"auv_0": [0, 0, 0], "auv_1": [0, 0, 0]}}, ["eta", "auv_2"]),
]


@pytest.mark.parametrize(("name", "options", "fragments"), BAD_OPTIONS, ids=[b[0] for b in BAD_OPTIONS])
def test_bad_reset_options_rejected_and_state_unchanged(name, options, fragments):
    env, twin = _twins()
    with pytest.raises(ValueError) as info:
        env.reset(seed=5, options=options)
    for fragment in fragments:
        assert fragment in str(info.value), f"{fragment!r} not in {str(info.value)!r}"
    _assert_same_future(env, twin)


def test_options_must_be_a_dict():
    env, twin = _twins()
    with pytest.raises(TypeError, match="options"):
        env.reset(options=[1, 2, 3])
    _assert_same_future(env, twin)


@pytest.mark.parametrize("seed", [-1, 2.5, "7", True])
def test_bad_seed_rejected_and_state_unchanged(seed):
    env, twin = _twins()
    with pytest.raises((ValueError, TypeError), match="seed"):
        env.reset(seed=seed)
    _assert_same_future(env, twin)


def test_valid_options_set_the_initial_state():
    env = auv_formation_v0.parallel_env()
    eta = np.array([[0.0, 100.0, 0.1], [-20.0, 90.0, 0.0], [-20.0, 110.0, -0.1]])
    nu = np.array([[1.0, 0.0, 0.0], [0.5, 0.1, 0.0], [0.0, 0.0, 0.01]])
    _, infos = env.reset(seed=0, options={"eta": eta, "nu": {f"auv_{i}": nu[i] for i in range(3)}})
    for i, a in enumerate(env.possible_agents):
        assert np.array_equal(infos[a]["eta"], eta[i]) and np.array_equal(infos[a]["nu"], nu[i])


# ---------------------------------------------------------------------------------------------- episode state
def test_step_before_reset_raises():
    env = auv_formation_v0.parallel_env()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(_good())


def test_step_after_the_episode_ended_raises_and_reset_recovers():
    env = auv_formation_v0.parallel_env(max_cycles=2)
    env.reset(seed=0)
    env.step(_good())
    _, _, _, trunc, _ = env.step(_good())
    assert all(trunc.values()) and env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step(_good())
    obs, _ = env.reset(seed=0)
    assert set(obs) == set(env.possible_agents)
    env.step(_good())


def test_rejected_step_does_not_end_the_episode_or_count_a_cycle():
    envs = [auv_formation_v0.parallel_env(max_cycles=3) for _ in range(2)]
    for e in envs:
        e.reset(seed=1)
    env, twin = envs
    for _ in range(5):
        with pytest.raises(ValueError):
            env.step({"auv_0": np.full(3, np.nan), "auv_1": np.zeros(3), "auv_2": np.zeros(3)})
    for k in range(3):
        _, _, _, ta, ia = env.step(_good())
        _, _, _, tb, ib = twin.step(_good())
        assert ta == tb and all(ta.values()) == (k == 2)
        assert ia["auv_0"]["t"] == ib["auv_0"]["t"]
