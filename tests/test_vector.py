"""Batched env: copy b equals a single env seeded s + b, including across same-step auto-resets."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from auv_formation_env import auv_formation_v0
from auv_formation_env.core.task import REWARD_TERMS
from auv_formation_env.vector import AUVFormationVectorEnv

B = 3
SEED = 40
STOCHASTIC = {
    "packet_loss": 0.3,
    "packet_loss_model": "distance",
    "current": "gauss_markov",
    "payload_random_mass": 30.0,
    "privileged_info": True,
    "dt": 1.0,
}
# episodes end at different steps in different copies: tight divergence bound, random actions
ENDS_AT_RANDOM = {**STOCHASTIC, "max_cycles": 20, "divergence_bound": 12.0, "init_pos_noise": 8.0}
N_STEPS = 40


def _singles(kw, seed=SEED, b=B):
    envs = [auv_formation_v0.parallel_env(**kw) for _ in range(b)]
    first = [env.reset(seed=seed + i) for i, env in enumerate(envs)]
    return envs, first


def _stack_obs(env, obs):
    return np.stack([obs[a] for a in env.possible_agents])


def _info_array(env, infos, key):
    return np.stack([infos[a][key] for a in env.possible_agents])


@pytest.mark.parametrize("kw", [STOCHASTIC | {"max_cycles": 15}, ENDS_AT_RANDOM,
                                {"n_agents": 1, "max_cycles": 7, "privileged_info": True},
                                STOCHASTIC | {"action_mode": "thrust_yaw", "max_cycles": 9}],
                         ids=["truncation", "random_ends", "n1", "thrust_yaw"])
def test_copies_equal_single_envs_across_auto_resets(kw):
    venv = AUVFormationVectorEnv(num_envs=B, **kw)
    vobs, vinfos = venv.reset(seed=SEED)
    envs, first = _singles(kw)
    for b, env in enumerate(envs):
        assert np.array_equal(vobs[b], _stack_obs(env, first[b][0]))
    rng = np.random.default_rng(0)
    n, a_dim = venv.n_agents, venv.config.action_dim
    resets = np.zeros(B, int)
    for step in range(N_STEPS):
        actions = rng.uniform(-1.0, 1.0, (B, n, a_dim))
        vobs, vrew, vterm, vtrunc, vinfos = venv.step(actions)
        for b, env in enumerate(envs):
            obs, rew, term, trunc, infos = env.step({a: actions[b, i] for i, a in enumerate(env.possible_agents)})
            done = bool(vinfos["_final"][b])
            assert done == (all(term.values()) or all(trunc.values())), f"step {step} copy {b}"
            assert np.allclose(vrew[b], [rew[a] for a in env.possible_agents], rtol=0, atol=1e-12)
            assert np.array_equal(vterm[b], [term[a] for a in env.possible_agents])
            assert np.array_equal(vtrunc[b], [trunc[a] for a in env.possible_agents])
            last_obs = _stack_obs(env, obs)
            if done:
                assert np.array_equal(vinfos["final_obs"][b], last_obs)
                for key in ("eta", "nu", "theta", "n_heard"):
                    assert np.allclose(vinfos["final_info"][key][b], _info_array(env, infos, key), rtol=0, atol=1e-12)
                obs, infos = env.reset()  # the k-th auto-reset is the single env's k-th plain reset()
                resets[b] += 1
                last_obs = _stack_obs(env, obs)
            assert np.allclose(vobs[b], last_obs, rtol=0, atol=1e-12), f"step {step} copy {b}"
            for key in ("eta", "nu", "theta", "theta_dot", "n_heard", "tau"):
                assert np.allclose(vinfos[key][b], _info_array(env, infos, key), rtol=0, atol=1e-12), key
            if not done:  # after an auto-reset see test_truth_after_auto_reset_is_the_new_episodes
                _assert_truth_equal(vinfos, b, env, infos)
    assert np.all(resets >= 2)  # every copy crossed at least two auto-resets


def _assert_truth_equal(vinfos, b, env, infos):
    assert np.allclose(vinfos["truth_current"][b], infos["auv_0"]["truth_current"], rtol=0, atol=1e-12)
    payload = [infos[a]["truth_payload_mass"] for a in env.possible_agents]
    assert np.array_equal(vinfos["truth_payload_mass"][b], payload)
    assert np.allclose(vinfos["truth_theta_leader"][b], infos["auv_0"]["truth_theta_leader"], rtol=0, atol=1e-12)


def test_truth_after_auto_reset_is_the_new_episodes():
    kw = {**STOCHASTIC, "max_cycles": 2}
    venv = AUVFormationVectorEnv(num_envs=2, **kw)
    venv.reset(seed=SEED)
    envs, _ = _singles(kw, b=2)
    for _ in range(2):
        _, _, _, _, vinfos = venv.step(np.zeros((2, 3, 3)))
        finals = [env.step({a: np.zeros(3) for a in env.agents})[4] for env in envs]
    assert vinfos["_final"].all()
    for b, env in enumerate(envs):
        assert all(not isinstance(v, dict) for v in vinfos["final_info"].values()), "infos must be flat"
        _assert_truth_equal(vinfos["final_info"], b, env, finals[b])
        _, infos = env.reset()
        _assert_truth_equal(vinfos, b, env, infos)


def test_random_ends_really_are_staggered():
    """Guard for the fixture above: with ENDS_AT_RANDOM the copies do not all end on the same steps."""
    venv = AUVFormationVectorEnv(num_envs=B, **ENDS_AT_RANDOM)
    venv.reset(seed=SEED)
    rng = np.random.default_rng(0)
    finals = []
    for _ in range(N_STEPS):
        _, _, term, _, infos = venv.step(rng.uniform(-1, 1, (B, venv.n_agents, 3)))
        finals.append(infos["_final"].copy())
    finals = np.array(finals)
    assert finals.any(axis=0).all()
    assert any(row.any() and not row.all() for row in finals)  # some step ends only some copies


def test_final_flags_only_on_finished_copies():
    venv = AUVFormationVectorEnv(num_envs=2, max_cycles=3)
    venv.reset(seed=0)
    for k in range(3):
        obs, _, _, trunc, infos = venv.step(np.zeros((2, 3, 3)))
        assert infos["_final"].dtype == bool and infos["_final"].shape == (2,)
        assert infos["_final"].tolist() == [k == 2] * 2
        assert ("final_obs" in infos) == (k == 2)
    assert trunc.all()
    assert np.all(infos["t"] == 0.0)  # the reported infos are the new episodes'
    assert np.all(infos["final_info"]["t"] == 3 * 0.5)
    assert not np.array_equal(obs, infos["final_obs"])


def test_list_of_seeds_and_unseeded_reset():
    venv = AUVFormationVectorEnv(num_envs=2, **STOCHASTIC)
    obs, _ = venv.reset(seed=[7, 3])
    single = auv_formation_v0.parallel_env(**STOCHASTIC)
    for b, s in enumerate((7, 3)):
        o, _ = single.reset(seed=s)
        assert np.array_equal(obs[b], _stack_obs(single, o))
    obs2, _ = venv.reset()
    single.reset(seed=3)
    o, _ = single.reset()
    assert np.array_equal(obs2[1], _stack_obs(single, o))


@pytest.mark.parametrize(("n_agents", "mode", "obs_dim", "act_dim"), [(3, "force", 42, 3), (1, "force", 42, 3),
                                                                     (5, "thrust_yaw", 42, 2)])
def test_shapes_and_dtypes(n_agents, mode, obs_dim, act_dim):
    b = 4
    venv = AUVFormationVectorEnv(num_envs=b, n_agents=n_agents, action_mode=mode, max_cycles=2, privileged_info=True)
    assert venv.num_envs == b and venv.n_agents == n_agents
    assert venv.single_observation_space.shape == (obs_dim,) and venv.single_observation_space.dtype == np.float32
    assert venv.single_action_space.shape == (act_dim,) and venv.single_action_space.dtype == np.float32
    obs, infos = venv.reset(seed=0)
    assert obs.shape == (b, n_agents, obs_dim) and obs.dtype == np.float32
    for _ in range(2):
        obs, rew, term, trunc, infos = venv.step(np.zeros((b, n_agents, act_dim)))
        assert obs.shape == (b, n_agents, obs_dim) and obs.dtype == np.float32
        assert rew.shape == (b, n_agents) and rew.dtype == np.float64
        assert term.shape == trunc.shape == (b, n_agents) and term.dtype == trunc.dtype == np.bool_
        assert infos["eta"].shape == infos["nu"].shape == infos["tau"].shape == (b, n_agents, 3)
        assert infos["theta"].shape == infos["n_heard"].shape == (b, n_agents)
        assert infos["truth_current"].shape == (b, 2) and infos["truth_payload_mass"].shape == (b, n_agents)
        assert all(infos[f"reward_{k}"].shape == (b, n_agents) for k in REWARD_TERMS)
        assert np.all(np.abs(obs) <= 10.0)
    assert infos["final_obs"].shape == (b, n_agents, obs_dim) and infos["final_obs"].dtype == np.float32


@pytest.mark.parametrize(
    ("actions", "fragment"),
    [(np.zeros((2, 3, 3)), "(3, 3, 3)"), (np.zeros((3, 3)), "(3, 3, 3)"), (np.zeros((3, 3, 2)), "(3, 3, 3)"),
     (np.where(np.eye(3, dtype=bool)[None, :, :1], np.nan, 0.0) * np.ones((3, 3, 3)), "copy 0 auv_0")],
    ids=["batch", "ndim", "action_dim", "nan"],
)
def test_bad_actions_rejected_and_state_unchanged(actions, fragment):
    venv, twin = AUVFormationVectorEnv(num_envs=3), AUVFormationVectorEnv(num_envs=3)
    venv.reset(seed=1)
    twin.reset(seed=1)
    with pytest.raises(ValueError) as info:
        venv.step(actions)
    assert fragment in str(info.value)
    good = np.random.default_rng(0).uniform(-1, 1, (3, 3, 3))
    a, b = venv.step(good), twin.step(good)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


@pytest.mark.parametrize("kw", [{"num_envs": 0}, {"num_envs": -2}, {"num_envs": 1.5}, {"render_mode": "rgb_array"},
                                {"n_agent": 3}])
def test_bad_construction(kw):
    with pytest.raises((ValueError, TypeError)):
        AUVFormationVectorEnv(**kw)


@pytest.mark.parametrize("seed", [-1, [1, 2], [1, -2, 3]])
def test_bad_seed(seed):
    venv = AUVFormationVectorEnv(num_envs=3)
    with pytest.raises(ValueError, match="seed"):
        venv.reset(seed=seed)


@pytest.mark.parametrize("chunk", [16, 64])
@pytest.mark.parametrize(("kw", "n_steps"), [(STOCHASTIC | {"max_cycles": 1000}, 12), (ENDS_AT_RANDOM, 30)],
                         ids=["steps", "auto_resets"])
def test_chunked_step_gives_every_copy_its_single_env_bits(kw, n_steps, chunk, monkeypatch):
    """The batched step integrates the plant and the consensus of a chunk of copies in one loop (core.sim), and
    the copies of a chunk share its scratch; a copy must get exactly the numbers it gets alone, wherever it sits
    in its chunk, also in a short last chunk, on the thread pool (B >= PARALLEL_MIN_BATCH), at either end of
    the chunk sizes (core.chunks) and when only some copies of a chunk are reset."""
    from auv_formation_env.core import sim as core_sim

    monkeypatch.setattr(core_sim, "chunk_size", lambda n_batch, threads: chunk)
    b = max(core_sim.PARALLEL_MIN_BATCH, 2 * chunk) + chunk // 2 + 1
    venv = AUVFormationVectorEnv(num_envs=b, **kw)
    assert 1 << venv.sim.params.chunk_shift == chunk and venv.sim.work.plant.shape[0] == -(-b // chunk)
    vobs, _ = venv.reset(seed=SEED)
    envs, first = _singles(kw, b=b)
    rng = np.random.default_rng(5)
    partial = 0
    for _ in range(n_steps):
        actions = rng.uniform(-1.0, 1.0, (b, venv.n_agents, venv.config.action_dim))
        vobs, vrew, _, _, vinfos = venv.step(actions)
        partial += int(0 < vinfos["_final"].sum() < b)
        for c, env in enumerate(envs):
            obs, rew, _, _, infos = env.step({a: actions[c, i] for i, a in enumerate(env.possible_agents)})
            assert np.array_equal(vrew[c], [rew[a] for a in env.possible_agents]), c
            if vinfos["_final"][c]:
                assert np.array_equal(vinfos["final_obs"][c], _stack_obs(env, obs)), c
                obs, infos = env.reset()
            assert np.array_equal(vobs[c], _stack_obs(env, obs)), c
            for key in ("eta", "nu", "theta", "theta_dot", "theta_ddot", "tau"):
                assert np.array_equal(vinfos[key][c], _info_array(env, infos, key)), (c, key)
    assert partial > 0 or kw is not ENDS_AT_RANDOM  # some steps reset only some copies


def _deep_copy(infos: dict) -> dict:
    return {k: _deep_copy(v) if isinstance(v, dict) else np.array(v, copy=True) for k, v in infos.items()}


def _assert_same(held: dict, kept: dict) -> None:
    for k, v in kept.items():
        if isinstance(v, dict):
            _assert_same(held[k], v)
        else:
            np.testing.assert_array_equal(held[k], v, err_msg=k)


def test_handed_out_obs_and_infos_are_never_written_again():
    """copy=True hands out the arrays the step wrote (renewed before it) instead of copies: later steps,
    same-step auto-resets and reset() must leave every array handed out before untouched."""
    venv = AUVFormationVectorEnv(num_envs=8, **ENDS_AT_RANDOM)
    obs, first = venv.reset(seed=SEED)
    held = [{"obs": obs, "infos": first}]
    rng = np.random.default_rng(7)
    ended = 0
    for _ in range(30):
        obs, rew, term, trunc, infos = venv.step(rng.uniform(-1.0, 1.0, venv.action_shape))
        ended += int(infos["_final"].sum())
        held.append({"obs": obs, "rew": rew, "term": term, "trunc": trunc, "infos": infos})
    assert ended > 0  # auto-resets happened
    kept = [_deep_copy(h) for h in held]
    for _ in range(25):
        venv.step(rng.uniform(-1.0, 1.0, venv.action_shape))
    obs, *_, last = venv.step(rng.uniform(-1.0, 1.0, venv.action_shape))
    held.append({"obs": obs, "infos": last})
    kept.append(_deep_copy(held[-1]))
    venv.reset(seed=SEED + 1)
    venv.step(rng.uniform(-1.0, 1.0, venv.action_shape))
    for h, k in zip(held, kept, strict=True):
        _assert_same(h, k)


def _scribble(obs: np.ndarray, infos: dict) -> None:
    """What a program may do to arrays handed out to it: write into them (then drop them)."""
    obs[...] = np.nan
    infos["messages"][...] = -7.0
    infos["eta"][...] = np.nan


@pytest.mark.parametrize(("graph", "n", "b"), [("complete", 5, 4), ("ring", 10, 4), ("ring", 10, 64)],
                         ids=["complete", "ring", "ring-pooled"])
def test_arrays_nothing_holds_are_reused_with_the_bits_of_copies(graph, n, b):
    """copy=True writes a step's outputs into the arrays of two steps ago where nothing outside the simulator
    holds them any more (0.6.6, ``FormationSim._spare_or_new``): the episode is copy=False's bit for bit across
    auto-resets, even when the program wrote garbage into the arrays before dropping them (the unheard pairs of
    the message tables are laid out again: most of the ring's at N = 10, by ``core.sim.fill_kernel`` on the pool
    from 64 copies, the diagonal of the complete graph's)."""
    kw = {**ENDS_AT_RANDOM, "n_agents": n, "comm_graph": graph}
    fresh, views = AUVFormationVectorEnv(num_envs=b, **kw), AUVFormationVectorEnv(num_envs=b, copy=False, **kw)
    fresh.reset(seed=SEED)
    views.reset(seed=SEED)
    rng = np.random.default_rng(3)
    ended = 0
    for _ in range(40):
        a = rng.uniform(-1.0, 1.0, fresh.action_shape)
        obs, rew, _, _, infos = fresh.step(a)
        want_obs, want_rew, _, _, want = views.step(a)
        ended += int(infos["_final"].sum())
        np.testing.assert_array_equal(obs, want_obs)
        np.testing.assert_array_equal(rew, want_rew)
        for key in ("messages", "eta", "nu", "theta", "pos_error", "n_heard", "t"):
            np.testing.assert_array_equal(infos[key], want[key], err_msg=key)
        _scribble(obs, infos)
        del obs, infos
    assert ended > 0


def test_a_retired_array_is_reused_only_when_nothing_holds_it():
    """The renewal's spare (``FormationSim._spare_or_new``): the array retired by the renewal before comes back
    when nothing holds it, and a name, a view, a buffer, DLPack, a torch tensor or a weak reference keeps it out of
    use. Object identity proves it: the retired array lives on in the simulator, so a new one cannot have its id."""
    import weakref

    venv = AUVFormationVectorEnv(num_envs=2)
    venv.reset(seed=SEED)
    sim = venv.sim
    sim.renew_outputs()
    first = id(sim.outputs.obs), id(sim.outputs.messages), id(sim.outputs.info)
    sim.renew_outputs()
    sim.renew_outputs()
    assert (id(sim.outputs.obs), id(sim.outputs.messages), id(sim.outputs.info)) == first
    holders = [lambda a: a, lambda a: a[0], memoryview, np.frombuffer, np.from_dlpack, weakref.ref]
    try:
        import torch
    except ImportError:  # the TorchRL extra is not installed
        torch = None
    if torch is not None:
        holders.append(torch.from_numpy)
    for hold in holders:
        held = hold(sim.outputs.obs)
        kept = id(sim.outputs.obs)
        sim.renew_outputs()
        sim.renew_outputs()
        assert id(sim.outputs.obs) != kept, hold
        del held


_FAULTS_SCRIPT = """
import resource
import numpy as np
from auv_formation_env.vector import AUVFormationVectorEnv
v = AUVFormationVectorEnv(num_envs=4096, max_cycles=10**9, terminate_on_collision=False, divergence_bound=1e9)
v.reset(seed=0)
a = np.zeros(v.action_shape)
for _ in range(3):
    v.step(a)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(10):
    v.step(a)
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc allocator settings (core.sim.keep_heap_pages)")
def test_a_batched_step_does_not_fault_its_fresh_output_arrays_in_again():
    """copy=True hands out new arrays every step (4.7 MB of packed infos at B = 4096): they must come from
    memory the process keeps, not from fresh pages (930 page faults per step before 0.2.2). A fresh process,
    so that no earlier allocation has moved glibc's thresholds."""
    done = subprocess.run([sys.executable, "-c", _FAULTS_SCRIPT], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    faults = int(done.stdout.split()[-1])
    assert faults < 200, f"{faults} minor page faults in 10 steps"


@pytest.mark.parametrize("copy", [True, False])
def test_final_info_holds_the_finished_episodes_values(copy):
    """final_info and final_obs are the last step's values in both copy modes (with copy=False the arrays
    behind them are rewritten by the same-step reset: until 0.2.3 its packed fields showed the new episode's)."""
    kw = {**ENDS_AT_RANDOM}
    venv = AUVFormationVectorEnv(num_envs=B, copy=copy, **kw)
    venv.reset(seed=SEED)
    envs, _ = _singles(kw)
    rng = np.random.default_rng(1)
    checked = 0
    for _ in range(N_STEPS):
        actions = rng.uniform(-1.0, 1.0, (B, venv.n_agents, 3))
        _, _, _, _, vinfos = venv.step(actions)
        for b, env in enumerate(envs):
            obs, _, term, trunc, infos = env.step({a: actions[b, i] for i, a in enumerate(env.possible_agents)})
            if vinfos["_final"][b]:
                assert np.array_equal(vinfos["final_obs"][b], _stack_obs(env, obs))
                for key in ("pos_error", "eta", "theta", "n_heard", "collision"):
                    assert np.array_equal(vinfos["final_info"][key][b], _info_array(env, infos, key)), (key, b)
                assert vinfos["final_info"]["t"][b] == infos["auv_0"]["t"]
                assert vinfos["final_info"]["terminated"][b] == all(term.values())
                assert vinfos["final_info"]["truncated"][b] == all(trunc.values())
                checked += 1
                env.reset()
    assert checked >= 2 * B


_NOT_INFOS = ("obs", "reward", "costs", "terms", "terminated", "truncated", "nonfinite", "diverged", "ref",
              "pos_error", "heading_error", "formation_error", "min_distance", "collision")


@pytest.mark.parametrize("b", [1, 70], ids=["single", "pooled"])
def test_a_step_without_infos_changes_no_other_bit_and_writes_no_infos(b):
    """``FormationSim.step(..., infos=False)`` (what the native TorchRL env runs without info_keys): the state
    and every output but the packed infos and message tables are the same bits as a full step's, over steps
    with packet loss, a random current and payloads and a reset of some copies between them; the info rows and
    message tables are not written (they hold what the last reset left), and ``renew_outputs`` renews only the
    observations."""
    from auv_formation_env.config import make_config
    from auv_formation_env.core.sim import FormationSim

    cfg = make_config(**STOCHASTIC, max_cycles=10**6, divergence_bound=1e9, terminate_on_collision=False)
    full, lean = FormationSim(cfg, b), FormationSim(cfg, b)
    seeds = np.arange(b, dtype=np.uint64) + SEED
    for sim in (full, lean):
        sim.reset(seeds=seeds)
    rng = np.random.default_rng(3)
    mask = np.arange(b) % 2 == 0
    for k in range(24):
        if k == 12:
            for sim in (full, lean):
                sim.reset(mask=mask, seeds=seeds + 100)
        left = (lean.outputs.info.copy(), lean.outputs.messages.copy())
        info_array = lean.outputs.info
        action = rng.uniform(-1.0, 1.0, (b, cfg.n_agents, cfg.action_dim))
        full.step(action, renew_outputs=k % 2 == 1)
        lean.step(action, renew_outputs=k % 2 == 1, infos=False)
        for name in _NOT_INFOS:
            assert np.array_equal(getattr(full.outputs, name), getattr(lean.outputs, name)), (k, name)
        for name in ("x", "theta", "theta_dot", "table", "age", "valid", "tau", "n_heard", "t"):
            assert np.array_equal(getattr(full.state, name), getattr(lean.state, name)), (k, name)
        assert np.array_equal(lean.outputs.info, left[0]) and np.array_equal(lean.outputs.messages, left[1]), k
        assert lean.outputs.info is info_array  # not renewed either
        assert not np.array_equal(full.outputs.info, left[0])  # a full step does write them
