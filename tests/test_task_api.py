"""The user task API (issue 23): ``auv_formation_env.Task`` in the parallel, AEC and vector envs, its checks and
rollback, and the two worked tasks (escort with a keep-out zone, rendezvous under lossy acoustics)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from auv_formation_env import Task, TaskError, TaskView, auv_formation_v0
from auv_formation_env.core.sim import FormationSim
from auv_formation_env.core.sim import Task as CoreTask
from auv_formation_env.task import bind_task
from auv_formation_env.tasks import EscortTask, RendezvousTask
from auv_formation_env.vector import AUVFormationVectorEnv

_KW = {"max_cycles": 30}


class HalfEverywhere(Task):
    """The issue's acceptance task: reward 0.5 everywhere, nothing else changed."""

    def reward(self, s: TaskView) -> np.ndarray:
        return np.full((s.batch_size, s.n_agents), 0.5)


class Seven(Task):
    """A 7-wide observation: own position error (body frame is not needed here), velocity, time."""

    obs_dim = 7

    def observation(self, s: TaskView) -> np.ndarray:
        t = np.broadcast_to(s.t[:, None, None] / 100.0, s.eta.shape[:2] + (1,))
        return np.concatenate([s.obs[..., :2], s.nu / 2.0, s.obs[..., 2:3], t], axis=-1)


def _zeros(env) -> dict[str, np.ndarray]:
    return {a: np.zeros(env.action_space(a).shape) for a in env.agents}


def _aec_rewards(env, cycles: int) -> list[float]:
    """Every agent's reward after each full cycle of the AEC env (``parallel_to_aec`` hands them out then)."""
    env.reset(seed=3)
    seen = []
    for _ in range(cycles):
        for _ in range(env.num_agents):
            env.step(np.zeros(env.action_space(env.agent_selection).shape))
        seen += list(env.rewards.values())
    return seen


# ---------------------------------------------------------------------------------------------- acceptance
def test_a_reward_only_task_runs_in_all_three_envs_and_every_reward_is_half():
    env = auv_formation_v0.parallel_env(task=HalfEverywhere(), **_KW)
    env.reset(seed=0)
    for _ in range(5):
        _, rewards, _, _, _ = env.step(_zeros(env))
        assert set(rewards.values()) == {0.5}
    assert set(_aec_rewards(auv_formation_v0.env(task=HalfEverywhere(), **_KW), 4)) == {0.5}
    assert set(_aec_rewards(auv_formation_v0.raw_env(task=HalfEverywhere(), **_KW), 2)) == {0.5}
    venv = AUVFormationVectorEnv(num_envs=3, task=HalfEverywhere(), **_KW)
    venv.reset(seed=0)
    for _ in range(5):
        _, rew, _, _, _ = venv.step(np.zeros(venv.action_shape))
        assert rew.shape == (3, 3) and np.all(rew == 0.5)


def test_a_reward_only_task_keeps_the_default_observations_and_physics():
    plain, task = auv_formation_v0.parallel_env(**_KW), auv_formation_v0.parallel_env(task=HalfEverywhere(), **_KW)
    a, b = plain.reset(seed=5)[0], task.reset(seed=5)[0]
    for _ in range(4):
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])
        a, ra = plain.step(_zeros(plain))[:2]
        b, rb = task.step(_zeros(task))[:2]
        assert ra != rb
    assert task._sim.task_obs is None  # no observation override: the compiled observation, no copy


def test_an_obs_dim_7_task_gets_7_wide_spaces_and_observations_everywhere():
    env = auv_formation_v0.parallel_env(task=Seven(), **_KW)
    obs, _ = env.reset(seed=0)
    assert all(env.observation_space(a).shape == (7,) for a in env.possible_agents)
    assert all(o.shape == (7,) and o.dtype == np.float32 for o in obs.values())
    obs = env.step(_zeros(env))[0]
    assert all(env.observation_space(a).contains(o) for a, o in obs.items())
    assert env.state().shape == env.state_space.shape  # the centralised state keeps the default layout
    aec = auv_formation_v0.env(task=Seven(), **_KW)
    aec.reset(seed=0)
    assert aec.observation_space("auv_1").shape == (7,) and aec.observe("auv_1").shape == (7,)
    venv = AUVFormationVectorEnv(num_envs=2, task=Seven(), **_KW)
    vobs, _ = venv.reset(seed=0)
    assert venv.single_observation_space.shape == (7,) and vobs.shape == (2, 3, 7)
    np.testing.assert_array_equal(vobs[0], np.stack(list(auv_formation_v0.parallel_env(
        task=Seven(), **_KW).reset(seed=0)[0].values())))


def test_pettingzoo_parallel_api_test_passes_with_user_tasks():
    parallel_api_test(auv_formation_v0.parallel_env(task=Seven(), **_KW), num_cycles=40)
    parallel_api_test(auv_formation_v0.parallel_env(task=EscortTask(), max_cycles=40), num_cycles=40)


@pytest.mark.parametrize("make", [EscortTask, RendezvousTask])
def test_a_user_task_is_deterministic(make):
    def run() -> list[np.ndarray]:
        venv = AUVFormationVectorEnv(num_envs=2, task=make(), max_cycles=12, packet_loss=0.3)
        out = [venv.reset(seed=11)[0].copy()]
        rng = np.random.default_rng(0)
        for _ in range(25):  # past max_cycles: auto-resets included
            obs, rew, term, trunc, infos = venv.step(rng.uniform(-1, 1, venv.action_shape))
            out += [obs.copy(), rew.copy(), term.copy(), trunc.copy(), *(np.array(v) for k, v in sorted(infos.items())
                                                                        if k not in ("final_info",))]
        return out

    a, b = run(), run()
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


# ---------------------------------------------------------------------------------------------- rejection
class Faulty(Task):
    """Well-behaved until ``fail_at`` steps, then ``what`` goes wrong in ``method``."""

    obs_dim = 7

    def __init__(self, method: str, what: str, fail_at: int = 3) -> None:
        self.method, self.what, self.fail_at = method, what, fail_at

    def _maybe(self, s: TaskView, method: str, good: np.ndarray) -> np.ndarray:
        if method != self.method or s.step[0] < self.fail_at:
            return good
        bad = {"shape": good[..., :1], "nan": np.where(good == good, np.nan, good), "raise": None,
               "dtype": good.astype(np.float64), "type": "no"}[self.what]
        if bad is None:
            raise ZeroDivisionError("boom")
        return bad

    def observation(self, s: TaskView) -> np.ndarray:
        return self._maybe(s, "observation", np.concatenate([s.obs[..., :5], s.nu[..., :2]], axis=-1))

    def reward(self, s: TaskView) -> np.ndarray:
        return self._maybe(s, "reward", s.reward * 2.0)

    def done(self, s: TaskView) -> np.ndarray:
        return self._maybe(s, "done", s.pos_error.max(axis=1) > 400.0)


@pytest.mark.parametrize("method, what, expected", [
    ("reward", "shape", r"Faulty\.reward\(s\) must return a finite array of shape \(2, 3\).*got shape \(2, 1\)"),
    ("reward", "nan", r"Faulty\.reward\(s\) must return a finite array.*non-finite value nan"),
    ("reward", "raise", r"Faulty\.reward\(s\) raised ZeroDivisionError: boom"),
    ("reward", "type", r"Faulty\.reward\(s\) must return .* dtype <U2"),
    ("observation", "shape", r"Faulty\.observation\(s\) must return .*\(2, 3, 7\).*got shape \(2, 3, 1\)"),
    ("observation", "nan", r"Faulty\.observation\(s\) must return .*non-finite"),
    ("done", "dtype", r"Faulty\.done\(s\) must return a bool array of shape \(2,\).*got dtype float64"),
])
def test_a_failing_or_invalid_task_is_named_and_leaves_the_env_unchanged(method, what, expected):
    venv = AUVFormationVectorEnv(num_envs=2, task=Faulty(method, what), max_cycles=50)
    twin = AUVFormationVectorEnv(num_envs=2, task=Faulty(method, what, fail_at=10**9), max_cycles=50)
    act = np.full(venv.action_shape, 0.3)
    venv.reset(seed=1)
    twin.reset(seed=1)
    for _ in range(2):
        venv.step(act)
        twin.step(act)
    state, outputs = venv.sim.state.snapshot(), venv.sim.outputs.snapshot()
    obs = venv.sim.out["obs"].copy()
    with pytest.raises(TaskError, match=expected):
        venv.step(act)
    for mine, saved in zip((*venv.sim.state, *venv.sim.outputs), (*state, *outputs), strict=True):
        np.testing.assert_array_equal(mine, saved)
    np.testing.assert_array_equal(venv.sim.out["obs"], obs)
    venv.sim.task.user.what = "fine"  # the same env steps on exactly as one that never failed
    venv.sim.task.user.method = "none"
    a, b = venv.step(act), twin.step(act)
    for x, y in zip(a[:4], b[:4], strict=True):
        np.testing.assert_array_equal(x, y)


def test_a_task_cannot_write_the_view():
    class Writer(Task):
        def reward(self, s: TaskView) -> np.ndarray:
            s.eta[...] = 0.0
            return s.reward

    env = auv_formation_v0.parallel_env(task=Writer(), **_KW)
    env.reset(seed=0)
    eta = env._sim.out["eta"].copy()
    with pytest.raises(TaskError, match=r"Writer\.reward\(s\) raised ValueError: .*read-only"):
        env.step(_zeros(env))
    np.testing.assert_array_equal(env._sim.out["eta"], eta)


def test_a_failing_reset_restores_the_simulator():
    class BadReset(Task):
        def reset(self, s: TaskView, mask: np.ndarray) -> None:
            raise RuntimeError("no")

        def reward(self, s: TaskView) -> np.ndarray:
            return s.reward

    sim = FormationSim(auv_formation_v0.parallel_env(**_KW).config, 2, task=bind_task(BadReset(), _cfg()))
    x, seeds, episode = sim.state.x.copy(), sim.seeds.copy(), sim.episode.copy()
    with pytest.raises(TaskError, match=r"BadReset\.reset\(s, mask\) raised RuntimeError: no"):
        sim.reset(seeds=np.array([1, 2], dtype=np.uint64))
    np.testing.assert_array_equal(sim.state.x, x)
    np.testing.assert_array_equal(sim.seeds, seeds)
    np.testing.assert_array_equal(sim.episode, episode)


def _cfg():
    return auv_formation_v0.parallel_env(**_KW).config


@pytest.mark.parametrize("task, expected", [
    (HalfEverywhere, r"an instance of auv_formation_env\.Task, got the class HalfEverywhere; pass task=Half"),
    (object(), r"task must be None or an instance of a subclass of auv_formation_env\.Task"),
    (type("Dim", (Task,), {"obs_dim": 7})(), r"Dim\.obs_dim = 7 but Dim does not override observation"),
    (type("Neg", (Seven,), {"obs_dim": 0})(), r"Neg\.obs_dim must be None .* or an integer >= 1, got 0"),
    (type("Bound", (Seven,), {"obs_bound": -1.0})(), r"Bound\.obs_bound must be a positive number or inf"),
])
def test_a_bad_task_argument_is_rejected_by_name(task, expected):
    with pytest.raises((TypeError, ValueError), match=expected):
        auv_formation_v0.parallel_env(task=task)
    with pytest.raises((TypeError, ValueError), match=expected):
        AUVFormationVectorEnv(num_envs=2, task=task)


def test_the_default_task_is_the_compiled_path():
    assert bind_task(Task(), _cfg()) is None and bind_task(None, _cfg()) is None
    env = auv_formation_v0.parallel_env(task=Task(), **_KW)
    assert env._sim.task.compiled and not env._sim.hooked and env._sim.task_obs is None


# ---------------------------------------------------------------------------------------------- done and infos
def test_done_ends_the_fleet_episode_on_top_of_the_default_termination():
    class StopAt(Task):
        def done(self, s: TaskView) -> np.ndarray:
            return s.step >= np.array([3, 100])

    venv = AUVFormationVectorEnv(num_envs=2, task=StopAt(), max_cycles=3)
    venv.reset(seed=0)
    for _ in range(2):
        _, _, term, trunc, _ = venv.step(np.zeros(venv.action_shape))
        assert not term.any() and not trunc.any()
    _, _, term, trunc, infos = venv.step(np.zeros(venv.action_shape))
    assert term[0].all() and not trunc[0].any()  # the task's termination wins over the truncation
    assert not term[1].any() and trunc[1].all()
    assert infos["_final"].all()


def test_extra_infos_reach_every_env_and_built_in_names_are_refused():
    class Extra(Task):
        def info(self, s: TaskView) -> dict[str, np.ndarray]:
            return {"speed": np.hypot(s.nu[..., 0], s.nu[..., 1]), "far": s.pos_error > 1.0, "xy": s.eta[..., :2]}

    env = auv_formation_v0.parallel_env(task=Extra(), **_KW)
    _, infos = env.reset(seed=0)
    info = env.step(_zeros(env))[4]["auv_2"]
    assert isinstance(info["speed"], float) and isinstance(info["far"], bool) and info["xy"].shape == (2,)
    assert info["speed"] == pytest.approx(np.hypot(*info["nu"][:2]))
    venv = AUVFormationVectorEnv(num_envs=2, task=Extra(), max_cycles=2)
    venv.reset(seed=0)
    venv.step(np.zeros(venv.action_shape))
    _, _, _, _, vinfos = venv.step(np.zeros(venv.action_shape))  # auto-reset: final_info holds the old values
    assert vinfos["speed"].shape == (2, 3) and vinfos["xy"].shape == (2, 3, 2)
    assert vinfos["final_info"]["speed"].shape == (2, 3)

    class Clash(Task):
        def info(self, s: TaskView) -> dict[str, np.ndarray]:
            return {"pos_error": s.pos_error}

    with pytest.raises(TaskError, match=r"Clash\.info\(s\) must return .*names other than the built-in.*'pos_error'"):
        auv_formation_v0.parallel_env(task=Clash()).reset(seed=0)


def test_vector_auto_reset_hands_out_the_task_observation_of_both_episodes():
    venv = AUVFormationVectorEnv(num_envs=2, task=Seven(), max_cycles=3)
    first, _ = venv.reset(seed=0)
    for _ in range(3):
        obs, _, _, trunc, infos = venv.step(np.full(venv.action_shape, 0.5))
    assert trunc.all() and infos["final_obs"].shape == (2, 3, 7)
    np.testing.assert_array_equal(obs[..., 6], 0.0)  # the new episodes' t = 0
    assert np.all(infos["final_obs"][..., 6] == np.float32(1.5 / 100.0))
    np.testing.assert_array_equal(first, venv.reset(seed=0)[0])


def test_an_env_with_a_task_copies_and_pickles():
    import pickle

    env = auv_formation_v0.parallel_env(task=EscortTask(), **_KW)
    env.reset(seed=2)
    twin, thawed = copy.copy(env), pickle.loads(pickle.dumps(env))
    a = env.step(_zeros(env))
    for other in (twin, thawed):
        b = other.step(_zeros(other))
        for k in a[0]:
            np.testing.assert_array_equal(a[0][k], b[0][k])
            assert a[1][k] == b[1][k]


def test_the_legacy_evaluate_hook_is_detected_without_a_flag():
    class Legacy(CoreTask):
        def evaluate(self, sim: FormationSim) -> None:
            sim.default_task()
            sim.outputs.reward[...] = 1.0

    assert not Legacy().compiled and CoreTask().compiled
    sim = FormationSim(_cfg(), 2, task=Legacy())
    sim.reset(seeds=np.array([0, 1], dtype=np.uint64))
    assert np.all(sim.step(np.zeros((2, 3, 3)))["reward"] == 1.0)


# ---------------------------------------------------------------------------------------------- worked tasks
def _breaches(policy, seeds: range, steps: int) -> tuple[int, float]:
    """Episodes (of ``seeds``) that end by a keep-out breach within ``steps`` and the closest approach (m)."""
    count, closest = 0, np.inf
    for seed in seeds:
        env = auv_formation_v0.parallel_env(task=EscortTask(), max_cycles=steps)
        obs, infos = env.reset(seed=seed)
        while env.agents:
            obs, _, term, _, infos = env.step(policy(env, obs, infos))
            closest = min(closest, min(i["escort_distance"] for i in infos.values()))
            count += any(i["keep_out_breach"] for i in infos.values())
    return count, closest


def test_escort_zero_action_breaches_the_keep_out_zone_and_a_tracking_controller_does_not():
    from auv_formation_env.baselines import make_controller

    def zero(env, obs, infos):
        return _zeros(env)

    pd = {}

    def tracking(env, obs, infos):
        ctrl = pd.setdefault(id(env), make_controller("pd", env.config))
        return ctrl(obs, infos)

    idle, idle_closest = _breaches(zero, range(3), 240)
    tracked, tracked_closest = _breaches(tracking, range(3), 240)
    assert idle == 3 and idle_closest < 10.0
    assert tracked == 0 and tracked_closest > 10.0


def test_rendezvous_a_pd_on_the_heard_centroid_gathers_the_fleet_and_zero_action_does_not():
    kw = {"formation": "circle", "formation_spacing": 40.0, "packet_loss": 0.3, "max_cycles": 240}

    def pd(obs: np.ndarray) -> np.ndarray:  # obs (B, N, 7): heard centroid (body frame), u, v, r, ...
        return np.clip(np.stack([2.0 * obs[..., 0] - obs[..., 2], 2.0 * obs[..., 1] - obs[..., 3],
                                 -obs[..., 4]], axis=-1), -1.0, 1.0)

    results = {}
    def zero(obs: np.ndarray) -> np.ndarray:
        return np.zeros(obs.shape[:2] + (3,))

    for name, policy in (("pd", pd), ("zero", zero)):
        venv = AUVFormationVectorEnv(num_envs=4, task=RendezvousTask(), **kw)
        obs, infos = venv.reset(seed=7)
        start = infos["rendezvous_distance"].mean(axis=1)
        met, ret, closest = np.zeros(4, dtype=bool), np.zeros(4), start.copy()
        for _ in range(200):
            obs, rew, term, _, infos = venv.step(policy(obs))
            ret += rew.mean(axis=1) * ~met
            ended = infos.get("final_info", infos)
            distance = ended["rendezvous_distance"]
            closest = np.where(met, closest, np.minimum(closest, distance.mean(axis=1)))
            met |= term[:, 0] & (distance.max(axis=1) < 10.0) & ~ended["collision"].any(axis=1)
        results[name] = (start, met, ret, closest)
    start, met, ret, closest = results["pd"]
    assert met.all(), (start, closest)  # every fleet met within 100 s, no collision, hearing ~70 % of the packets
    zstart, zmet, zret, zclosest = results["zero"]
    assert not zmet.any() and np.all(zclosest > 0.5 * zstart)
    assert np.all(ret > zret)
