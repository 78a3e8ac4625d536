"""Shared helpers for the auv_formation_v0 test suite (importable as ``conftest`` from the test modules)."""

from __future__ import annotations

import os

os.environ.setdefault("MPLBACKEND", "Agg")  # the renderer must never open a window in the tests

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from auv_formation_env import auv_formation_v0  # noqa: E402


@pytest.fixture(autouse=True, scope="session")
def _sb3_logs_in_the_session_tmp(tmp_path_factory):
    """Stable-Baselines3 makes a log folder at every ``learn`` (``SB3-<date>`` in /tmp unless ``SB3_LOGDIR``
    says where): the suite's go under its own temporary directory, which pytest prunes, not into /tmp."""
    os.environ.setdefault("SB3_LOGDIR", str(tmp_path_factory.mktemp("sb3")))


def random_actions(env, rng: np.random.Generator, agents=None) -> dict[str, np.ndarray]:
    """Uniform random normalised actions (float64, in [-1, 1]) for the live agents of a parallel env."""
    agents = env.agents if agents is None else agents
    return {a: rng.uniform(-1.0, 1.0, env.action_space(a).shape) for a in agents}


def zero_actions(env) -> dict[str, np.ndarray]:
    return {a: np.zeros(env.action_space(a).shape) for a in env.agents}


def snapshot(obs: dict, infos: dict, rewards: dict | None = None) -> dict[str, np.ndarray]:
    """Stack the per-agent outputs of one step into arrays (agent order = possible_agents order)."""
    agents = list(obs)
    snap = {
        "obs": np.stack([obs[a] for a in agents]),
        "eta": np.stack([infos[a]["eta"] for a in agents]),
        "nu": np.stack([infos[a]["nu"] for a in agents]),
        "theta": np.array([infos[a]["theta"] for a in agents]),
        "theta_dot": np.array([infos[a]["theta_dot"] for a in agents]),
        "n_heard": np.array([infos[a]["n_heard"] for a in agents]),
    }
    if "truth_payload_mass" in infos[agents[0]]:  # envs built with privileged_info=True
        snap["payload"] = np.array([infos[a]["truth_payload_mass"] for a in agents])
        snap["current"] = np.asarray(infos[agents[0]]["truth_current"], dtype=float)
        snap["theta_leader"] = np.array(infos[agents[0]]["truth_theta_leader"])
    if rewards is not None:
        snap["reward"] = np.array([rewards[a] for a in agents])
    return snap


def rollout(env, seed: int | None, n_steps: int, action_seed: int = 0, options: dict | None = None) -> list[dict]:
    """Reset (with ``seed``) and step a parallel env under seeded random actions; one snapshot per step.

    Stops early when the episode ends. The first snapshot is the reset's.
    """
    rng = np.random.default_rng(action_seed)
    obs, infos = env.reset(seed=seed, options=options)
    trace = [snapshot(obs, infos)]
    for _ in range(n_steps):
        if not env.agents:
            break
        obs, rewards, _, _, infos = env.step(random_actions(env, rng))
        trace.append(snapshot(obs, infos, rewards))
    return trace


def assert_traces_equal(a: list[dict], b: list[dict]) -> None:
    """Bit-identical traces (same length, same keys, np.array_equal on every array)."""
    assert len(a) == len(b)
    for k, (sa, sb) in enumerate(zip(a, b, strict=True)):
        assert sa.keys() == sb.keys()
        for key in sa:
            assert np.array_equal(sa[key], sb[key]), f"step {k}: {key} differs"


def make_parallel(**kw):
    return auv_formation_v0.parallel_env(**kw)


def truth(info: dict, key: str):
    """A privileged field of one agent's info (``truth_<key>``; the env needs ``privileged_info=True``)."""
    return info[f"truth_{key}"]


def terms(info: dict) -> dict[str, float]:
    """The weighted reward terms of one agent's info, ``{term: value}`` from the flat ``reward_<term>`` keys."""
    return {k[len("reward_"):]: v for k, v in info.items() if k.startswith("reward_")}
