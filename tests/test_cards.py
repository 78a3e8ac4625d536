"""The shipped checkpoint cards: their stored figures reproduce, and their seeds are honest.

Each card ``agents/checkpoints/<name>.json`` stores the per-seed episode returns of its checkpoint on the
card seeds. Two of those seeds are re-evaluated here with the same tooling (``agents.evaluate``) and must
give the stored figures to a tolerance far below what a behaviour change (another observation layout,
another action scale, another reward) produces. The seeds that selected the checkpoint, the ones the card
reports and the leaderboard's must be three disjoint sets.

Each torch-only export ``agents/checkpoints/<name>.pt`` (``agents.mlp_policy``) loads, has a complete card
(algo, library and version, residual none, budget, seeds, curve, selection seeds disjoint from the
leaderboard's), a curve figure, stays under 2 MB, and reproduces its curve's last RMS metric on its selection
seeds through the leaderboard's episode runner.
"""

from __future__ import annotations

import json
import re

import pytest

pytest.importorskip("stable_baselines3")
torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from auv_formation_env.agents.evaluate import DEFAULT_EVAL_SEEDS, evaluate_checkpoint  # noqa: E402
from auv_formation_env.agents.make_checkpoints import CARD_SEEDS, leaderboard_seeds, report_seeds, selection_seeds  # noqa: E402
from auv_formation_env.agents.sb3_policy import env_config_from_meta, load_model  # noqa: E402

from auv_formation_env import agents  # noqa: E402
from auv_formation_env.leaderboard.scenarios import Scenario  # noqa: E402

CARDS = agents.available(".zip")
EXPORTS = agents.available(".pt")
#: absolute tolerance on an episode return (a return is a sum of ~500-600 per-step rewards, each in [-7, 0];
#: re-running the same code gives the same figure to the card's rounding, 1e-4)
RETURN_TOL = 0.05


def _card(name: str) -> dict:
    return json.loads((agents.CHECKPOINT_DIR / f"{name}.json").read_text())


@pytest.mark.parametrize("name", CARDS)
def test_card_figures_reproduce_on_two_of_its_seeds(name):
    card = _card(name)
    seeds = card["evaluation"]["seeds"]
    stored = dict(zip(seeds, card["evaluation"]["returns_per_seed"]["checkpoint"], strict=True))
    picked = [seeds[0], seeds[-1]]
    model, meta = load_model(agents.CHECKPOINT_DIR / f"{name}.zip")
    ev = evaluate_checkpoint(model, meta, env_config_from_meta(meta), picked)
    for seed, got in zip(picked, ev["returns"], strict=True):
        assert got == pytest.approx(stored[seed], abs=RETURN_TOL), (
            f"card {name}: seed {seed} gives return {got}, the card stores {stored[seed]}; regenerate the card "
            f"(python -m auv_formation_env.agents.make_checkpoints --card {name}) if the env changed on purpose")


@pytest.mark.parametrize("name", CARDS)
def test_card_shows_disjoint_selection_report_and_leaderboard_seeds(name):
    card = _card(name)
    prov = card["seeds"]
    selection, reported = set(prov["selection"]), set(prov["reported"])
    board = {x for v in leaderboard_seeds().values() for x in v}
    assert selection and reported and board
    assert selection == set(selection_seeds(card)) >= set(DEFAULT_EVAL_SEEDS)
    assert set(card.get("run_selection_seeds", ())) <= selection
    assert reported == set(report_seeds(card)) and len(reported) == len(CARD_SEEDS)
    assert reported == set(card["evaluation"]["seeds"])
    assert not selection & reported, "the card reports seeds that selected its checkpoint"
    assert not selection & board, "the checkpoint was selected on leaderboard seeds"
    assert not reported & board, "the card reports leaderboard seeds"
    assert prov["disjoint"] is True
    # "agents.select" also matches the cards written since the module became agents.selection
    assert "best" in card["selected"] or card["selected"] == "final.zip" or "agents.select" in card["selected"]


# ---------------------------------------------------------------------------------------------- torch-only exports


def _export_card(name: str) -> dict:
    return json.loads((agents.CHECKPOINT_DIR / f"{name}.json").read_text())


@pytest.mark.parametrize("name", EXPORTS)
def test_export_loads_with_a_complete_card_under_the_size_limit(name):
    from auv_formation_env.agents.mlp_policy import CARD_REQUIRED, KINDS, MAX_BYTES, MLPPolicy, curve_rows

    policy = agents.load(name)
    assert isinstance(policy, MLPPolicy) and policy.name == name
    card = _export_card(name)
    assert set(CARD_REQUIRED) <= set(card) and card["kind"] in KINDS and card["residual"] == "none"
    assert card["algo"] and card["seeds"] and re.search(r"\d+\.\d+", f"{card['library']} {card.get('library_version')}")
    counts = ("frames", "env_steps", "agent_steps", "iterations", "generations")
    assert card["budget"]["wall_s"] > 0 and any(card["budget"].get(k) for k in counts)
    assert curve_rows(agents.CHECKPOINT_DIR / f"{name}.pt")
    board = {x for v in leaderboard_seeds().values() for x in v}
    assert card["selection_seeds"] and not set(card["selection_seeds"]) & board
    files = [agents.CHECKPOINT_DIR / f"{name}{s}" for s in (".pt", ".json")]
    assert sum(f.stat().st_size for f in files) < MAX_BYTES
    assert (agents.CHECKPOINT_DIR / f"{name}.png").stat().st_size > 1000


def _mean_rms_on(name: str, scenario: Scenario) -> float:
    """The shipped export ``name``'s mean leaderboard RMS metric over ``scenario``'s seeds, through
    ``agents.load`` and the leaderboard's episode runner."""
    import numpy as np

    from auv_formation_env.leaderboard.episode import run_episode

    policy = agents.load(name, config=scenario.config())
    rms = []
    for seed in scenario.seeds:
        rec, _ = run_episode(f"agent:{name}", scenario, seed, policy=policy)
        assert rec["status"] == "ok", rec["reason"]
        rms.append(rec["metrics"]["rms_error"])
    return float(np.nanmean(rms))


@pytest.mark.parametrize("name", EXPORTS)
def test_export_reproduces_its_final_rms_metric_on_its_selection_seeds(name):
    """The curve's last row was computed by the trainer's own evaluation (BenchMARL's policy on the native
    TorchRL env); the export through ``agents.load`` and the leaderboard's episode runner on the PettingZoo
    env must give the same figure. The convention of a card that states one: ``extras.selection_rms`` is the policy's
    mean leaderboard RMS metric on its selection seeds, in its ``env`` at ``extras.eval_horizon`` steps (default
    600); the BenchMARL exports must state it."""
    from auv_formation_env.agents.mlp_policy import curve_rows

    card = _export_card(name)
    extras = card.get("extras", {})
    if "selection_rms" not in extras:
        assert card["kind"] != "benchmarl", f"{name}: a BenchMARL export states its extras.selection_rms"
        pytest.skip(f"{name}'s card states no extras.selection_rms to reproduce")
    horizon = int(extras.get("eval_horizon", 600))
    scenario = Scenario("selection", "the export's selection seeds", tuple(card["env"].items()),
                        tuple(card["selection_seeds"]), horizon)
    assert _mean_rms_on(name, scenario) == pytest.approx(extras["selection_rms"], rel=1e-4)
    if card["kind"] == "benchmarl":  # the ladder exports a run's last checkpoint: its curve's last evaluation
        assert extras["selection_rms"] == curve_rows(agents.CHECKPOINT_DIR / f"{name}.pt")[-1]["rms_error"]


ES_EXPORTS = [n for n in EXPORTS if _export_card(n)["kind"] == "es"]


@pytest.mark.parametrize("scenario", ["payload_step", "fleet_wedge_10"])  # a 3-AUV and the 10-AUV configuration
@pytest.mark.parametrize("name", ES_EXPORTS)
def test_an_es_export_reproduces_its_selected_centres_selection_figures(name, scenario):
    """``agents.es`` chose the exported centre by its selection score, computed by its own batched numpy
    rollout of the float64 network; its curve row holds the per-configuration figures (``rms_<scenario>``: the
    leaderboard's mean RMS metric over the selection seeds at ``eval_horizon`` steps). The float32 torch export,
    through ``agents.load`` and the leaderboard's episode runner on the PettingZoo env, must give them."""
    from auv_formation_env.leaderboard.scenarios import LEADERBOARD_SCENARIOS

    card = _export_card(name)
    if scenario not in card["train_config"]["scenarios"]:
        pytest.skip(f"{name} was not selected on {scenario}")
    row = max(card["curve"], key=lambda r: r["select_score"])
    assert row["select_rms"] == pytest.approx(card["selected"]["select_rms"])  # the card's pick is that row
    selection = LEADERBOARD_SCENARIOS[scenario].with_(seeds=tuple(card["selection_seeds"]),
                                                      horizon=card["train_config"]["eval_horizon"])
    assert _mean_rms_on(name, selection) == pytest.approx(row[f"rms_{scenario}"], rel=1e-4)


@pytest.mark.parametrize("name", EXPORTS)
def test_export_held_out_figures_reproduce_on_two_of_its_seeds(name):
    from auv_formation_env.agents.mlp_policy import evaluate_export

    held_out = _export_card(name).get("extras", {}).get("held_out")
    if held_out is None:
        pytest.skip(f"{name}'s card has no held-out evaluation")
    seeds = held_out["seeds"]
    board = {x for v in leaderboard_seeds().values() for x in v}
    assert not set(seeds) & (board | set(_export_card(name)["selection_seeds"]))
    stored = dict(zip(seeds, held_out["returns_per_seed"]["export"], strict=True))
    picked = [seeds[0], seeds[-1]]
    got = evaluate_export(agents.load(name), picked, compare=())["returns_per_seed"]["export"]
    for seed, value in zip(picked, got, strict=True):
        assert value == pytest.approx(stored[seed], abs=RETURN_TOL), f"{name}: seed {seed}"
