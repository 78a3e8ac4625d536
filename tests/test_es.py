"""The ES trainer (agents.es): configuration errors, learning, bit-identical resume, the policy's maths."""

from __future__ import annotations

import json

import numpy as np
import pytest

from agents.es import ESConfig, MLPShapes, Net, _open_run, fitness_rms, mlp_act, train

SMALL = dict(pairs=4, episodes=1, horizon=40, select_seeds=2, eval_horizon=40, eval_every=2, checkpoint_every=2)


def test_unknown_scenario_names_the_allowed_ones_and_the_closest():
    with pytest.raises(ValueError, match=r"scenarios: unknown 'current_constnt'.*current_constant"):
        ESConfig(scenarios=("current_constnt",))


@pytest.mark.parametrize("field, value, match", [
    ("pairs", 0, "pairs must be an integer >= 1"),
    ("sigma", -0.1, "sigma must be a finite number > 0"),
    ("window", 1.0, r"window must be a number in \[0, 1\)"),
    ("hidden", (), "hidden must be one or more positive integers"),
    ("skip", 1, "skip must be True or False, got 1"),
    ("obs_slots", 4, r"obs_slots must be an integer in \[0, 3\]"),
    ("obs_slots", -1, "obs_slots must be an integer >= 0"),
    ("fitness", "leaderbord", r"fitness must be one of window, leaderboard, got .leaderbord.*leaderboard"),
    ("scenarios", ("generalist", "default"), "give it alone"),
])
def test_bad_fields_are_named(field, value, match):
    with pytest.raises(ValueError, match=match):
        ESConfig(**{field: value})


def test_a_run_dir_with_another_configuration_is_refused_and_kept(tmp_path):
    train(ESConfig(iterations=2, **SMALL), tmp_path)
    before = (tmp_path / "state.npz").read_bytes()
    with pytest.raises(ValueError, match="sigma differ"):
        _open_run(ESConfig(iterations=2, sigma=0.2, **SMALL), tmp_path)
    assert (tmp_path / "state.npz").read_bytes() == before


def test_resumed_run_is_bit_identical_to_an_uninterrupted_one(tmp_path):
    whole = tmp_path / "whole"
    train(ESConfig(iterations=4, **SMALL), whole)
    split = tmp_path / "split"
    train(ESConfig(iterations=2, **SMALL), split)
    train(ESConfig(iterations=4, **SMALL), split)  # a rerun with more iterations resumes
    a, b = np.load(whole / "state.npz"), np.load(split / "state.npz")
    for key in ("theta", "m", "v", "best", "scalars", "rng"):
        assert np.array_equal(a[key], b[key]), key
    assert (whole / "curve.csv").read_text().splitlines()[0] == (split / "curve.csv").read_text().splitlines()[0]
    assert json.loads((whole / "config.json").read_text())["iterations"] == 4


def test_es_learns_to_track_from_scratch(tmp_path):
    """From the zero policy (initial RMS of tens of metres) a few iterations cut the training error."""
    cfg = ESConfig(iterations=16, pairs=8, episodes=1, horizon=60, select_seeds=2, eval_horizon=60, eval_every=16,
                   checkpoint_every=16, lr=0.05)
    train(cfg, tmp_path)
    rows = [ln.split(",") for ln in (tmp_path / "curve.csv").read_text().splitlines()]
    col = rows[0].index("select_rms")
    first, last = float(rows[1][col]), float(rows[-1][col])
    assert last < 0.8 * first, (first, last)


def test_fitness_counts_the_window_caps_errors_and_charges_the_end():
    err = np.zeros((2, 11, 3))
    err[:, 1:] = 1.0
    err[1, 6:] = 100.0  # capped
    ended = np.array([10, 10])
    rms = fitness_rms(err, ended, window=0.5, cap=20.0)
    assert rms[0] == pytest.approx(1.0) and rms[1] == pytest.approx(20.0)
    ended_early = fitness_rms(np.ones((1, 11, 3)), np.array([5]), window=0.0, cap=20.0)
    assert ended_early[0] == pytest.approx(np.sqrt((5 * 1 + 5 * 400) / 10))


def test_mlp_act_is_the_per_copy_tanh_mlp():
    shapes = MLPShapes(5, (4,), 3)
    rng = np.random.default_rng(0)
    theta = rng.standard_normal((2, shapes.size))
    obs = rng.standard_normal((2, 3, 5)).astype(np.float32)
    out = mlp_act(shapes.unpack(theta), obs)
    for b in range(2):
        (w1, b1), (w2, b2) = shapes.unpack(theta[b]).layers
        ref = np.tanh(np.tanh(obs[b] @ w1.T + b1) @ w2.T + b2)
        np.testing.assert_allclose(out[b], ref, rtol=1e-5, atol=1e-6)
    assert np.all(np.abs(out) <= 1.0)


def test_the_skip_adds_a_linear_map_of_the_observation_before_the_head():
    shapes = MLPShapes(5, (4,), 3, skip=True)
    assert shapes.size == MLPShapes(5, (4,), 3).size + 15
    rng = np.random.default_rng(3)
    theta = rng.standard_normal((2, shapes.size))
    obs = rng.standard_normal((2, 3, 5)).astype(np.float32)
    out = mlp_act(shapes.unpack(theta), obs)
    for b in range(2):
        net = shapes.unpack(theta[b])
        (w1, b1), (w2, b2) = net.layers
        ref = np.tanh(np.tanh(obs[b] @ w1.T + b1) @ w2.T + b2 + obs[b] @ net.skip.T)
        np.testing.assert_allclose(out[b], ref, rtol=1e-5, atol=1e-6)
        np.testing.assert_array_equal(shapes.pack(net), theta[b].astype(np.float32))  # pack inverts unpack
    start = shapes.init(np.random.default_rng(1))
    assert np.all(shapes.unpack(start).skip == 0.0)
    assert np.all(mlp_act(shapes.unpack(start[None]), obs[:1]) == 0.0)


def test_initial_policy_acts_zero():
    shapes = MLPShapes(42, (32,), 3)
    theta = shapes.init(np.random.default_rng(1))
    out = mlp_act(shapes.unpack(theta[None]), np.ones((1, 3, 42), dtype=np.float32))
    assert np.all(out == 0.0)


def test_ladder_frames_to_pd_level_reads_the_iqm_curve():
    pytest.importorskip("rliable")  # the ladder's statistics (the clients extra; not in the core venv)
    from scripts.es_ladder import frames_to_level

    curves = [[{"frames": f, "rms_error": e} for f, e in zip((0, 10, 20), errs, strict=True)]
              for errs in ((9.0, 0.5, 0.1), (8.0, 0.4, 0.1), (7.0, 3.0, 0.2))]
    # rliable's IQM trims a quarter at each end: nothing of 3 runs, so it is their mean here (1.3 at 10 frames)
    assert frames_to_level(curves, 1.4) == 10
    assert frames_to_level(curves, 0.5) == 20
    assert frames_to_level(curves, 0.05) is None


def test_the_exported_network_folds_the_normaliser_in():
    from agents.es import ObsStats, fold_normaliser

    rng = np.random.default_rng(2)
    stats = ObsStats(5)
    stats.add(rng.normal(3.0, 0.5, (100, 4, 5)))
    mean, inv_std = stats.normaliser(floor=0.01)
    np.testing.assert_allclose(mean, 3.0, atol=0.1)
    np.testing.assert_allclose(1.0 / inv_std, 0.5, atol=0.05)
    obs = rng.normal(3.0, 0.5, (1, 3, 5)).astype(np.float32)
    for skip in (False, True):
        shapes = MLPShapes(5, (4,), 3, skip=skip)
        theta = rng.standard_normal(shapes.size)
        normalised = mlp_act(shapes.unpack(theta[None]), obs, (mean, inv_std))
        folded = fold_normaliser(shapes.unpack(theta), (mean, inv_std))
        assert (folded.skip is None) == (not skip)
        plain = mlp_act(Net([(w[None].astype(np.float32), b[None].astype(np.float32)) for w, b in folded.layers],
                            None if folded.skip is None else folded.skip[None].astype(np.float32)), obs)
        np.testing.assert_allclose(plain, normalised, atol=5e-5)


def test_a_constant_feature_is_divided_by_the_floor_not_zero():
    from agents.es import ObsStats

    stats = ObsStats(2)
    stats.add(np.array([[1.0, 0.0], [3.0, 0.0]]))
    _, inv_std = stats.normaliser(floor=0.01)
    assert inv_std[0] == pytest.approx(1.0) and inv_std[1] == pytest.approx(100.0)


def test_cli_reads_booleans_as_words_and_refuses_others(tmp_path, capsys):
    from agents.es import _parser, main

    assert _parser().parse_args(["train", "--out", "x", "--obs-norm", "false"]).obs_norm is False
    with pytest.raises(SystemExit) as exc:
        _parser().parse_args(["train", "--out", "x", "--obs-norm", "maybe"])
    assert exc.value.code == 2
    assert main(["train", "--out", str(tmp_path), "--pairs", "0"]) == 2
    assert "pairs must be an integer >= 1" in capsys.readouterr().err


def test_a_curriculum_stage_starts_at_the_parents_selected_centre_and_counts_its_budget(tmp_path):
    from agents.es import _Trainer

    parent = tmp_path / "parent"
    train(ESConfig(iterations=2, **SMALL), parent)
    with pytest.raises(ValueError, match="holds no ES run"):
        ESConfig(init_from=str(tmp_path / "nowhere"))
    child = tmp_path / "child"
    stage = ESConfig(iterations=0, init_from=str(parent), **{**SMALL, "horizon": 60})
    train(stage, child)
    p, c = _Trainer(ESConfig(**SMALL), parent), _Trainer(stage, child)
    p.load()
    c.load()
    assert np.array_equal(c.theta, p.best)
    assert c.parent["frames"] == p.frames > 0 and c.parent["iterations"] == 2
    from agents.es import stage_curve

    curve = stage_curve(c)  # the card's curve: both stages, the second counted from the start of the first
    assert [r["stage"] for r in curve] == [1.0] * len(p.curve) + [2.0] * len(c.curve)
    assert curve[len(p.curve)]["frames"] == p.frames + c.curve[0]["frames"]
    from agents.es import stage_configs

    stages = stage_configs(c)  # the card's lineage: each stage's flags and seed, enough to rerun it
    assert [s["horizon"] for s in stages] == [SMALL["horizon"], 60] and stages[1]["init_from"] == str(parent)
    assert [s["iterations_run"] for s in stages] == [2, 0]


def test_an_exported_skip_run_acts_as_its_selected_centre(tmp_path):
    pytest.importorskip("torch", reason="the exports need torch (the rl extra)")
    from agents.es import _Trainer, export_run, fold_normaliser
    from auv_formation_env import agents

    cfg = ESConfig(iterations=2, skip=True, obs_slots=1, **SMALL)  # the policy reads 18 + 8 entries
    train(cfg, tmp_path / "run")
    trainer = _Trainer(cfg, tmp_path / "run")
    trainer.load()
    assert np.any(trainer.shapes.unpack(trainer.theta).skip != 0.0)  # the skip is trained
    trainer.best = trainer.theta.copy()  # select the trained centre (two iterations need not beat the start)
    trainer.save()
    path = export_run(tmp_path / "run", tmp_path / "es_skip.pt")
    policy = agents.load(path)
    assert policy.card["train_config"]["skip"] is True and "held_out" in policy.card["extras"]
    assert trainer.shapes.obs_dim == 26 and policy.meta["obs_slots"] == 1
    obs = np.random.default_rng(0).normal(0, 1, (1, 3, 26)).astype(np.float32)
    net = fold_normaliser(trainer.shapes.unpack(trainer.best), trainer.best_norm)
    want = mlp_act(Net([(w[None], b[None]) for w, b in net.layers], net.skip[None]), obs)[0]
    np.testing.assert_allclose(policy.model.predict(obs[0])[0], want, atol=1e-5)


def test_a_stage_starts_from_an_export_with_its_network_curve_and_budget(tmp_path):
    pytest.importorskip("torch", reason="the exports need torch (the rl extra)")
    from agents.es import _Trainer, export_run, stage_configs, stage_curve
    from agents.mlp_policy import read_mlp_meta

    cfg = ESConfig(iterations=2, skip=True, obs_slots=0, obs_norm=False, **SMALL)
    train(cfg, tmp_path / "run")
    parent = _Trainer(cfg, tmp_path / "run")
    parent.load()
    path = export_run(tmp_path / "run", tmp_path / "es_small.pt")
    with pytest.raises(ValueError, match="normaliser folded into its weights"):
        ESConfig(init_from=str(path), obs_norm=True)
    with pytest.raises(ValueError, match="no export at"):
        ESConfig(init_from=str(tmp_path / "missing.pt"), obs_norm=False)
    with pytest.raises(ValueError, match=r"has the network MLPShapes\(obs_dim=18, hidden=\(32,\)"):
        train(ESConfig(iterations=0, init_from=str(path), **{**SMALL, "obs_norm": False, "obs_slots": 0}),
              tmp_path / "noskip")
    stage = ESConfig(iterations=1, skip=True, obs_slots=0, obs_norm=False, init_from=str(path), **SMALL)
    train(stage, tmp_path / "child")
    child = _Trainer(stage, tmp_path / "child")
    child.load()
    # the start is the exported float32 network, which acts as the parent's selected centre
    start = child.curve[0]
    assert start["select_rms"] == pytest.approx(max(parent.curve, key=lambda r: r["select_score"])["select_rms"])
    card = read_mlp_meta(path)
    assert child.parent["frames"] == card["budget"]["frames"] == parent.frames
    curve = stage_curve(child)
    assert [r["stage"] for r in curve] == [1.0] * len(card["curve"]) + [2.0] * len(child.curve)
    assert curve[-1]["frames"] == parent.frames + child.frames
    assert [s["iterations_run"] for s in stage_configs(child)] == [2, 1]


def test_the_leaderboard_fitness_is_the_boards_metric_and_never_pays_for_ending_early():
    from agents.es import leaderboard_fitness_rms, selection_rms

    t = np.arange(11.0)[None].repeat(2, 0)
    err = np.zeros((2, 11, 3))
    err[:, :4] = 5.0  # converged (<= 1 m) from t = 4 on
    err[:, 4:] = 0.5
    ended = np.array([10, 10])
    rms = leaderboard_fitness_rms(t, err, ended, horizon=10, cap=20.0)
    np.testing.assert_allclose(rms, selection_rms(t, err, ended, ended < 10))
    assert rms[0] == pytest.approx(0.5)
    ended_early = leaderboard_fitness_rms(t, err, np.array([6, 10]), horizon=10, cap=20.0)
    assert ended_early[0] == 20.0 and ended_early[1] == pytest.approx(0.5)
    far = leaderboard_fitness_rms(t, np.full((2, 11, 3), 50.0), ended, horizon=10, cap=20.0)
    assert np.all(far == 20.0)


def test_training_on_the_leaderboard_fitness_moves_the_centre(tmp_path):
    from agents.es import _Trainer

    cfg = ESConfig(iterations=1, fitness="leaderboard", **SMALL)
    train(cfg, tmp_path)
    trainer = _Trainer(cfg, tmp_path)
    trainer.load()
    start = _Trainer(cfg, tmp_path / "fresh").theta
    assert trainer.iteration == 1 and not np.array_equal(trainer.theta, start)
    assert np.isfinite(trainer.curve[-1]["fitness_mean"])
