"""Grasp physics self-check: one ground-truth pick per object x gripper case must succeed."""

from __future__ import annotations

import json

import pytest

from grasp_sim import selfcheck
from grasp_sim.world import GRIPPERS, OBJECT_CLASSES, World


@pytest.fixture(scope="module")
def world() -> World:
    return World()


@pytest.mark.parametrize("gripper", GRIPPERS)
@pytest.mark.parametrize("obj", OBJECT_CLASSES)
def test_episode_succeeds(world: World, obj: str, gripper: str) -> None:
    ci = OBJECT_CLASSES.index(obj) * len(GRIPPERS) + GRIPPERS.index(gripper)
    result = selfcheck.run_episode(world, selfcheck.episode_seed(7, ci, 0), obj, gripper)
    assert result["success"], result
    assert result["held"] == obj
    assert result["rise"] >= selfcheck.SUCCESS_RISE
    assert result["warnings"] == {}


def test_cli_json(capsys: pytest.CaptureFixture[str]) -> None:
    rc = selfcheck.main(["--episodes-per-case", "1", "--seed", "2", "--json", "--no-progress"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert out["episodes"] == 6
    assert set(out["by_case"]) == {f"{o}/{g}" for o in OBJECT_CLASSES for g in GRIPPERS}
    assert out["success_rate"] == 1.0
    assert out["realtime_factor"] > 0
