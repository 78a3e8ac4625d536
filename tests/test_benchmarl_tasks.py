"""The BenchMARL task family auv_formation (auv_formation_env.benchmarl): YAMLs against the leaderboard's
scenarios, a tiny MAPPO experiment with evaluation and rendering through the Python API and through the
``python -m auv_formation_env.benchmarl`` hydra launcher (CSV logger only, no wandb, no torchvision)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("benchmarl", reason="benchmarl is not installed (pip install -e '.[clients]')")

from auv_formation_env.benchmarl import AUVFormationTask, experiment_config  # noqa: E402
from auv_formation_env.config import make_config  # noqa: E402
from auv_formation_env.leaderboard.scenarios import SCENARIOS  # noqa: E402

STEPS, ENVS = 8, 2
FRAMES = STEPS * ENVS  # one iteration: one episode in each of the two copies
TINY = dict(max_n_iters=1, max_n_frames=None, on_policy_collected_frames_per_batch=FRAMES,
            on_policy_n_envs_per_worker=ENVS, on_policy_n_minibatch_iters=1, on_policy_minibatch_size=STEPS,
            evaluation=True, evaluation_interval=FRAMES, evaluation_episodes=1, render=True,
            create_json=True, checkpoint_interval=0, checkpoint_at_end=False)


def test_every_leaderboard_scenario_is_a_task_with_its_keywords():
    for name, scenario in SCENARIOS.items():
        task = AUVFormationTask[name.upper()].get_from_yaml()
        horizon = task.config.pop("max_cycles")
        assert horizon == scenario.horizon
        assert make_config(**task.config) == make_config(**scenario.env_kwargs), name
    mid = AUVFormationTask.CURRENTS_LOSSY.get_from_yaml().config
    assert mid["current"] == "gauss_markov" and mid["packet_loss"] == 0.5


def test_task_specs_and_bad_keyword():
    task = AUVFormationTask.FLEET_WEDGE_10.get_task(config={"max_cycles": STEPS, "n_agents": 10,
                                                            "formation": "wedge"})
    env = task.get_env_fun(num_envs=ENVS, continuous_actions=True, seed=0, device="cpu")()
    assert task.group_map(env) == {"auv": [f"auv_{i}" for i in range(10)]}
    assert task.max_steps(env) == STEPS and task.has_render(env)
    assert task.observation_spec(env)["auv", "observation"].shape == (10, env.observation_dim)
    assert task.state_spec(env)["state"].shape == (10 * 21 + 3,)
    assert task.action_spec(env)["auv", "action"].shape == (10, 3)
    with pytest.raises((TypeError, ValueError), match="n_agents"):
        AUVFormationTask.DEFAULT.get_task(config={"n_agent": 3}).get_env_fun(1, True, 0, "cpu")


def _videos(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("videos/*") if p.suffix in (".mp4", ".gif") and p.stat().st_size > 0)


def test_mappo_python_api_with_evaluation_and_rendering(tmp_path):
    import torch
    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment
    from benchmarl.models.mlp import MlpConfig

    from auv_formation_env.benchmarl import callbacks

    torch.set_num_threads(1)
    task = AUVFormationTask.DEFAULT.get_task(config={"max_cycles": STEPS})
    experiment = Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(),
                            model_config=MlpConfig.get_from_yaml(), critic_model_config=MlpConfig.get_from_yaml(),
                            seed=0, config=experiment_config(save_folder=str(tmp_path), **TINY), callbacks=callbacks())
    experiment.run()
    assert experiment.n_iters_performed == 1 and experiment.total_frames == FRAMES
    assert _videos(tmp_path), "the evaluation wrote no video"
    assert list(tmp_path.rglob("scalars/eval_reward_episode_reward_mean.csv"))


def test_mappo_hydra_launcher(tmp_path):
    overrides = [f"experiment.{k}={v}" for k, v in {**TINY, "max_n_frames": "null"}.items()]
    cmd = [sys.executable, "-m", "auv_formation_env.benchmarl", "algorithm=mappo", "task=auv_formation/default",
           f"task.max_cycles={STEPS}", "experiment.loggers=[csv]", "experiment.sampling_device=cpu",
           "experiment.train_device=cpu", "experiment.buffer_device=cpu", f"experiment.save_folder={tmp_path}",
           f"hydra.run.dir={tmp_path / 'hydra'}", *overrides]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=900,
                          env={**__import__("os").environ, "OMP_NUM_THREADS": "1"})
    assert done.returncode == 0, done.stderr[-3000:]
    assert _videos(tmp_path)
    assert "auv_formation/default" in done.stdout


def test_ladder_statistics_and_atomic_curve(tmp_path):
    from scripts.marl_ladder import append_curve_row, bootstrap_ci, iqm, read_curve

    x = [5.0, 1.0, 3.0, 100.0, 2.0, 4.0, 6.0, -50.0]
    assert iqm(x) == pytest.approx(np.mean(sorted(x)[2:6]))  # scipy.stats.trim_mean(x, 0.25)
    assert iqm([1.0, 2.0, 9.0]) == pytest.approx(4.0)
    lo, hi = bootstrap_ci(np.array(x))
    assert lo <= iqm(x) <= hi
    curve = tmp_path / "curve.csv"
    row = {"frames": 6000, "wall_s": 1.0, "return": -3.0, "rms_error": 2.0, "rms_error_median": 1.5}
    append_curve_row(curve, row)
    append_curve_row(curve, {**row, "frames": 12000})
    append_curve_row(curve, {**row, "frames": 12000, "return": -1.0})  # a rerun of the same frames replaces it
    assert [(r["frames"], r["return"]) for r in read_curve(curve)] == [(6000, -3.0), (12000, -1.0)]
    assert not list(tmp_path.glob("*.tmp"))


EXPORT_CARD = {"budget": {"frames": FRAMES, "wall_s": 1.0}, "seeds": [0], "selection_seeds": [], "curve": []}


@pytest.mark.parametrize("algo", ["mappo", "maddpg"])
def test_export_matches_benchmarl_deterministic_policy(algo, tmp_path):
    """The export (agents.mlp_policy's format, kind benchmarl, head tanh), from the live experiment and from its
    checkpoint file, acts as BenchMARL's deterministic policy does."""
    import json

    import torch
    from benchmarl.experiment import Experiment
    from benchmarl.models.mlp import MlpConfig
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from agents.mlp_policy import MAX_BYTES, load_mlp_policy
    from agents.torchrl_policy import export_benchmarl_checkpoint, export_benchmarl_policy
    from scripts.marl_ladder import algorithm_config

    torch.set_num_threads(1)
    task = AUVFormationTask.DEFAULT.get_task(config={"max_cycles": STEPS, "render_mode": None})
    config = experiment_config(save_folder=str(tmp_path), loggers=[], **{**TINY, "evaluation": False, "render": False,
                                                                        "checkpoint_at_end": True},
                               off_policy_collected_frames_per_batch=FRAMES, off_policy_n_envs_per_worker=ENVS,
                               off_policy_n_optimizer_steps=2, off_policy_train_batch_size=8)
    experiment = Experiment(task=task, algorithm_config=algorithm_config(algo), model_config=MlpConfig.get_from_yaml(),
                            critic_model_config=MlpConfig.get_from_yaml(), seed=0, config=config)
    experiment.run()
    path = export_benchmarl_policy(experiment, tmp_path / f"{algo}.pt", EXPORT_CARD)
    assert path.stat().st_size + path.with_suffix(".json").stat().st_size < MAX_BYTES
    policy = load_mlp_policy(path)
    assert (policy.card["kind"], policy.card["algo"], policy.card["residual"]) == ("benchmarl", algo, "none")
    assert policy.meta["head"] == "tanh" and policy.card["library"] == "benchmarl"
    td = experiment.test_env.reset()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        expected = experiment.policy(td.clone())["auv", "action"].numpy()
    obs = td["auv", "observation"].numpy()
    for b in range(obs.shape[0]):
        np.testing.assert_allclose(policy.act(obs[b], None), expected[b], rtol=1e-5, atol=1e-6)
    (ckpt,) = tmp_path.rglob("checkpoints/checkpoint_*.pt")
    again = export_benchmarl_checkpoint(ckpt, tmp_path / "from_checkpoint" / f"{algo}.pt", EXPORT_CARD)
    meta, meta_again = (json.loads(p.with_suffix(".json").read_text()) for p in (path, again))
    assert meta == meta_again
    weights, weights_again = (torch.load(p, weights_only=True) for p in (path, again))
    assert all(torch.equal(weights[k], weights_again[k]) for k in weights) and weights.keys() == weights_again.keys()


def test_ladder_runs_skips_and_resumes_from_its_checkpoint(tmp_path):
    import json

    from scripts.marl_ladder import main, read_curve

    tiny = ["--out", str(tmp_path), "--algorithms", "mappo", "--seeds", "0", "--frames-per-batch", str(FRAMES),
            "--n-envs", str(ENVS), "--eval-every", str(FRAMES), "--train-horizon", str(STEPS), "--select-seeds", "2"]
    run = tmp_path / "default" / "mappo" / "seed_0"
    assert main([*tiny, "--frames", str(2 * FRAMES)]) == 0
    first = json.loads((run / "result.json").read_text())
    assert first["frames"] == 2 * FRAMES and first["frames_budget"] == 2 * FRAMES
    assert [r["frames"] for r in read_curve(run / "curve.csv")] == [FRAMES, 2 * FRAMES]
    stamp = (run / "result.json").stat().st_mtime_ns
    assert main([*tiny, "--frames", str(2 * FRAMES)]) == 0  # finished: skipped
    assert (run / "result.json").stat().st_mtime_ns == stamp
    assert main([*tiny, "--frames", str(3 * FRAMES), "--extend"]) == 0  # resumed from the checkpoint at 2 FRAMES
    extended = json.loads((run / "result.json").read_text())
    assert extended["frames"] == 3 * FRAMES
    assert [r["frames"] for r in read_curve(run / "curve.csv")] == [FRAMES, 2 * FRAMES, 3 * FRAMES]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["default"]["mappo"]["seeds"] == [0]


def test_torchvision_loads_or_is_absent():
    """BenchMARL declares torchvision, and the only build for torch 2.13 on the index is a CUDA one that fails
    at import beside the CPU torch; ``make`` removes it, and TorchRL then sees it absent. Installed, it must load."""
    import importlib.util

    if importlib.util.find_spec("torchvision") is not None:
        import torchvision

        assert torchvision.__version__
