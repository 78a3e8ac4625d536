"""The shipped checkpoint cards: their stored figures reproduce, and their seeds are honest.

Each card ``agents/checkpoints/<name>.json`` stores the per-seed episode returns of its checkpoint on the
card seeds. Two of those seeds are re-evaluated here with the same tooling (``agents.evaluate``) and must
give the stored figures to a tolerance far below what a behaviour change (another observation layout,
another action scale, another reward) produces. The seeds that selected the checkpoint, the ones the card
reports and the leaderboard's must be three disjoint sets.
"""

from __future__ import annotations

import json

import pytest

pytest.importorskip("stable_baselines3")
torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from auv_formation_env.agents.evaluate import DEFAULT_EVAL_SEEDS, evaluate_checkpoint  # noqa: E402
from auv_formation_env.agents.make_checkpoints import CARD_SEEDS, leaderboard_seeds, report_seeds, selection_seeds  # noqa: E402
from auv_formation_env.agents.sb3_policy import env_config_from_meta, load_model  # noqa: E402

from auv_formation_env import agents  # noqa: E402

CARDS = agents.available()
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
