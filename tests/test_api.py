"""PettingZoo API conformance and the documented contract of auv_formation_v0 (module docstring)."""

from __future__ import annotations

import copy
import functools
import json
import pickle
import types

import numpy as np
import pytest
from conftest import random_actions, rollout, terms
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test, parallel_seed_test

from auv_formation_env import auv_formation_v0
from auv_formation_env.config import DEFAULT_REWARD_WEIGHTS, REWARD_TERMS
from auv_formation_env.core.info import AgentInfo

NUM_CYCLES = 12

CONFIGS = {
    "n1": {"n_agents": 1},
    "n2": {"n_agents": 2},
    "n3": {"n_agents": 3},
    "n8": {"n_agents": 8},
    "circle": {"path": "circle"},
    "sinusoid": {"path": "sinusoid"},
    "sinusoid_sin": {"path": "sinusoid_sin"},
    "line": {"path": "line"},
    "lemniscate": {"path": "lemniscate"},
    "perfect_comms": {"comms": "perfect"},
    "lossy_acoustic": {"comms": "acoustic", "packet_loss": 0.3, "packet_loss_model": "distance"},
    "gauss_markov": {"current": "gauss_markov"},
    "thrust_yaw": {"action_mode": "thrust_yaw"},
    "paper_circle": {"scenario": "paper_circle"},
    "paper_sinusoid": {"scenario": "paper_sinusoid"},
    "paper_sinusoid_sin": {"scenario": "paper_sinusoid_sin"},
}
GRID = pytest.mark.parametrize("kw", list(CONFIGS.values()), ids=list(CONFIGS))

DOCUMENTED_INFO_SHAPES = {
    "eta": (3,), "nu": (3,), "eta_d": (3,), "eta_d_dot": (3,), "eta_d_ddot": (3,),
    "theta": (), "theta_dot": (), "theta_ddot": (), "tau": (3,), "action": (3,),
    "pos_error": (), "heading_error": (), "formation_error": (), "consensus_error": (), "n_heard": (),
    "collision": (), "min_distance": (), "t": (), "formation_offset": (3,), "leader_access": (),
    "leader_theta": (), "leader_theta_dot": (),
}


def _short(kw: dict, max_cycles: int = 2 * NUM_CYCLES) -> dict:
    return {**kw, "max_cycles": max_cycles}


def _env_module(kw: dict) -> types.SimpleNamespace:
    """A stand-in for the auv_formation_v0 module whose constructors carry ``kw`` (for max_cycles_test)."""
    return types.SimpleNamespace(
        parallel_env=functools.partial(auv_formation_v0.parallel_env, **kw),
        env=functools.partial(auv_formation_v0.env, **kw),
    )


# ---------------------------------------------------------------------------------------------- pettingzoo.test
@GRID
def test_aec_api(kw):
    api_test(auv_formation_v0.env(**_short(kw)), num_cycles=NUM_CYCLES)


@GRID
def test_parallel_api(kw):
    parallel_api_test(auv_formation_v0.parallel_env(**_short(kw)), num_cycles=NUM_CYCLES)


@GRID
def test_parallel_seed(kw):
    parallel_seed_test(functools.partial(auv_formation_v0.parallel_env, **_short(kw)), num_cycles=NUM_CYCLES)


def test_max_cycles_module():
    max_cycles_test(auv_formation_v0)


@GRID
def test_max_cycles_grid(kw):
    # max_cycles_test needs episodes that do not terminate early under random actions. The paper presets
    # map one unit of action to 1e6 N, which sends the plant to a non-finite state in a few steps, so they
    # are checked with the documented actuator envelope.
    if "scenario" in kw:
        kw = {**kw, "actuator_limits": True}
    max_cycles_test(_env_module(kw))


@pytest.mark.parametrize("kw", [{}, {"n_agents": 1}, {"scenario": "paper_circle", "comms": "acoustic"}],
                         ids=["default", "n1", "paper_circle_acoustic"])
def test_render(kw):
    pytest.importorskip("auv_formation_env.auv_formation.rendering")
    from pettingzoo.test import render_test

    render_test(functools.partial(auv_formation_v0.env, **_short(kw)))


def test_rgb_array_frame_size():
    pytest.importorskip("auv_formation_env.auv_formation.rendering")
    env = auv_formation_v0.parallel_env(render_mode="rgb_array", render_size=128)
    env.reset(seed=0)
    frame = env.render()
    env.close()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert max(frame.shape[:2]) == 128
    assert frame.std() > 0  # not a blank image


def test_truncation_at_max_cycles():
    env = auv_formation_v0.parallel_env(max_cycles=5, comms="perfect")
    env.reset(seed=0)
    for k in range(5):
        _, _, term, trunc, _ = env.step({a: np.zeros(3) for a in env.agents})
        assert not any(term.values())
        assert all(trunc.values()) == (k == 4)
    assert env.agents == []


def test_divergence_terminates_whole_fleet():
    far = ((0.0, -300.0, 0.0), (10.0, 100.0, 0.0), (-10.0, 100.0, 0.0))
    env = auv_formation_v0.parallel_env(init_eta=far, divergence_bound=200.0)
    env.reset(seed=0)
    _, _, term, trunc, _ = env.step({a: np.zeros(3) for a in env.agents})
    assert all(term.values()) and not any(trunc.values())
    assert env.agents == []


# ---------------------------------------------------------------------------------------------- registry, pickling
def test_registry_make():
    pettingzoo = pytest.importorskip("pettingzoo")
    if not hasattr(pettingzoo, "make"):
        pytest.skip("this PettingZoo has no registry")
    par = pettingzoo.make("parallel", "auv_formation_v0", n_agents=2)
    assert par.possible_agents == ["auv_0", "auv_1"]
    par.reset(seed=0)
    par.step({a: np.zeros(3) for a in par.agents})
    aec = pettingzoo.make("aec", "auv_formation_v0", n_agents=2)
    aec.reset(seed=0)
    assert aec.agent_selection == "auv_0"


LOSSY_CURRENT_PAYLOAD = CONFIGS["lossy_acoustic"] | CONFIGS["gauss_markov"] | {"payload_random_mass": 50.0}


@pytest.mark.parametrize("kw", [{}, LOSSY_CURRENT_PAYLOAD], ids=["default", "lossy_current_payload"])
def test_pickle_roundtrip_steps_identically(kw):
    env = auv_formation_v0.parallel_env(max_cycles=50, **kw)
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(3):
        env.step(random_actions(env, rng))
    twin = pickle.loads(pickle.dumps(env))
    for _ in range(10):
        actions = random_actions(env, rng)
        out_a = env.step(actions)
        out_b = twin.step(actions)
        for a in env.possible_agents:
            assert np.array_equal(out_a[0][a], out_b[0][a])
            assert out_a[1][a] == out_b[1][a]
            assert np.array_equal(out_a[4][a]["eta"], out_b[4][a]["eta"])
            assert np.array_equal(out_a[4][a]["theta"], out_b[4][a]["theta"])
    # both continue the same seed stream into the next episode
    assert np.array_equal(env.reset()[0]["auv_0"], twin.reset()[0]["auv_0"])


# ---------------------------------------------------------------------------------------------- spaces
@pytest.mark.parametrize(
    ("kw", "obs_dim", "act_dim"),
    [
        ({}, 42, 3),
        ({"n_agents": 1}, 42, 3),  # K = n_neighbors slots at every fleet size (unused: zero)
        ({"n_agents": 2}, 42, 3),
        ({"n_agents": 8}, 42, 3),
        ({"n_agents": 8, "n_neighbors": 7}, 74, 3),
        ({"n_agents": 8, "n_neighbors": 20}, 178, 3),
        ({"n_neighbors": 0}, 18, 3),
        ({"action_mode": "thrust_yaw"}, 42, 2),
    ],
)
def test_spaces_match_docs(kw, obs_dim, act_dim):
    env = auv_formation_v0.parallel_env(max_cycles=10, **kw)
    n = env.config.n_agents
    assert env.possible_agents == [f"auv_{i}" for i in range(n)]
    for a in env.possible_agents:
        osp, asp = env.observation_space(a), env.action_space(a)
        assert osp.shape == (obs_dim,) and osp.dtype == np.float32
        assert np.all(osp.low == -10.0) and np.all(osp.high == 10.0)
        assert asp.shape == (act_dim,) and asp.dtype == np.float32
        assert np.all(asp.low == -1.0) and np.all(asp.high == 1.0)
    assert env.state_space.shape == (21 * n + 3,)
    for snap in rollout(env, seed=1, n_steps=5):
        assert snap["obs"].dtype == np.float32
        assert all(env.observation_space(a).contains(o) for a, o in zip(env.possible_agents, snap["obs"], strict=True))


@pytest.mark.parametrize("kw", [{}, {"n_agents": 1}, {"n_agents": 5, "current": "constant"}], ids=["n3", "n1", "n5"])
def test_state_matches_state_space_and_truth(kw):
    env = auv_formation_v0.parallel_env(max_cycles=10, payload_events=((0.0, 0, 40.0),), privileged_info=True, **kw)
    obs, infos = env.reset(seed=2)
    for _ in range(4):
        state = env.state()
        assert env.state_space.contains(state)
        n = env.config.n_agents
        per_agent = state[: 21 * n].reshape(n, 21)
        for i, a in enumerate(env.possible_agents):
            assert np.allclose(per_agent[i, :18], obs[a][:18], atol=1e-6)
            rel = (infos[a]["eta"][:2] - infos[a]["eta_d"][:2]) / 20.0
            assert np.allclose(per_agent[i, 18:20], rel, rtol=1e-6)
            assert per_agent[i, 20] == pytest.approx(infos[a]["truth_payload_mass"] / 100.0)
        assert np.allclose(state[21 * n: 21 * n + 2], infos["auv_0"]["truth_current"], rtol=1e-6)
        obs, _, _, _, infos = env.step({a: np.zeros(3) for a in env.agents})
    assert state[-1] == pytest.approx(3 / 10)  # episode time fraction of the last state taken
    assert infos["auv_0"]["truth_payload_mass"] == 40.0


# ---------------------------------------------------------------------------------------------- infos
@pytest.mark.parametrize("kw", [{}, {"n_agents": 1}, {"action_mode": "thrust_yaw", "current": "gauss_markov"}],
                         ids=["default", "n1", "thrust_yaw_current"])
def test_infos_have_every_documented_key(kw):
    env = auv_formation_v0.parallel_env(max_cycles=10, **kw)
    n = env.config.n_agents
    _, infos = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for step in range(3):
        assert set(infos) == set(env.possible_agents)
        for a, info in infos.items():
            for key, shape in DOCUMENTED_INFO_SHAPES.items():
                assert key in info, f"infos[{a}] lacks {key!r}"
                assert np.shape(info[key]) == shape, key
                if not (key == "min_distance" and n == 1):  # a lone vehicle has no nearest neighbour: inf
                    assert np.all(np.isfinite(np.asarray(info[key], dtype=float))), key
            assert set(terms(info)) == set(REWARD_TERMS)
            assert np.shape(info["messages"]) == (n, 10)
            assert not any(k.startswith("truth") for k in info), "privileged truth without privileged_info=True"
            assert all(not isinstance(v, dict) for v in info.values()), "infos must be flat"
            assert isinstance(info["n_heard"], int) and isinstance(info["collision"], bool)
            assert isinstance(info["leader_access"], bool)
            assert info["t"] == pytest.approx(step * env.config.dt)
        _, _, _, _, infos = env.step(random_actions(env, rng))


def _same_info(a: dict, b: dict) -> None:
    """Same keys in the same order, same types, same values bit for bit."""
    assert list(a) == list(b)
    for k in a:
        assert type(a[k]) is type(b[k]), k
        if isinstance(a[k], np.ndarray):
            assert a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]), k
        else:
            assert a[k] == b[k] or (a[k] != a[k] and b[k] != b[k]), k


def _read_info_once_and_later():
    """(env, eager, fresh): ``eager`` = step 2's infos of auv_1 read at once as a plain dict; ``fresh()`` =
    the same step's infos of auv_1, never used yet, from a re-run of the same seed."""
    env = auv_formation_v0.parallel_env(comms="perfect", privileged_info=True, current="gauss_markov")
    actions = {a: np.full(3, 0.3) for a in env.possible_agents}

    def fresh():
        env.reset(seed=5)
        env.step(actions)
        return env.step(actions)[4]["auv_1"]

    return env, dict(fresh()), fresh


CONSUMERS = {
    "getitem": lambda d: {k: d[k] for k in list(dict(d))},  # list(dict(d)) fills d first; getitem alone below
    "iter": lambda d: {k: dict.__getitem__(d, k) for k in d},
    "keys_values": lambda d: dict(zip(d.keys(), d.values(), strict=True)),
    "items": lambda d: dict(d.items()),
    "dict": dict,
    "unpack": lambda d: {**d},
    "or": lambda d: d | {},
    "ror": lambda d: {} | d,
    "update": lambda d: (lambda out: (out.update(d), out)[1])({}),
    "copy": lambda d: d.copy(),
    "copy.copy": copy.copy,
    "deepcopy": copy.deepcopy,
    "pickle": lambda d: pickle.loads(pickle.dumps(d)),
    "json": lambda d: json.loads(json.dumps(d, default=lambda a: a.tolist())),
}


@pytest.mark.parametrize("consumer", list(CONSUMERS), ids=list(CONSUMERS))
def test_infos_built_on_first_use_are_the_steps_values_for_every_consumer(consumer):
    """Each infos[agent] is filled from the step's snapshot at its first use (docs page, Info): whatever
    touches it first, it then holds that step's values, also after more steps and a reset."""
    env, eager, fresh = _read_info_once_and_later()
    info = fresh()
    env.step({a: np.full(3, -0.7) for a in env.possible_agents})  # the simulator moves on ...
    env.reset(seed=9)  # ... and starts another episode before the infos are read
    assert isinstance(info, dict)
    got = CONSUMERS[consumer](info)
    if consumer == "json":
        got = {k: np.asarray(v) if isinstance(eager[k], np.ndarray) else v for k, v in got.items()}
    _same_info(got, eager)
    _same_info(info, eager)
    assert type(info) is AgentInfo


def test_an_unused_info_answers_every_dict_query_and_change():
    env, eager, fresh = _read_info_once_and_later()
    assert len(fresh()) == len(eager) and bool(fresh())
    assert "eta" in fresh() and "nope" not in fresh()
    assert fresh().get("theta") == eager["theta"] and fresh().get("nope", 7) == 7
    assert fresh()["n_heard"] == eager["n_heard"]
    assert list(reversed(fresh())) == list(reversed(eager))
    assert repr(fresh()) == repr(eager)
    a, b = fresh(), fresh()
    with pytest.raises(ValueError, match="ambiguous"):  # both compared value by value (arrays inside) ...
        _ = a == b
    assert dict.__len__(a) == dict.__len__(b) == len(eager)  # ... so both were filled first
    info = fresh()
    info["mine"] = 1.0
    assert list(info) == [*eager, "mine"]
    info = fresh()
    assert info.pop("t") == eager["t"] and "t" not in info
    info = fresh()
    del info["theta"]
    assert len(info) == len(eager) - 1
    info = fresh()
    assert info.setdefault("theta", 99.0) == eager["theta"]
    info = fresh()
    info.update(theta=1.5)
    assert info["theta"] == 1.5 and len(info) == len(eager)
    info = fresh()
    info.clear()
    assert info == {}
    info = fresh()
    assert info.popitem()[0] == list(eager)[-1]


def test_info_tau_and_action_follow_the_documented_scaling():
    env = auv_formation_v0.parallel_env(comms="perfect")
    env.reset(seed=0)
    actions = {"auv_0": np.array([1.0, -1.0, 0.5]), "auv_1": np.array([-0.5, 0.25, -1.0]),
               "auv_2": np.array([3.0, -7.0, 0.0])}  # out of the box: clipped
    _, _, _, _, infos = env.step(actions)
    expected = {"auv_0": [250.0, -250.0, 250.0], "auv_1": [-62.5, 62.5, -500.0], "auv_2": [250.0, -250.0, 0.0]}
    for a, tau in expected.items():
        assert np.allclose(infos[a]["tau"], tau, rtol=1e-12)
        assert np.allclose(infos[a]["action"], np.clip(actions[a], -1, 1))
    env_ty = auv_formation_v0.parallel_env(action_mode="thrust_yaw", actuator_limits=False)
    env_ty.reset(seed=0)
    _, _, _, _, infos = env_ty.step({a: np.array([1e-4, -2e-4]) for a in env_ty.agents})
    assert np.allclose(infos["auv_0"]["tau"], [100.0, 0.0, -200.0], rtol=1e-12)
    assert np.allclose(infos["auv_0"]["action"], [1e-4, 0.0, -2e-4])


def test_formation_offset_info_is_the_designation_vector():
    env = auv_formation_v0.parallel_env(formation="paper")
    _, infos = env.reset(seed=0)
    offsets = np.stack([infos[a]["formation_offset"] for a in env.possible_agents])
    assert np.allclose(offsets, [[0, 100, 0], [0, 0, 0], [0, 150, 0]])


# ---------------------------------------------------------------------------------------------- rewards
def _weights_sum(env) -> float:
    return sum(env.config.weights.values())


@pytest.mark.parametrize(
    "kw",
    [{}, {"reward_weights": {"tracking": 3.0, "collision": 0.0}}, {"n_agents": 8, "packet_loss": 0.3},
     {"action_mode": "thrust_yaw"}],
    ids=["default", "custom_weights", "n8", "thrust_yaw"],
)
def test_rewards_within_bounds_and_sum_of_terms(kw):
    env = auv_formation_v0.parallel_env(max_cycles=30, **kw)
    weights = env.config.weights
    assert _weights_sum(env) == pytest.approx(sum({**DEFAULT_REWARD_WEIGHTS, **kw.get("reward_weights", {})}.values()))
    env.reset(seed=4)
    rng = np.random.default_rng(1)
    seen = 0
    while env.agents:
        _, rewards, _, _, infos = env.step(random_actions(env, rng))
        for a, r in rewards.items():
            weighted = terms(infos[a])
            assert -_weights_sum(env) - 1e-12 <= r <= 0.0
            assert r == pytest.approx(sum(weighted.values()), abs=1e-12)
            for name, value in weighted.items():
                assert -weights[name] - 1e-12 <= value <= 0.0, name
            seen += 1
    assert seen > 0


def test_reward_terms_match_their_documented_formulas():
    env = auv_formation_v0.parallel_env(comms="perfect")
    env.reset(seed=0)
    env.step({a: np.full(3, 0.5) for a in env.agents})
    actions = {a: np.array([1.0, -0.5, 0.0]) for a in env.agents}
    _, _, _, _, infos = env.step(actions)
    w = env.config.weights
    for a in env.agents:
        info, weighted = infos[a], terms(infos[a])
        e, f = info["pos_error"], info["formation_error"]
        assert weighted["tracking"] == pytest.approx(-w["tracking"] * e / (e + 10.0))
        assert weighted["heading"] == pytest.approx(-w["heading"] * 0.5 * (1 - np.cos(info["heading_error"])))
        assert weighted["formation"] == pytest.approx(-w["formation"] * f / (f + 10.0))
        assert weighted["effort"] == pytest.approx(-w["effort"] * np.mean(np.array([1.0, -0.5, 0.0]) ** 2))
        assert weighted["rate"] == pytest.approx(-w["rate"] * np.mean((np.array([0.5, -1.0, -0.5]) / 2) ** 2))
        assert weighted["collision"] == 0.0


def test_collision_is_reported_and_costs_its_weight():
    close = ((0.0, 100.0, 0.0), (0.0, 101.0, 0.0), (-40.0, 80.0, 0.0))
    env = auv_formation_v0.parallel_env(init_eta=close, terminate_on_collision=False, comms="perfect")
    _, infos = env.reset(seed=0)
    assert infos["auv_0"]["collision"] and infos["auv_1"]["collision"] and not infos["auv_2"]["collision"]
    assert infos["auv_0"]["min_distance"] == pytest.approx(1.0)
    _, rewards, term, _, infos = env.step({a: np.zeros(3) for a in env.agents})
    assert not any(term.values())
    assert infos["auv_0"]["reward_collision"] == -5.0
    assert infos["auv_2"]["reward_collision"] == 0.0
    assert rewards["auv_0"] >= -_weights_sum(env)
    env_t = auv_formation_v0.parallel_env(init_eta=close, terminate_on_collision=True, comms="perfect")
    env_t.reset(seed=0)
    _, _, term, _, _ = env_t.step({a: np.zeros(3) for a in env_t.agents})
    assert all(term.values()) and env_t.agents == []


def test_user_reward_fn_replaces_the_sum():
    seen_keys = set()

    def reward_fn(terms):
        seen_keys.update(terms)
        return -2.0 * terms["cost_tracking"] - terms["pos_error"] * 0.0

    env = auv_formation_v0.parallel_env(reward_fn=reward_fn, comms="perfect")
    env.reset(seed=0)
    for _ in range(3):
        _, rewards, _, _, infos = env.step({a: np.zeros(3) for a in env.agents})
        for a, r in rewards.items():
            e = infos[a]["pos_error"]
            assert r == pytest.approx(-2.0 * e / (e + 10.0), rel=1e-12)
    assert {f"cost_{t}" for t in REWARD_TERMS} <= seen_keys
    assert {"pos_error", "heading_error", "formation_error", "min_distance", "action", "prev_action"} <= seen_keys


def test_bad_reward_fn_output_is_rejected():
    env = auv_formation_v0.parallel_env(reward_fn=lambda terms: np.zeros(2))
    with pytest.raises(ValueError, match="reward_fn"):
        env.reset(seed=0)
        env.step({a: np.zeros(3) for a in env.agents})
