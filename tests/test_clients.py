"""Real RL clients on auv_formation_v0, out of the box: PettingZoo's own test battery, SuperSuit, TorchRL,
BenchMARL, RLlib and Tianshou. ``test_docs_recipe_runs_as_written`` executes every python block of
docs/clients.md, section by section; the other tests check the same wrappers in more detail (the BenchMARL task
family and its launcher: tests/test_benchmarl_tasks.py).

PettingZoo and SuperSuit are in the ``dev`` extra; TorchRL, BenchMARL, RLlib and Tianshou are in the
``clients`` extra, and each of those tests is skipped, naming the missing package, where it is not
installed. ``api_test``, ``parallel_api_test``, ``parallel_seed_test`` and ``max_cycles_test`` run over the
config grid in test_api.py; this module adds the AEC ``seed_test``, ``state_test`` and ``bombardment_test``.
Episodes are short (``MAX_CYCLES`` steps) so the whole module stays well under a minute on a warm cache.
"""

from __future__ import annotations

import functools
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pettingzoo.test import api_test, bombardment_test, parallel_api_test, seed_test, state_test

from auv_formation_env import auv_formation_v0
from auv_formation_env.core.info import INFO_FIELDS

MAX_CYCLES = 10
N_AGENTS = 3
OBS_DIM = 42  # 18 + 8 K with the default K = 3 neighbour slots
ACT_DIM = 3
PUBLIC_INFO = sorted(f.name for f in INFO_FIELDS if not f.privileged)
PRIVILEGED_INFO = sorted(f.name for f in INFO_FIELDS if f.privileged)
# a plain fleet and a two-vehicle fleet whose infos carry the privileged truth (a float and a (2,) array)
CONFIGS = {"default": {}, "n2_privileged": {"n_agents": 2, "privileged_info": True}}
CONFIG_GRID = pytest.mark.parametrize("kw", list(CONFIGS.values()), ids=list(CONFIGS))


def _kw(**kw: Any) -> dict[str, Any]:
    return {"max_cycles": MAX_CYCLES, **kw}


def _agents(kw: dict[str, Any]) -> list[str]:
    return [f"auv_{i}" for i in range(kw.get("n_agents", N_AGENTS))]


def _client(module: str, extra: str = "clients") -> Any:
    """Import a client library or skip the test, saying which package and which extra provide it."""
    return pytest.importorskip(module, reason=f"{module} is not installed (pip install -e '.[{extra}]')")


# ---------------------------------------------------------------------------------------------- pettingzoo.test
def test_pettingzoo_aec_seed_test():
    seed_test(functools.partial(auv_formation_v0.env, **_kw()), num_cycles=MAX_CYCLES)


def test_pettingzoo_state_test():
    env = auv_formation_v0.env(**_kw())
    state_test(env, auv_formation_v0.parallel_env(**_kw()), num_cycles=MAX_CYCLES)
    env.reset(seed=0)
    assert env.unwrapped.state_space.contains(env.unwrapped.state().astype(np.float32))


def test_pettingzoo_bombardment_test():
    bombardment_test(auv_formation_v0.env(**_kw()), cycles=5 * MAX_CYCLES)


def test_pettingzoo_api_tests_with_privileged_infos():
    kw = _kw(**CONFIGS["n2_privileged"])
    api_test(auv_formation_v0.env(**kw), num_cycles=MAX_CYCLES)
    parallel_api_test(auv_formation_v0.parallel_env(**kw), num_cycles=MAX_CYCLES)


# ---------------------------------------------------------------------------------------------- SuperSuit
def _frame_stacked(stack: int):
    import supersuit as ss

    return ss.frame_stack_v1(ss.clip_actions_v0(auv_formation_v0.parallel_env(**_kw())), stack)


def test_supersuit_frame_stack_on_1d_observations():
    stack = 3
    env, raw = _frame_stacked(stack), auv_formation_v0.parallel_env(**_kw())
    assert env.observation_space("auv_0").shape == (stack * OBS_DIM,)
    obs, raw_obs = env.reset(seed=4)[0], raw.reset(seed=4)[0]
    np.testing.assert_array_equal(obs["auv_0"][:-OBS_DIM], 0.0)  # the frames before the first are zeros
    rng = np.random.default_rng(0)
    history = [raw_obs]
    for _ in range(stack):
        actions = {a: rng.uniform(-1.0, 1.0, ACT_DIM) for a in raw.agents}
        obs, raw_obs = env.step(actions)[0], raw.step(actions)[0]
        history.append(raw_obs)
    for a in raw.agents:  # oldest frame first, the newest last
        np.testing.assert_array_equal(obs[a], np.concatenate([h[a] for h in history[-stack:]]))


def test_supersuit_clip_actions_equals_stepping_with_clipped_actions():
    env, raw = _frame_stacked(1), auv_formation_v0.parallel_env(**_kw())
    env.reset(seed=1), raw.reset(seed=1)
    big = {a: np.array([5.0, -5.0, 0.5]) for a in raw.agents}
    clipped = {a: np.array([1.0, -1.0, 0.5]) for a in raw.agents}
    obs, raw_obs = env.step(big)[0], raw.step(clipped)[0]
    for a in raw.agents:
        np.testing.assert_array_equal(obs[a], raw_obs[a])


def test_supersuit_normalize_obs_maps_into_unit_box():
    import supersuit as ss

    env = ss.normalize_obs_v0(auv_formation_v0.parallel_env(**_kw()))
    space = env.observation_space("auv_0")
    assert (space.low.min(), space.high.max()) == (0.0, 1.0)
    obs = env.reset(seed=2)[0]
    for _ in range(3):
        assert all(space.contains(o) for o in obs.values())
        obs = env.step({a: env.action_space(a).sample() for a in env.agents})[0]


def test_supersuit_vec_env_chain_truncates_and_auto_resets():
    import supersuit as ss

    n_copies = 2
    vec = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(_frame_stacked(2)), n_copies, num_cpus=0,
                                base_class="gymnasium")
    assert vec.num_envs == n_copies * N_AGENTS
    obs, _ = vec.reset(seed=0)
    assert obs.shape == (vec.num_envs, 2 * OBS_DIM)
    rng = np.random.default_rng(3)
    for step in range(1, MAX_CYCLES + 1):
        obs, rew, term, trunc, infos = vec.step(rng.uniform(-2.0, 2.0, (vec.num_envs, ACT_DIM)))
        assert obs.shape == (vec.num_envs, 2 * OBS_DIM) and rew.shape == (vec.num_envs,)
        assert np.isfinite(obs).all() and np.isfinite(rew).all() and not term.any()
        assert trunc.all() == (step == MAX_CYCLES)
        assert all(PUBLIC_INFO == sorted(set(i) - {"terminal_observation"}) for i in infos)
    np.testing.assert_array_equal(obs[:, :OBS_DIM], 0.0)  # auto-reset: a fresh stack after the truncation


# ---------------------------------------------------------------------------------------------- TorchRL
def _torchrl_env(kw: dict[str, Any]):
    _client("torchrl")
    import torch
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    torch.set_num_threads(1)
    # continuous Box actions, no agent ever leaves mid-episode: no action mask and no categorical actions
    return PettingZooWrapper(auv_formation_v0.parallel_env(**_kw(**kw)), use_mask=False, categorical_actions=False,
                             seed=0, device="cpu")


@CONFIG_GRID
def test_torchrl_pettingzoo_wrapper_specs_and_rollout(kw):
    env = _torchrl_env(kw)
    from torchrl.envs.utils import check_env_specs

    agents = _agents(kw)
    assert env.group_map == {"auv": agents}
    check_env_specs(env)
    td = env.rollout(MAX_CYCLES + 5, break_when_any_done=True)  # a random policy from the action spec
    assert td.batch_size == (MAX_CYCLES,)
    obs = td["auv", "observation"]
    assert obs.shape == (MAX_CYCLES, len(agents), OBS_DIM)
    assert td["auv", "action"].abs().max() <= 1.0
    nxt = td["next"]
    assert bool(nxt["truncated"][-1]) and not nxt["truncated"][:-1].any() and not nxt["terminated"].any()
    expected = sorted(PUBLIC_INFO + (PRIVILEGED_INFO if kw.get("privileged_info") else []))
    assert sorted(nxt["auv", "info"].keys()) == expected
    assert nxt["auv", "info", "messages"].shape == (MAX_CYCLES, len(agents), len(agents), 10)
    assert nxt["auv", "info", "t"][-1].tolist() == pytest.approx([MAX_CYCLES * 0.5] * len(agents))  # dt = 0.5


# ---------------------------------------------------------------------------------------------- docs/clients.md
DOCS = Path(__file__).resolve().parents[1] / "docs" / "clients.md"
# the library each section needs (the test is skipped, naming it, where it is not installed)
SECTION_LIBRARY = {"PettingZoo's own tests": "pettingzoo", "SuperSuit": "supersuit", "TorchRL": "torchrl",
                   "BenchMARL": "benchmarl", "RLlib": "ray.rllib", "Tianshou": "tianshou"}


def _doc_sections() -> dict[str, list[str]]:
    """The ``python`` blocks of docs/clients.md by ``##`` section, in order."""
    sections: dict[str, list[str]] = {}
    heading = None
    for part in re.split(r"^(## .*)$", DOCS.read_text(), flags=re.M):
        if part.startswith("## "):
            heading = part[3:].strip()
        elif heading is not None:
            sections[heading] = re.findall(r"^```python\n(.*?)^```", part, flags=re.M | re.S)
    return sections


def test_docs_sections_are_all_covered():
    assert set(_doc_sections()) == set(SECTION_LIBRARY)
    assert all(_doc_sections().values())


@pytest.mark.parametrize("section", list(SECTION_LIBRARY))
def test_docs_recipe_runs_as_written(section, tmp_path, monkeypatch):
    _client(SECTION_LIBRARY[section], "clients" if section not in ("PettingZoo's own tests", "SuperSuit") else "dev")
    monkeypatch.chdir(tmp_path)  # anything a recipe writes lands here
    namespace: dict[str, Any] = {"__name__": f"docs_clients_{section.split()[0].lower()}"}
    exec("from auv_formation_env import auv_formation_v0", namespace)  # the page's first block imports it
    for block in _doc_sections()[section]:
        exec(compile(block, f"docs/clients.md ({section})", "exec"), namespace)


# ---------------------------------------------------------------------------------------------- RLlib
@CONFIG_GRID
def test_rllib_parallel_pettingzoo_env_and_checker(kw):
    _client("ray.rllib")
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
    from ray.rllib.utils.pre_checks.env import check_multiagent_environments

    env = ParallelPettingZooEnv(auv_formation_v0.parallel_env(**_kw(**kw)))
    agents = _agents(kw)
    check_multiagent_environments(env)
    obs, infos = env.reset(seed=0)
    assert sorted(obs) == sorted(infos) == agents and all(o.shape == (OBS_DIM,) for o in obs.values())
    for step in range(1, MAX_CYCLES + 1):
        obs, rew, term, trunc, infos = env.step({a: env.action_space[a].sample() for a in agents})
        assert sorted(rew) == agents and all(np.isfinite(r) for r in rew.values())
        assert term["__all__"] is False and trunc["__all__"] is (step == MAX_CYCLES)
    assert sorted(infos["auv_0"]) == sorted(PUBLIC_INFO + (PRIVILEGED_INFO if kw.get("privileged_info") else []))


# ---------------------------------------------------------------------------------------------- Tianshou
def test_tianshou_pettingzoo_env_random_rollout():
    _client("tianshou")
    from tianshou.env import DummyVectorEnv, PettingZooEnv

    env = PettingZooEnv(auv_formation_v0.env(**_kw()))
    assert env.agents == _agents({}) and env.action_space.shape == (ACT_DIM,)
    obs, _ = env.reset(seed=0)
    turns, steps = [], 0
    truncated = False
    while not truncated:
        turns.append(obs["agent_id"])
        assert obs["obs"].shape == (OBS_DIM,)
        obs, rew, terminated, truncated, _ = env.step(env.action_space.sample())
        assert len(rew) == N_AGENTS and np.isfinite(rew).all() and not terminated
        steps += 1
    assert steps == N_AGENTS * MAX_CYCLES and turns[:N_AGENTS] == env.agents  # agents take turns in order
    vec = DummyVectorEnv([lambda: PettingZooEnv(auv_formation_v0.env(**_kw())) for _ in range(2)])
    batch, _ = vec.reset()
    assert [b["agent_id"] for b in batch] == ["auv_0", "auv_0"]
    vec.close()
