"""Finite by construction: for configurations the validator accepts (the paper presets included) and adversarial
action sequences (bang-bang, max-magnitude, alternating, random; unlimited actuators), every step's
observations, rewards, state and infos are finite (but for the two documented sentinels: ``min_distance`` is
inf for a lone vehicle, a message's age is inf while it is not valid), the terminal step included; the reward
stays in [-sum w, 0]; a plant that leaves ``PLANT_BOUND`` ends the episode with ``end_reason`` 3.

Property-based (hypothesis, derandomised so CI runs the same examples); run with
``--hypothesis-show-statistics`` for the example counts. Budget: well under a minute together.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from auv_formation_env import auv_formation_v0  # noqa: E402
from auv_formation_env.core.info import END_NONFINITE, INFO_FIELDS  # noqa: E402
from auv_formation_env.core.physics import PLANT_BOUND  # noqa: E402
from auv_formation_env.core.sim import PARALLEL_MIN_BATCH  # noqa: E402
from auv_formation_env.vector import AUVFormationVectorEnv  # noqa: E402

PRESETS = ("default", "paper_circle", "paper_sinusoid", "paper_sinusoid_sin")
PATTERNS = ("bang_bang", "max_magnitude", "alternating", "random", "spin")
STEPS = 60
SETTINGS = settings(max_examples=60, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow])


@st.composite
def configs(draw) -> dict:
    """Keywords the validator accepts: a preset, with or without actuator limits, and a few variations."""
    kw: dict = {"scenario": draw(st.sampled_from(PRESETS)), "max_cycles": STEPS}
    kw["actuator_limits"] = draw(st.booleans())
    if draw(st.booleans()):
        kw["action_mode"] = draw(st.sampled_from(["force", "thrust_yaw"]))
    if kw["scenario"] == "default":
        kw["n_agents"] = draw(st.integers(1, 5))
        kw["path"] = draw(st.sampled_from(["circle", "sinusoid", "sinusoid_sin", "line", "lemniscate"]))
        kw["comms"] = draw(st.sampled_from(["acoustic", "perfect"]))
        kw["current"] = draw(st.sampled_from(["none", "constant", "gauss_markov"]))
        kw["dt"] = draw(st.sampled_from([0.1, 0.5, 1.0]))
        kw["divergence_bound"] = draw(st.sampled_from([500.0, 1e5, math.inf]))
        kw["terminate_on_collision"] = draw(st.booleans())
        kw["payload_random_mass"] = draw(st.sampled_from([0.0, 30.0]))
    return kw


def action_sequence(pattern: str, rng: np.random.Generator, shape: tuple, steps: int, scale: float) -> np.ndarray:
    """(steps, *shape) actions of an adversarial pattern; ``scale`` > 1 gives out-of-box actions (clipped)."""
    if pattern == "bang_bang":
        a = rng.choice([-1.0, 1.0], size=(steps, *shape))
    elif pattern == "max_magnitude":
        a = np.broadcast_to(rng.choice([-1.0, 1.0], size=shape), (steps, *shape)).copy()
    elif pattern == "alternating":
        sign = np.where(np.arange(steps) % 2 == 0, 1.0, -1.0).reshape((steps,) + (1,) * len(shape))
        a = sign * rng.choice([-1.0, 1.0], size=shape)
    elif pattern == "spin":  # full yaw moment, full surge: the fastest way to wind up the heading
        a = np.zeros((steps, *shape))
        a[..., 0], a[..., -1] = 1.0, 1.0
    else:
        a = rng.uniform(-1.0, 1.0, size=(steps, *shape))
    return a * scale


def assert_finite_infos(info: dict, n_agents: int) -> None:
    for f in INFO_FIELDS:
        if f.name not in info:
            continue
        value = np.asarray(info[f.name], dtype=float)
        if f.name == "min_distance":
            assert np.isfinite(value) or (n_agents == 1 and value == np.inf), (f.name, value)
        elif f.name == "messages":
            valid = value[..., 0] == 1.0
            assert np.all(np.isfinite(np.delete(value, 1, axis=-1))), "messages"
            assert np.all(np.isfinite(value[..., 1][valid])) and np.all(value[..., 1][~valid] == np.inf), "ages"
        else:
            assert np.all(np.isfinite(value)), (f.name, value)


def run_parallel(kw: dict, pattern: str, seed: int, scale: float) -> dict:
    """One episode of the parallel env: asserts every step's outputs; returns what ended it. A configuration the
    validator refuses is not an example (``hypothesis.reject``): only accepted ones must stay finite."""
    try:
        env = auv_formation_v0.parallel_env(**kw)
    except ValueError:
        hypothesis.reject()
    n, dim = env.config.n_agents, env.config.action_dim
    bound = -float(np.sum(env._sim.params.weights))
    obs, infos = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    actions = action_sequence(pattern, rng, (n, dim), STEPS, scale)
    step = 0
    rewards: dict = {}
    while env.agents:
        obs, rewards, term, trunc, infos = env.step(dict(zip(env.possible_agents, actions[step], strict=True)))
        step += 1
        for a in env.possible_agents:
            assert np.all(np.isfinite(obs[a])) and np.all(np.abs(obs[a]) <= 10.0), a
            assert math.isfinite(rewards[a]) and bound - 1e-12 <= rewards[a] <= 0.0, (a, rewards[a])
            assert_finite_infos(infos[a], n)
        assert np.all(np.isfinite(env.state()))
    first = env.possible_agents[0]
    return {"steps": step, "end_reason": infos[first]["end_reason"], "eta": infos[first]["eta"]}


@SETTINGS
@given(kw=configs(), pattern=st.sampled_from(PATTERNS), seed=st.integers(0, 2**32 - 1),
       scale=st.sampled_from([1.0, 1.0, 50.0]))
def test_parallel_env_outputs_finite_under_adversarial_actions(kw, pattern, seed, scale):
    out = run_parallel(kw, pattern, seed, scale)
    assert 1 <= out["steps"] <= STEPS
    assert np.all(np.abs(out["eta"]) <= PLANT_BOUND)


@settings(max_examples=8, deadline=None, derandomize=True, database=None)
@given(preset=st.sampled_from(PRESETS), pattern=st.sampled_from(PATTERNS), seed=st.integers(0, 2**32 - 1))
def test_vector_env_on_the_pool_outputs_finite(preset, pattern, seed):
    venv = AUVFormationVectorEnv(num_envs=PARALLEL_MIN_BATCH, scenario=preset, actuator_limits=False, max_cycles=40)
    bound = -float(np.sum(venv.sim.params.weights))
    venv.reset(seed=seed)
    rng = np.random.default_rng(seed)
    actions = action_sequence(pattern, rng, venv.action_shape, 40, 1.0)
    for a in actions:
        obs, rew, term, trunc, infos = venv.step(a)
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))
        assert np.all((rew >= bound - 1e-12) & (rew <= 0.0))
        for k in ("eta", "nu", "tau", "eta_d", "theta", "pos_error", "reward_tracking", "reward_heading"):
            assert np.all(np.isfinite(infos[k])), k
        if infos["_final"].any():
            final = infos["final_info"]
            assert np.all(np.isfinite(infos["final_obs"][infos["_final"]]))
            assert np.all(np.isfinite(final["eta"][infos["_final"]]))
            reasons = final["end_reason"][infos["_final"]][:, 0]
            assert np.array_equal(reasons == END_NONFINITE, final["nonfinite"][infos["_final"]])


def test_unlimited_bang_bang_on_a_paper_preset_ends_with_a_reason_and_finite_outputs():
    """The issue's case: paper_circle, unlimited actuators, bang-bang; the terminal step used to return rewards of
    -2.9e43 or NaN. Now the run ends by a non-finite plant (or divergence) with finite outputs."""
    reasons = set()
    for seed in range(6):
        out = run_parallel({"scenario": "paper_circle", "max_cycles": 400}, "bang_bang", seed, 1.0)
        reasons.add(out["end_reason"])
    assert reasons <= {0, 2, 3}
    assert reasons & {2, 3}, "bang-bang with unlimited actuators should end some episodes early"


def test_the_plant_guard_undoes_a_step_that_leaves_the_bound():
    env = auv_formation_v0.parallel_env(scenario="paper_circle", max_cycles=50)
    env.reset(seed=0, options={"nu": np.full((3, 3), 9e6)})  # starts near the bound, leaves it at once
    before = env._sim.out["eta"].copy()
    obs, rewards, term, trunc, infos = env.step({a: np.ones(3) for a in env.agents})
    assert all(term.values()) and infos["auv_0"]["end_reason"] == END_NONFINITE
    assert np.array_equal(infos["auv_0"]["eta"], before[0, 0])  # the last state within the bound
    assert all(math.isfinite(r) for r in rewards.values())
