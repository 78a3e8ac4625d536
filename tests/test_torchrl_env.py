"""The native batched TorchRL env (auv_formation_env.torchrl): specs, rollouts, partial resets, seeding against
the vector env, collectors, ParallelEnv, bad keywords, determinism and rendering."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="torch is not installed (pip install -e '.[clients]')")
pytest.importorskip("torchrl", reason="torchrl is not installed (pip install -e '.[clients]')")

from torchrl.envs.utils import check_env_specs  # noqa: E402

from auv_formation_env import auv_formation_v0  # noqa: E402
from auv_formation_env.torchrl import AUVFormationTorchRLEnv  # noqa: E402
from auv_formation_env.vector import AUVFormationVectorEnv  # noqa: E402

B, N, STEPS = 3, 3, 6
torch.set_num_threads(1)


def _env(**kw):
    return AUVFormationTorchRLEnv(num_envs=kw.pop("num_envs", B), **{"max_cycles": STEPS, **kw})


def _actions(seed: int, steps: int, b: int = B) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1.0, 1.0, (steps, b, N, 3)).astype(np.float32)


def _step(env, td, action: np.ndarray):
    td.set(("auv", "action"), torch.from_numpy(action))
    return env.step(td)["next"]


def test_check_env_specs_with_state_and_infos():
    env = _env(state=True, info_keys=("pos_error", "t", "collision"), seed=0)
    check_env_specs(env)
    assert env.observation_dim == env._venv.single_observation_space.shape[0]
    assert env.group_map == {"auv": ["auv_0", "auv_1", "auv_2"]}


def test_rollout_shapes_and_truncation():
    env = _env(state=True, info_keys=("pos_error",), seed=1)
    td = env.rollout(STEPS + 3, break_when_any_done=False)
    D = env.observation_dim
    assert td.batch_size == (B, STEPS + 3)
    assert td["auv", "observation"].shape == (B, STEPS + 3, N, D) and td["auv", "observation"].dtype == torch.float32
    nxt = td["next"]
    assert nxt["auv", "reward"].shape == (B, STEPS + 3, N, 1)
    assert nxt["done"].shape == (B, STEPS + 3, 1) and nxt["auv", "done"].shape == (B, STEPS + 3, N, 1)
    assert nxt["truncated"][:, STEPS - 1].all() and not nxt["truncated"][:, : STEPS - 1].any()
    assert nxt["state"].shape == (B, STEPS + 3, N * 21 + 3)
    assert nxt["auv", "info", "pos_error"].shape == (B, STEPS + 3, N)


def test_same_numbers_as_the_vector_env():
    env, venv = _env(seed=7), AUVFormationVectorEnv(num_envs=B, max_cycles=STEPS)
    td = env.reset()
    obs, _ = venv.reset(seed=7)
    np.testing.assert_array_equal(td["auv", "observation"].numpy(), obs)
    for a in _actions(0, STEPS - 1):
        nxt = _step(env, td, a)
        obs, rew, term, trunc, _ = venv.step(a)
        np.testing.assert_array_equal(nxt["auv", "observation"].numpy(), obs)
        np.testing.assert_array_equal(nxt["auv", "reward"][..., 0].numpy(), rew.astype(np.float32))
        td = nxt


def test_state_matches_the_pettingzoo_state():
    """Bit for bit, at the reset and after every step, with a Gauss-Markov current and payload changes: the
    TorchRL env builds the state part by part in float32 without the infos (``fleet_state``,
    ``FormationSim.true_current``), the PettingZoo env by concatenating in float64 from its infos."""
    kw = {"current": "gauss_markov", "payload_random_mass": 30.0}
    env = _env(num_envs=1, state=True, seed=5, **kw)
    pz = auv_formation_v0.parallel_env(max_cycles=STEPS, **kw)
    pz.reset(seed=5)
    td = env.reset()
    assert not env._infos
    assert np.array_equal(td["state"][0].numpy(), pz.state())
    for action in _actions(4, STEPS - 1, b=1):
        td = _step(env, td, action)
        pz.step({a: action[0, i] for i, a in enumerate(pz.possible_agents)})
        assert np.array_equal(td["state"][0].numpy(), pz.state())
    assert np.abs(td["state"][0].numpy()[-3:-1]).min() > 0  # the current moved the compared entries


def test_partial_reset_keeps_the_other_copies():
    env = _env(seed=2)
    td = env.reset()
    for a in _actions(1, 2):
        td = _step(env, td, a)
    before = td["auv", "observation"].clone()
    x_before = env._venv.sim.out["eta"].copy()
    mask = torch.tensor([[False], [True], [False]])
    after = env.reset(td.set("_reset", mask))
    obs = after["auv", "observation"]
    torch.testing.assert_close(obs[[0, 2]], before[[0, 2]])
    np.testing.assert_array_equal(env._venv.sim.out["eta"][[0, 2]], x_before[[0, 2]])
    assert not torch.equal(obs[1], before[1])
    assert env._venv.sim.step_count.tolist() == [2, 0, 2]
    assert not after["done"].any()


def test_no_hidden_auto_reset_and_collector_resets():
    env = _env(seed=3)
    td = env.reset()
    for a in _actions(2, STEPS):
        td = _step(env, td, a)
    assert td["done"].all() and env._venv.sim.step_count.tolist() == [STEPS] * B  # finished, not reset
    from torchrl.collectors import SyncDataCollector

    collector = SyncDataCollector(_env(seed=4), policy=None, frames_per_batch=B * (STEPS + 2), total_frames=-1)
    batch = next(iter(collector))
    collector.shutdown()
    assert batch.batch_size == (B, STEPS + 2)
    assert batch["next", "done"].sum() == B  # one truncation per copy, then a fresh episode
    assert not batch["next", "done"][:, STEPS:].any()


def test_parallel_env_two_workers():
    from torchrl.envs import ParallelEnv

    penv = ParallelEnv(2, _make_small_env)
    try:
        td = penv.rollout(4)
        assert td["auv", "observation"].shape[:3] == (2, 2, 4)
    finally:
        penv.close()


def _make_small_env():
    return AUVFormationTorchRLEnv(num_envs=2, max_cycles=STEPS, seed=0)


def test_determinism_same_seed_bit_identical():
    def run():
        env = _env(seed=11, info_keys=("pos_error",))
        torch.manual_seed(0)
        return env.rollout(STEPS, break_when_any_done=False)

    a, b = run(), run()
    assert (a == b).all()
    env = _env(seed=12)
    assert not torch.equal(env.reset()["auv", "observation"], _env(seed=11).reset()["auv", "observation"])


@pytest.mark.parametrize(
    ("kw", "exc", "needle"),
    [
        ({"info_keys": ("pos_eror",)}, ValueError, "did you mean 'pos_error'"),
        ({"info_keys": ("truth_current",)}, ValueError, "privileged_info=True"),
        ({"info_keys": "pos_error"}, TypeError, "info_keys must be a tuple"),
        ({"state": 1}, TypeError, "state must be True or False"),
        ({"n_agent": 3}, (TypeError, ValueError), "n_agents"),
        ({"num_envs": 0}, ValueError, "num_envs"),
        ({"seed": -1}, ValueError, "seed"),
    ],
)
def test_bad_keywords_raise_clear_errors(kw, exc, needle):
    with pytest.raises(exc, match=needle.replace("(", r"\(").replace("'", ".")):
        _env(**kw)


def test_bad_action_shape_and_nan_change_nothing():
    env = _env(seed=0)
    td = env.reset()
    x = env._venv.sim.out["eta"].copy()
    td.set(("auv", "action"), torch.full((B, N, 3), float("nan")))
    with pytest.raises(ValueError, match="non-finite|finite"):
        env.step(td)
    np.testing.assert_array_equal(env._venv.sim.out["eta"], x)


def test_render_rgb_array_copy_zero():
    env = _env(num_envs=2, render_mode="rgb_array", render_size=128, seed=0)
    env.rollout(2)
    frame = env.render(mode="rgb_array")
    assert frame.dtype == np.uint8 and frame.shape[2] == 3 and frame.shape[0] >= 100
    with pytest.raises(RuntimeError, match="render_mode='rgb_array'"):
        _env().render()
    env.close()


@pytest.mark.parametrize("kw", [{}, {"state": True, "current": "gauss_markov"}], ids=["plain", "state"])
def test_without_infos_the_core_skips_them_and_the_numbers_stay(kw):
    """Without info_keys, rendering or a task the env steps the core without its infos
    (``FormationSim.step(..., infos=False)``); observations, rewards, flags and the state (whose true current
    comes from the simulator's state, ``FormationSim.true_current``, not from the info rows) are the bits of an
    env that asks for infos."""
    lean, full = _env(seed=3, **kw), _env(seed=3, info_keys=("pos_error",), **kw)
    assert not lean._infos and full._infos
    lean_td, full_td = lean.reset(), full.reset()
    infos_after_reset = lean._venv.sim.outputs.info.copy()
    keys = [("auv", "observation"), ("auv", "reward"), "done", "terminated", "truncated"] + ["state"] * bool(kw)
    for action in _actions(1, STEPS):
        lean_td, full_td = _step(lean, lean_td, action), _step(full, full_td, action)
        for key in keys:
            assert torch.equal(lean_td[key], full_td[key]), key
        sim = full._venv.sim  # the state's current is the info rows' truth_current, bit for bit
        assert np.array_equal(sim.true_current(), sim.out["truth_current"])
    assert np.array_equal(lean._venv.sim.outputs.info, infos_after_reset)  # never written by a step
    assert not kw or np.abs(full._venv.sim.true_current()).min() > 0  # a current that moves was compared
