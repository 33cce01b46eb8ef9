r"""Replay the served detector's recipe (recipe.toml): datasets, mining, the three networks.

    python -m grasp_detector_train.recipe replay --out out/replay --dry-run   # the commands
    python -m grasp_detector_train.recipe replay --out out/replay             # run them
    python -m grasp_detector_train.recipe replay --out out/replay --install   # then serve them

Why one file: the served weights took nine rounds of datasets, mining and training, each
written down in prose; the recipe states every step once, with its seeds and budgets, so a
newcomer can remake (and the card can cite) exactly what is served.

Each step runs as its own process, in order. A step whose outputs exist and whose stamp
(DIR/.recipe/NAME.json: the step as run and the stamps of the steps it read) matches is
skipped, so an interrupted replay goes on where it stopped. Outputs stay under ``--out``
(DIR/data/NAME, DIR/models/NAME.pt, DIR/runs/NAME); only ``--install`` copies the networks
over the served weights, named by each step's ``install``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shlex
import shutil
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

PACKAGE_ROOT = Path(__file__).resolve().parents[1]  # services/detector-train
RECIPE = PACKAGE_ROOT / "recipe.toml"
REPO_ROOT = PACKAGE_ROOT.parents[1]
KINDS = ("input", "dataset", "mine", "detector", "verifier")
DATASET_FIELDS = ("n", "test", "seed", "distractor_p", "max_distractors", "hard_p")


class RecipeError(ValueError):
    """The recipe names something it does not define, or an input does not match."""


@dataclass
class Recipe:
    """A parsed recipe: its steps in order and where its relative paths start."""

    path: Path
    meta: dict
    seeds: dict
    steps: list[dict]
    by_name: dict[str, dict] = field(default_factory=dict)

    @property
    def weights(self) -> Path:
        """The served weights folder (``[recipe] weights``, from the repository root)."""
        w = Path(self.meta["weights"])
        return w if w.is_absolute() else REPO_ROOT / w


def load(path: Path = RECIPE) -> Recipe:
    """Read and check a recipe: known kinds, unique names, every reference defined before use."""
    raw = tomllib.loads(Path(path).read_text())
    recipe = Recipe(Path(path).resolve(), raw.get("recipe", {}), raw.get("seeds", {}), [])
    data: set[str] = set()
    for step in raw.get("step", []):
        name, kind = step.get("name"), step.get("kind")
        if kind not in KINDS:
            raise RecipeError(f"step {name!r}: kind {kind!r} is not one of {', '.join(KINDS)}")
        if not name or name in recipe.by_name:
            raise RecipeError(f"step {name!r}: every step needs a name of its own")
        for d in [*step.get("data", []), *([step["val"]] if "val" in step else [])]:
            if d not in data:
                raise RecipeError(f"step {name!r} reads dataset {d!r} before any step makes it")
        for ref in ("weights", "verifier"):
            if kind == "mine" and recipe.by_name.get(step.get(ref), {}).get("kind") not in (
                "input",
                "detector" if ref == "weights" else "verifier",
            ):
                raise RecipeError(
                    f"step {name!r}: {ref} {step.get(ref)!r} names no earlier network"
                )
        if kind == "dataset":
            data.add(name)
        if step.get("subset"):
            data.add(step["subset"])
        recipe.steps.append(step)
        recipe.by_name[name] = step
    return recipe


def network_path(recipe: Recipe, name: str, out: Path) -> Path:
    """Where the network that step ``name`` makes (or an input) is."""
    step = recipe.by_name[name]
    if step["kind"] == "input":
        return recipe.path.parent / step["path"]
    return out / "models" / f"{name}.pt"


def _flags(flags: dict) -> list[str]:
    out: list[str] = []
    for key, value in flags.items():
        flag = "--" + key.replace("_", "-")
        if value is True:
            out.append(flag)
        elif value is not False:
            out += [flag, str(value)]
    return out


def _data_flags(names: list[str], out: Path) -> list[str]:
    return [a for d in names for a in ("--data", str(out / "data" / d))]


def command(recipe: Recipe, step: dict, out: Path) -> list[str]:
    """The argv (after the Python executable) that runs ``step`` with outputs under ``out``."""
    kind, name = step["kind"], step["name"]
    if kind == "dataset":
        argv = ["-m", "grasp_sim.dataset", "detection"]
        argv += _flags({k: step[k] for k in DATASET_FIELDS})
        if step.get("hard_cases"):
            argv += ["--hard-cases", ",".join(step["hard_cases"])]
        return [*argv, "--out", str(out / "data" / name), "--no-progress"]
    if kind == "mine":
        argv = ["-m", "grasp_detector_train.mine", *_data_flags(step["data"], out)]
        argv += ["--weights", str(network_path(recipe, step["weights"], out))]
        argv += ["--verifier", str(network_path(recipe, step["verifier"], out))]
        argv += _flags({"min_score": step["min_score"], "threads": step["threads"]})
        if step.get("subset"):
            argv += ["--subset", str(out / "data" / step["subset"])]
        return [*argv, "--no-progress"]
    common = {k: step[k] for k in ("minutes", "seed", "threads")} | step.get("flags", {})
    model = str(out / "models" / f"{name}.pt")
    if kind == "detector":
        argv = ["-m", "grasp_detector_train.train", *_data_flags(step["data"], out)]
        argv += _flags(common) + ["--out", str(out / "runs" / name), "--export", model]
        return [*argv, "--no-progress"]
    if kind == "verifier":
        argv = ["-m", "grasp_detector_train.verifier_train", "train"]
        argv += _data_flags(step["data"], out) + ["--val", str(out / "data" / step["val"])]
        return [*argv, *_flags(common), "--out", model, "--no-progress"]
    raise RecipeError(f"step {name!r}: an {kind} step runs nothing")


def outputs(recipe: Recipe, step: dict, out: Path) -> list[Path]:
    """The files whose presence says the step has run (with its stamp)."""
    kind = step["kind"]
    if kind == "dataset":
        return [out / "data" / step["name"] / "summary.json"]
    if kind == "mine":
        mined = [out / "data" / d / "train.json" for d in step["data"]]
        subset = [out / "data" / step["subset"] / "train.json"] if step.get("subset") else []
        return mined + subset
    if kind == "input":
        return [network_path(recipe, step["name"], out)]
    return [out / "models" / f"{step['name']}.pt"]


def sha256(path: Path) -> str:
    """The file's SHA-256, hex."""
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def check_input(recipe: Recipe, step: dict) -> None:
    """RecipeError unless the committed input exists with the recorded hash."""
    path = network_path(recipe, step["name"], Path("."))
    if not path.is_file():
        raise RecipeError(
            f"input {step['name']!r}: {path} is missing (git show {step.get('from_git')})"
        )
    if sha256(path) != step["sha256"]:
        raise RecipeError(f"input {step['name']!r}: {path} is not the recorded checkpoint (sha256)")


class Replay:
    """Runs a recipe's steps in order under ``out``, skipping the ones already done."""

    def __init__(self, recipe: Recipe, out: Path, python: str = sys.executable) -> None:
        self.recipe, self.out, self.python = recipe, out, python
        self.stamps: dict[str, str] = {}  # step name -> its stamp's digest
        self.writer: dict[str, str] = {}  # dataset or network name -> the step that last wrote it

    def reads(self, step: dict) -> list[str]:
        """The steps whose outputs ``step`` reads (the last writer of each dataset it reads)."""
        names = [*step.get("data", []), *([step["val"]] if "val" in step else [])]
        nets = [step[r] for r in ("weights", "verifier") if r in step]
        return sorted({self.writer[n] for n in names} | set(nets))

    def wanted(self, step: dict) -> dict:
        """What a finished step's stamp holds besides its time: itself, what it read."""
        return {"step": step, "read": {r: self.stamps[r] for r in self.reads(step)}}

    def done(self, step: dict, wanted: dict) -> dict | None:
        """The stamp that says ``step`` is done as ``wanted`` with its outputs there, or None.

        A dataset folder made by hand counts when its summary.json describes the same set.
        """
        if not all(p.exists() for p in outputs(self.recipe, step, self.out)):
            return None
        path = self.out / ".recipe" / f"{step['name']}.json"
        stamp = json.loads(path.read_text()) if path.is_file() else {}
        if {k: v for k, v in stamp.items() if k != "ran"} == wanted:
            return stamp
        if step["kind"] == "dataset" and _same_dataset(step, self.out / "data" / step["name"]):
            return wanted | {"ran": "found"}
        return None

    def run(self, dry_run: bool = False, log=print) -> list[str]:
        """Run (or with ``dry_run`` print) every step not done; the names of those that ran.

        A step that runs gets a new stamp (with its time), so every step that reads its
        outputs runs again too.
        """
        ran = []
        for step in self.recipe.steps:
            if step["kind"] == "input":
                check_input(self.recipe, step)
                log(f"# input {step['name']}: {network_path(self.recipe, step['name'], self.out)}")
                self._finish(step, {"sha256": step["sha256"]})
                continue
            wanted = self.wanted(step)
            argv = [self.python, *command(self.recipe, step, self.out)]
            stamp = self.done(step, wanted)
            if stamp is not None:
                log(f"# done: {shlex.join(argv)}" if dry_run else f"skip {step['name']}: done")
            else:
                log(shlex.join(argv))
                stamp = wanted | {"ran": time.strftime("%Y-%m-%dT%H:%M:%S")}
                if not dry_run:
                    subprocess.run(argv, check=True)
                    ran.append(step["name"])
            if not dry_run:
                (self.out / ".recipe").mkdir(parents=True, exist_ok=True)
                (self.out / ".recipe" / f"{step['name']}.json").write_text(json.dumps(stamp))
            self._finish(step, stamp)
        return ran

    def _finish(self, step: dict, stamp: dict) -> None:
        text = json.dumps(stamp, sort_keys=True)
        self.stamps[step["name"]] = hashlib.sha256(text.encode()).hexdigest()[:16]
        written = step.get("data", []) if step["kind"] == "mine" else [step["name"]]
        for name in [*written, *([step["subset"]] if step.get("subset") else [])]:
            self.writer[name] = step["name"]


def _same_dataset(step: dict, root: Path) -> bool:
    """Whether a dataset folder made without a stamp holds the set ``step`` describes."""
    got = json.loads((root / "summary.json").read_text())
    cases = {k for k, v in got.get("hard_cases", {}).items() if v}
    return all(got.get(k) == step[k] for k in DATASET_FIELDS) and cases <= set(
        step.get("hard_cases") or cases
    )


def install(recipe: Recipe, out: Path, weights: Path | None = None, log=print) -> list[Path]:
    """Copy each network step's model over the served file its ``install`` names."""
    dest = weights or recipe.weights
    copied = []
    for step in recipe.steps:
        if step.get("install"):
            src = out / "models" / f"{step['name']}.pt"
            if not src.is_file():
                raise RecipeError(f"nothing to install for {step['name']!r}: {src} is missing")
            shutil.copyfile(src, dest / step["install"])
            copied.append(dest / step["install"])
            log(f"installed {src} -> {dest / step['install']}")
    return copied


def _inside(path: Path, folder: Path) -> bool:
    return path.resolve().is_relative_to(folder.resolve())


def main(argv: list[str] | None = None) -> int:
    """CLI: ``replay --out DIR [--dry-run] [--install] [--recipe FILE]``."""
    p = argparse.ArgumentParser(
        prog="python -m grasp_detector_train.recipe", description=__doc__.split("\n\n")[0]
    )
    sub = p.add_subparsers(dest="what", required=True)
    r = sub.add_parser("replay", help="run the recipe's steps in order (skipping what is done)")
    r.add_argument("--out", type=Path, required=True, help="datasets, runs and models go here")
    r.add_argument("--recipe", type=Path, default=RECIPE)
    r.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    r.add_argument(
        "--install",
        action="store_true",
        help="then copy the networks over the served weights (the recipe's `install` names)",
    )
    args = p.parse_args(argv)
    try:
        recipe = load(args.recipe)
        if _inside(args.out, recipe.weights):
            p.error(f"--out {args.out} lies inside the served weights {recipe.weights}")
        replay = Replay(recipe, args.out.resolve())
        replay.run(args.dry_run)
        if args.install and not args.dry_run:
            install(recipe, args.out)
            print(
                "the card is now stale: evaluate the new weights and run grasp_detector_train.card"
            )
    except (RecipeError, OSError) as err:
        print(f"grasp_detector_train.recipe: {err}", file=sys.stderr)
        return 2
    except subprocess.CalledProcessError as err:
        print(f"grasp_detector_train.recipe: a step failed (exit {err.returncode}): "
              f"{shlex.join(err.cmd)}", file=sys.stderr)  # fmt: skip
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
