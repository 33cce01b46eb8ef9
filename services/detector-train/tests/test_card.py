"""The committed model card is the one the recipe, the checkpoints and the evaluation make."""

import json

from grasp_detector_train.card import EVALUATION, main
from grasp_detector_train.recipe import RECIPE, load


def test_the_committed_card_equals_the_generated_one(capsys):
    assert main(["--check"]) == 0, capsys.readouterr().err


def test_the_evaluation_is_of_the_served_models_on_a_seed_used_for_nothing_else():
    recipe = load(RECIPE)
    ev = json.loads((recipe.weights / EVALUATION).read_text())
    assert ev["model"] == recipe.meta["served"] + "+flips"
    seed = ev["seed"]
    assert seed in recipe.seeds["evaluation"]
    others = {s for k, v in recipe.seeds.items() if k != "evaluation" for s in v}
    sets = {seed, seed + 1, *range(seed + 10, seed + 10 + len(ev["hard_cases"]))}
    assert not sets & others
    assert recipe.seeds["evaluation"].count(seed) == 1


def test_a_stale_card_is_reported(tmp_path, capsys):
    stale = tmp_path / "MODEL_CARD.md"
    stale.write_text("# an old card\n")
    assert main(["--check", "--out", str(stale)]) == 1
    assert "is stale" in capsys.readouterr().err
