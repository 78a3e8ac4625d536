"""Ray: RLlib training with a policy export (agents.rllib, agents.rllib_policy) and the leaderboard's Ray backend.

The tests that need ray run on one local instance (``ray.init(num_cpus=2, include_dashboard=False)``) and
are skipped when ray is not importable (the ``clients`` extra installs ray[rllib]==2.61.0). The export /
loader tests and the argument checks need torch only.

Killing a worker: :class:`KillOncePolicy` is the zero policy, except that on the first attempt of each seed
the Ray worker running it SIGKILLs itself in the middle of the episode; a marker file per seed records
each kill, so the test knows the retries happened.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from auv_formation_env import auv_formation_v0
from auv_formation_env.leaderboard import jobs as T
from auv_formation_env.leaderboard import runner
from auv_formation_env.leaderboard import store as S
from auv_formation_env.leaderboard import workers as W
from auv_formation_env.leaderboard.metrics import DEFAULT_TOL
from auv_formation_env.leaderboard.ray_backend import check_backend, run_ray
from auv_formation_env.leaderboard.registry import ZeroPolicy
from auv_formation_env.leaderboard.scenarios import resolve_scenarios

torch = pytest.importorskip("torch", reason="the RLlib policy export needs torch (the rl extra)")

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
KILL_DIR_ENV = "AUV_TEST_RAY_KILL_DIR"  # set in the Ray workers only (runtime_env), never in this process
NO_RAY = "ray is not installed (pip install 'auv-formation-env[ray]' brings ray[rllib]==2.61.0)"
ACT = 3  # action entries of the default scenario
KILL_STEP = 3  # the policy call at which a killing policy's worker dies


class KillOncePolicy(ZeroPolicy):
    """Zero actions; the first attempt of each seed SIGKILLs its Ray worker at the policy's KILL_STEP-th call."""

    always = False

    def reset(self, seed: int | None = None) -> None:
        self.seed, self.calls = seed, 0

    def __call__(self, observations: dict, infos: dict) -> dict[str, np.ndarray]:
        self.calls += 1
        if self.calls == KILL_STEP:
            self._die_once()
        return super().__call__(observations, infos)

    def _die_once(self) -> None:
        kill_dir = os.environ.get(KILL_DIR_ENV)
        if kill_dir is None:
            raise RuntimeError(f"{type(self).__name__} kills its process: run it in a Ray worker only")
        marker = Path(kill_dir) / f"{type(self).__name__}-{self.seed}"
        if self.always or not marker.exists():
            with open(marker, "a", encoding="utf-8") as fh:
                fh.write(f"{os.getpid()}\n")
            os.kill(os.getpid(), signal.SIGKILL)


class KillAlwaysPolicy(KillOncePolicy):
    """Its worker dies on every attempt."""

    always = True


def _name(cls: type) -> str:
    return f"{cls.__module__}:{cls.__name__}"


@pytest.fixture(scope="module")
def ray_local(tmp_path_factory):
    """One local Ray instance for the module; its workers import this file and see the kill folder."""
    ray = pytest.importorskip("ray", reason=NO_RAY)
    kill_dir = tmp_path_factory.mktemp("ray-kills")
    paths = os.pathsep.join(dict.fromkeys([HERE, ROOT, *[p for p in sys.path if p and os.path.isdir(p)]]))
    ray.init(num_cpus=2, include_dashboard=False, logging_level="warning",
             runtime_env={"env_vars": {"PYTHONPATH": paths, KILL_DIR_ENV: str(kill_dir), "OMP_NUM_THREADS": "1"}})
    yield kill_dir
    ray.shutdown()


def _scenarios(names=("payload_step", "underactuated"), seeds: int = 2, scale: float = 0.05):
    return resolve_scenarios(list(names), n_seeds=seeds, horizon_scale=scale)


def _records(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]


def _without_timing(rec: dict) -> dict:
    return {k: v for k, v in rec.items() if k != "timing"}


# ---------------------------------------------------------------------------------------------- arguments


def test_backend_names_and_address_are_checked():
    with pytest.raises(ValueError, match=r"backend must be one of local, ray, got 'rey'; did you mean 'ray'\?"):
        check_backend("rey")
    with pytest.raises(ValueError, match=r"needs backend 'ray' \(--backend ray\), got backend 'local'"):
        check_backend("local", "auto")
    with pytest.raises(ValueError, match="address must be a Ray cluster address"):
        check_backend("ray", "  ")
    assert check_backend("local") == "local"


def test_leaderboard_cli_rejects_a_misspelt_backend(tmp_path, capsys):
    rc = runner.main(["--backend", "Ray", "--policies", "zero", "--scenarios", "payload_step", "--out",
                      str(tmp_path), "--no-plots", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "backend must be one of local, ray, got 'Ray'; did you mean 'ray'?" in err
    assert not (tmp_path / S.EPISODES_FILE).exists()  # rejected before anything ran


def test_rllib_cli_rejects_bad_flags_before_starting_ray(tmp_path, capsys):
    from auv_formation_env.agents import rllib

    assert rllib.main(["--num-env-runners", "-1", "--out", str(tmp_path)]) == 2
    assert "--num-env-runners must be an integer >= 0, got -1" in capsys.readouterr().err
    assert rllib.main(["--scenario", "payload_stp", "--out", str(tmp_path)]) == 2
    assert "did you mean 'payload_step'?" in capsys.readouterr().err
    assert rllib.main(["--minibatch", "500", "--train-batch", "400", "--out", str(tmp_path)]) == 2
    assert "--minibatch (500) must be <= --train-batch (400)" in capsys.readouterr().err
    assert rllib.main(["--backend", "sb3"]) == 2
    assert "--backend 'sb3' is not one of: rllib" in capsys.readouterr().err


def _ray_importable() -> bool:
    import importlib.util

    return importlib.util.find_spec("ray") is not None


@pytest.mark.skipif(_ray_importable(), reason="ray is installed here: the install hint is not shown")
def test_without_ray_both_commands_say_how_to_install_it(tmp_path, capsys):
    from auv_formation_env.agents import rllib

    from auv_formation_env.leaderboard.ray_backend import RayUnavailableError

    with pytest.raises(RayUnavailableError, match=r"backend 'ray' needs the ray package.*auv-formation-env\[ray\]"):
        check_backend("ray")
    assert rllib.main(["--iterations", "1", "--out", str(tmp_path)]) == 2
    assert "--backend rllib needs ray[rllib], which cannot be imported" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------- export / loader


class _FakePPOModule(torch.nn.Module):
    """The parts of RLlib's DefaultPPOTorchRLModule the export reads: ``encoder.actor_encoder`` and ``pi``."""

    def __init__(self, obs_dim: int = 42, hidden: int = 16) -> None:
        super().__init__()
        torch.manual_seed(0)
        self.encoder = torch.nn.Module()
        self.encoder.actor_encoder = torch.nn.Sequential(torch.nn.Linear(obs_dim, hidden), torch.nn.Tanh(),
                                                         torch.nn.Linear(hidden, hidden), torch.nn.Tanh())
        self.pi = torch.nn.Sequential(torch.nn.Linear(hidden, 2 * ACT))

    def means(self, obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            out = self.pi(self.encoder.actor_encoder(torch.as_tensor(obs, dtype=torch.float32)))
        return out.numpy()[:, :ACT]


@pytest.fixture
def exported(tmp_path):
    from auv_formation_env.agents.rllib_policy import export_actor

    module = _FakePPOModule()
    path = export_actor(module, tmp_path / "run" / "policy.pt", {"env": {}, "action_dim": ACT, "name": "fake"})
    return module, path


def test_export_loads_as_a_fleet_policy_with_the_modules_actions(exported):
    from auv_formation_env import agents
    from auv_formation_env.policy import FleetPolicy

    module, path = exported
    meta = json.loads(path.with_suffix(".json").read_text())
    assert (meta["hidden"], meta["activation"], meta["output"], meta["obs_slots"]) == ([16, 16], "tanh",
                                                                                        "mean_log_std", 3)
    policy = agents.load(path)
    assert isinstance(policy, FleetPolicy) and policy.name == "fake"
    env = auv_formation_v0.parallel_env()
    obs, infos = env.reset(seed=3)
    for _ in range(3):
        stacked = np.stack([obs[a] for a in env.agents])
        actions = policy(obs, infos)
        np.testing.assert_allclose(np.stack([actions[a] for a in env.agents]),
                                   np.clip(module.means(stacked), -1, 1), rtol=1e-5, atol=1e-6)
        obs, _, _, _, infos = env.step(actions)
    sampled = [policy.predict(stacked, deterministic=False)[0] for _ in range(2) if policy.reset(seed=7) is None]
    np.testing.assert_array_equal(sampled[0], sampled[1])  # reset(seed) seeds the sampling
    # it travels: more neighbour slots and a thrust_yaw fleet of 5
    big = auv_formation_v0.parallel_env(n_agents=5, n_neighbors=4, action_mode="thrust_yaw")
    obs, infos = big.reset(seed=0)
    assert all(a.shape == (2,) for a in agents.load(path, config=big.config)(obs, infos).values())


def test_export_runs_through_the_leaderboard(exported, tmp_path):
    _, path = exported
    tasks = T.make_jobs([str(path)], _scenarios(seeds=1))
    records = runner.run_jobs(tasks, str(tmp_path / "lb"), workers=1, progress=False)
    assert [r["status"] for r in records] == ["ok", "ok"], [r["reason"] for r in records]
    assert all(np.isfinite(r["metrics"]["rms_error"]) for r in records)


def _rewrite_meta(path: Path, **changes) -> None:
    meta_file = path.with_suffix(".json")
    meta = json.loads(meta_file.read_text())
    meta.update(changes)
    meta_file.write_text(json.dumps(meta))


@pytest.mark.parametrize(("changes", "message"), [
    ({"hiden": [16, 16]}, r"unknown key 'hiden'; allowed: .*did you mean 'hidden'\?"),
    ({"activation": "tahn"}, r"'activation' must be one of tanh, relu, .*got 'tahn'; did you mean 'tanh'\?"),
    ({"output": "means"}, r"'output' must be one of mean_log_std, mean, got 'means'; did you mean 'mean'\?"),
    ({"env": {"n_agents": 0}}, r"'env' is not a valid environment configuration"),
    ({"hidden": [32]}, r"does not hold the network its policy.json describes"),
    ({"format": 2}, r"'format' must be 1 \(this version of agents\), got 2"),
    ({"algo": "sac"}, r"'kind', 'algo', 'head' must be 'rllib-ppo-actor', 'ppo', 'clip' for an RLlib export"),
])
def test_bad_export_metadata_names_the_file_and_the_key(exported, changes, message):
    from auv_formation_env.agents import CheckpointError

    from auv_formation_env import agents

    _, path = exported
    _rewrite_meta(path, **changes)
    with pytest.raises(CheckpointError, match=message) as info:
        agents.load(path)
    assert "policy." in str(info.value)  # the file is named


def test_missing_files_and_unrunnable_configs_are_clear_errors(exported):
    from auv_formation_env.agents import CheckpointError, CheckpointNotFoundError

    from auv_formation_env import agents

    _, path = exported
    with pytest.raises(CheckpointError, match=r"policy reads 3; use n_neighbors >= 3"):
        agents.load(path, config=auv_formation_v0.parallel_env(n_neighbors=1).config)
    path.with_suffix(".json").unlink()
    with pytest.raises(CheckpointNotFoundError, match=r"no metadata file at .*policy.json"):
        agents.load(path)
    with pytest.raises(CheckpointNotFoundError, match="no policy file at"):
        agents.load(path.with_name("other.pt"))


# ---------------------------------------------------------------------------------------------- RLlib training


def test_rllib_two_iterations_export_a_policy_the_leaderboard_runs(ray_local, tmp_path):
    pytest.importorskip("ray.rllib", reason=NO_RAY)
    from auv_formation_env.agents import rllib
    from ray.rllib.core.rl_module.rl_module import RLModule

    from auv_formation_env import agents

    out = tmp_path / "runs"
    common = ["--train-batch", "200", "--minibatch", "100", "--epochs", "1", "--max-cycles", "50", "--num-env-runners",
              "1", "--envs-per-runner", "1", "--out", str(out), "--checkpoint-freq", "1", "--net-arch", "32,32"]
    assert rllib.main(["--backend", "rllib", "--iterations", "2", "--run-name", "r", "--seed", "1", *common]) == 0
    run = out / "r"
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [x["iteration"] for x in lines] == [1, 2] and [x["env_steps"] for x in lines] == [200, 200]
    assert lines[-1]["env_steps_lifetime"] == 400 and all(x["env_steps_per_s"] > 0 for x in lines)
    assert len((run / "result.json").read_text().splitlines()) == 2 and list((run / "tb").glob("events.*"))
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["iter_0001", "iter_0002"]
    summary = json.loads((run / "summary.json").read_text())
    assert (summary["iterations"], summary["env_steps"], summary["policy"]) == (2, 400, str(run / "policy.pt"))

    # the export acts as RLlib's own module does (deterministic: the Gaussian's mean, clipped)
    module = RLModule.from_checkpoint(run / "checkpoint" / "learner_group" / "learner" / "rl_module" / rllib.MODULE_ID)
    policy = agents.load(run / "policy.pt")
    env = auv_formation_v0.parallel_env()
    obs, infos = env.reset(seed=0)
    for _ in range(3):
        stacked = np.stack([obs[a] for a in env.agents])
        with torch.no_grad():
            dist = module.forward_inference({"obs": torch.as_tensor(stacked)})["action_dist_inputs"].numpy()
        actions = policy(obs, infos)
        np.testing.assert_allclose(np.stack([actions[a] for a in env.agents]), np.clip(dist[:, :ACT], -1, 1),
                                   rtol=1e-5, atol=1e-6)
        obs, _, _, _, infos = env.step(actions)

    # a leaderboard episode of it on the Ray backend
    tasks = T.make_jobs([str(run / "policy.pt")], _scenarios(("payload_step",), seeds=1))
    (rec,) = runner.run_jobs(tasks, str(tmp_path / "lb"), progress=False, backend="ray")
    assert rec["status"] == "ok" and np.isfinite(rec["metrics"]["rms_error"]), rec["reason"]

    # --resume continues the iteration count from a checkpoint
    assert rllib.main(["--iterations", "1", "--run-name", "r2", "--resume", str(run / "checkpoint"), *common]) == 0
    (line,) = [json.loads(x) for x in (out / "r2" / "metrics.jsonl").read_text().splitlines()]
    assert line["iteration"] == 3 and line["env_steps_lifetime"] == 600


# ---------------------------------------------------------------------------------------------- Ray leaderboard


def _csv_rows(path: Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as fh:
        return [row for row in csv.DictReader(fh) if row["metric"] != "wall_time_per_step"]


def test_ray_backend_gives_the_local_records_tables_and_trajectories(ray_local, tmp_path):
    names = ["zero", "random", "smc:tuned", "agent:ppo"]
    scen = ["payload_step", "underactuated"]
    local = runner.run_leaderboard(names, scen, seeds=2, horizon_scale=0.05, workers=1, out_dir=str(tmp_path / "a"),
                                   plots=False, progress=False)
    argv = ["--backend", "ray", "--policies", ",".join(names), "--scenarios", ",".join(scen), "--seeds", "2",
            "--horizon-scale", "0.05", "--out", str(tmp_path / "b"), "--no-plots", "--no-progress"]
    assert runner.main(argv) == 0
    a, b = _records(tmp_path / "a" / S.EPISODES_FILE), _records(tmp_path / "b" / S.EPISODES_FILE)
    assert len(a) == len(b) == 16 and {r["status"] for r in a} == {"ok"}
    by_key = {r["key"]: _without_timing(r) for r in a}
    assert {r["key"]: _without_timing(r) for r in b} == by_key
    assert _csv_rows(tmp_path / "a" / "leaderboard.csv") == _csv_rows(tmp_path / "b" / "leaderboard.csv")
    assert (tmp_path / "b" / "leaderboard.md").is_file() and local["complete"]
    trajectories = sorted(p.name for p in (tmp_path / "a" / S.TRAJ_DIR).iterdir())
    assert trajectories == sorted(p.name for p in (tmp_path / "b" / S.TRAJ_DIR).iterdir()) and trajectories
    for name in trajectories:
        with np.load(tmp_path / "a" / S.TRAJ_DIR / name) as x, \
                np.load(tmp_path / "b" / S.TRAJ_DIR / name) as y:
            assert sorted(x.files) == sorted(y.files)
            for k in x.files:
                np.testing.assert_array_equal(x[k], y[k])
    # resuming on Ray runs nothing new and leaves the file as it is
    before = (tmp_path / "b" / S.EPISODES_FILE).read_bytes()
    new: list[dict] = []
    tasks = T.make_jobs(names, _scenarios(scen))
    runner.run_jobs(tasks, str(tmp_path / "b"), progress=False, backend="ray", on_record=new.append)
    assert new == [] and (tmp_path / "b" / S.EPISODES_FILE).read_bytes() == before


def test_a_ray_worker_killed_mid_episode_loses_nothing_and_writes_each_episode_once(ray_local, tmp_path):
    killer = _name(KillOncePolicy)
    scen = _scenarios(("payload_step",), seeds=3)
    tasks = T.make_jobs([killer, "zero"], scen)
    records = runner.run_jobs(tasks, str(tmp_path), progress=False, backend="ray")
    kills = sorted(p.name for p in ray_local.iterdir() if p.name.startswith("KillOncePolicy-"))
    assert kills == [f"KillOncePolicy-{s}" for s in scen[0].seeds]  # each seed's first attempt died
    assert all(len(p.read_text().split()) == 1 for p in ray_local.iterdir() if p.name in kills)
    keys = [r["key"] for r in _records(tmp_path / S.EPISODES_FILE)]
    assert Counter(keys) == Counter({t.key: 1 for t in tasks})
    assert [r["status"] for r in records] == ["ok"] * 6
    zero = {r["seed"]: r["metrics"] for r in records if r["policy"] == "zero"}
    assert {r["seed"]: r["metrics"] for r in records if r["policy"] == killer} == zero  # the retry ran it whole


def test_a_task_whose_worker_dies_on_every_attempt_stops_the_run(ray_local, tmp_path):
    scen = _scenarios(("payload_step",), seeds=1)
    tasks = T.make_jobs(["zero", _name(KillAlwaysPolicy)], scen)
    finished: list[dict] = []
    with pytest.raises(W.WorkerCrashed, match=r"its Ray worker died .* on all 2 attempts.*rerun to resume"):
        run_ray(tasks, str(tmp_path), DEFAULT_TOL, finished.append, max_retries=1)
    assert all(r["policy"] == "zero" for r in finished)
    assert len((ray_local / f"KillAlwaysPolicy-{scen[0].seeds[0]}").read_text().split()) == 2
