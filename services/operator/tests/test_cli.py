import numpy as np
import pytest

from grasp_bus.messages import Detection
from grasp_operator.cli import build_parser
from grasp_operator.draw import annotate


def test_pick_flags():
    args = build_parser().parse_args(
        ["--json", "pick", "toroid", "--gripper", "three", "--no-place"]
    )
    assert args.object == "toroid" and args.gripper == "three" and args.no_place and args.json


def test_unknown_object_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args(["pick", "banana"])
    assert e.value.code == 2 and "invalid choice: 'banana'" in capsys.readouterr().err


def test_annotate_draws_boxes_and_the_angle():
    rgb = np.full((224, 224, 3), 128, np.uint8)
    det = Detection(label="parallelepiped", score=0.98, box=[50.0, 60.0, 90.0, 80.0])
    img = annotate(rgb, [det], angle_deg=30.0)
    assert img.shape == (672, 672, 3)
    assert (img != 128).any(axis=2).sum() > 500  # box, label and axis were drawn
    assert np.array_equal(annotate(rgb, []), np.full((672, 672, 3), 128, np.uint8))


def test_json_flag_before_or_after_the_command():
    p = build_parser()
    assert p.parse_args(["--json", "status"]).json is True
    assert p.parse_args(["bench", "pick", "--json"]).json is True
    assert p.parse_args(["pick", "toroid"]).json is False
