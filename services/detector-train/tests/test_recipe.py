"""The committed recipe names every served checkpoint as it was made; its replay runs in order.

The replay test runs a scaled recipe (a few images, seconds of training) through the real
commands, one process per step, as a full replay would.
"""

import json
import os
import sys
from pathlib import Path

import pytest

from grasp_detector.checkpoint import load_checkpoint, load_verifier, read_state
from grasp_detector_train.recipe import RECIPE, Recipe, RecipeError, load, main, sha256

os.environ.setdefault("MUJOCO_GL", "egl")


def _network_steps(recipe: Recipe) -> dict[str, dict]:
    return {s["install"]: s for s in recipe.steps if s.get("install")}


def test_the_recipe_names_every_served_checkpoint_and_its_model_id():
    recipe = load(RECIPE)
    served = sorted(p.name for p in recipe.weights.glob("*.pt"))
    steps = _network_steps(recipe)
    assert sorted(steps) == served == ["detector.pt", "verifier.pt", "verifier2.pt"]
    ids = [read_state(recipe.weights / f)["model_id"] for f in served]
    assert ids == [steps[f]["served_model_id"] for f in served]
    assert recipe.meta["served"] == "+".join(ids)
    minutes = sum(s["minutes"] for s in steps.values())
    assert minutes <= recipe.meta["budget_minutes"]


def test_the_recipe_states_the_flags_and_data_each_checkpoint_recorded():
    recipe = load(RECIPE)
    steps = _network_steps(recipe)
    det = steps["detector.pt"]
    args = load_checkpoint(recipe.weights / "detector.pt").meta["args"]
    assert args["data"] == [f"data/{d}" for d in det["data"]]
    assert args["data_seeds"] == [recipe.by_name[d]["seed"] for d in det["data"]]
    for key, value in {k: det[k] for k in ("minutes", "seed", "threads")}.items():
        assert args[key] == value, key
    for key, value in det["flags"].items():
        assert args[key] == value, key
    for name in ("verifier.pt", "verifier2.pt"):
        step = steps[name]
        vargs = load_verifier(recipe.weights / name).meta["args"]
        assert vargs["data"] == [f"data/{d}" for d in step["data"]]
        assert vargs["val"] == f"data/{step['val']}"
        for key, value in {k: step[k] for k in ("minutes", "seed", "threads")}.items():
            assert vargs[key] == value, (name, key)
        for key, value in step["flags"].items():
            assert vargs[key] == value, (name, key)


def test_the_recipes_inputs_are_committed_and_are_the_checkpoints_it_names():
    recipe = load(RECIPE)
    inputs = [s for s in recipe.steps if s["kind"] == "input"]
    assert {s["name"] for s in inputs} == {"c476b373", "870cc8b7", "0d1932ea"}
    for s in inputs:
        path = recipe.path.parent / s["path"]
        assert sha256(path) == s["sha256"]
        assert read_state(path)["model_id"] == s["model_id"]
    mined = {s["subset"] for s in recipe.steps if s["kind"] == "mine" and s.get("subset")}
    assert mined == {"m53", "m55"}  # the verifiers' mined subsets come from the recipe itself


def _tiny_recipe(tmp_path: Path) -> Path:
    """A scaled recipe: two small datasets, one mined by the recipe's own (weak) detector."""
    from grasp_detector.model import DEFAULT_WEIGHTS
    from grasp_detector.verifier import DEFAULT_VERIFIER

    (tmp_path / "served").mkdir()
    text = f"""
[recipe]
served = "tiny"
weights = "{tmp_path / "served"}"
budget_minutes = 1.0

[[step]]
kind = "input"
name = "det"
path = "{DEFAULT_WEIGHTS}"
sha256 = "{sha256(DEFAULT_WEIGHTS)}"

[[step]]
kind = "input"
name = "ver"
path = "{DEFAULT_VERIFIER}"
sha256 = "{sha256(DEFAULT_VERIFIER)}"

[[step]]
kind = "dataset"
name = "a"
n = 6
test = 2
seed = 7
distractor_p = 1.0
max_distractors = 2
hard_p = 0.0

[[step]]
kind = "dataset"
name = "b"
n = 4
test = 0
seed = 8
distractor_p = 1.0
max_distractors = 2
hard_p = 0.0

[[step]]
kind = "detector"
name = "detector"
install = "detector.pt"
minutes = 0.02
seed = 0
threads = 1
data = ["a"]
flags = {{ epochs = 1, batch_size = 2, false_negatives = true }}

[[step]]
kind = "mine"
name = "mine-b"
data = ["b"]
weights = "detector"
verifier = "ver"
min_score = 0.05
threads = 1
subset = "mb"

[[step]]
kind = "verifier"
name = "verifier"
install = "verifier.pt"
minutes = 0.02
seed = 0
threads = 1
data = ["a", "mb"]
val = "a"
flags = {{ metric = 0.075, box_channel = true }}
"""
    path = tmp_path / "recipe.toml"
    path.write_text(text)
    return path


def test_a_scaled_recipe_replays_in_order_skips_what_is_done_and_installs_only_when_asked(
    tmp_path, capsys
):
    recipe, out = _tiny_recipe(tmp_path), tmp_path / "replay"
    served = tmp_path / "served"
    assert main(["replay", "--recipe", str(recipe), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert printed.index("grasp_detector_train.train") < printed.index("grasp_detector_train.mine")
    assert printed.index("--subset") < printed.index("verifier_train")
    for f in ("models/detector.pt", "models/verifier.pt", "data/mb/train.json"):
        assert (out / f).is_file(), f
    assert load_verifier(out / "models" / "verifier.pt").metric == 0.075
    mined = json.loads((out / "data" / "b" / "train.json").read_text())
    assert mined["info"]["false_boxes"]["by"].startswith("faster-rcnn-compact-")
    assert json.loads((out / "data" / "mb" / "summary.json").read_text())["images"] > 0
    assert list(served.iterdir()) == []  # nothing lands in the served folder unasked

    # a second replay runs nothing and then installs what the recipe names
    assert main(["replay", "--recipe", str(recipe), "--out", str(out), "--install"]) == 0
    printed = capsys.readouterr().out
    assert printed.count("skip ") == 5
    assert not any(ln.startswith(sys.executable) for ln in printed.splitlines())
    assert sorted(p.name for p in served.iterdir()) == ["detector.pt", "verifier.pt"]
    assert sha256(served / "detector.pt") == sha256(out / "models" / "detector.pt")

    # a dataset made again invalidates what read it, and only that
    (out / ".recipe" / "b.json").unlink()
    (out / "data" / "b" / "summary.json").unlink()
    assert main(["replay", "--recipe", str(recipe), "--out", str(out), "--dry-run"]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if not ln.startswith("# input")]
    # a, the detector (it read only a) done; b, its mining and the verifier (read mb) again
    assert [ln.startswith("# done") for ln in lines] == [True, False, True, False, False]


def test_a_replay_refuses_a_changed_input_and_an_out_inside_the_served_weights(tmp_path, capsys):
    recipe = _tiny_recipe(tmp_path)
    with pytest.raises(SystemExit):
        main(["replay", "--recipe", str(recipe), "--out", str(tmp_path / "served" / "x")])
    assert "inside the served weights" in capsys.readouterr().err
    bad = recipe.read_text().split('sha256 = "', 1)
    recipe.write_text(bad[0] + 'sha256 = "0' + bad[1][1:])
    assert main(["replay", "--recipe", str(recipe), "--out", str(tmp_path / "r")]) == 2
    assert "is not the recorded checkpoint" in capsys.readouterr().err
    with pytest.raises(RecipeError, match="reads dataset 'zz' before any step makes it"):
        recipe.write_text(recipe.read_text().replace('data = ["a"]', 'data = ["zz"]'))
        load(recipe)
