import argparse

import numpy as np
import pytest

from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import Detection
from grasp_operator import bench
from grasp_operator.acquire import FINE_TUNE_LR, AcquireOptions, RetrainOptions
from grasp_operator.bench.faults import FaultOptions
from grasp_operator.bench.pick import PickBenchOptions
from grasp_operator.cli import COMMANDS, _main, build_parser
from grasp_operator.console.bridge import _options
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


def test_every_subcommand_has_one_row_in_the_command_table():
    p = build_parser()
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    assert set(sub.choices) == set(COMMANDS)


def test_typed_options_refuse_bad_values_by_name():
    with pytest.raises(ValueError, match="test must lie in"):
        AcquireOptions(n=5, test=6)
    with pytest.raises(ValueError, match="input 'depth' not one of rgb, binary"):
        RetrainOptions(data=["d"], input="depth")
    with pytest.raises(ValueError, match="at least one acquired dataset"):
        RetrainOptions(data=[])
    assert RetrainOptions(data=["d"]).lr == FINE_TUNE_LR


def test_the_console_turns_a_bad_option_into_a_bad_request():
    with pytest.raises(BusError) as e:
        _options(AcquireOptions, n=0)
    assert e.value.code == ErrorCode.BAD_REQUEST and "n must be at least 1" in e.value.message


def test_a_bad_option_is_a_usage_error_before_the_bus_is_tried(capsys):
    # no router anywhere: the options are refused first, at once, with exit code 2
    assert _main(["-e", "tcp/127.0.0.1:1", "acquire", "--n", "3", "--test", "4"]) == 2
    assert "test must lie in [0, n=3], got 4" in capsys.readouterr().err


def test_bench_flags_become_typed_options():
    p = build_parser()
    opts = bench.options(p.parse_args(["bench", "faults", "--targets", "sim,router"]))
    assert isinstance(opts, FaultOptions) and opts.targets == ["sim", "router"]
    assert opts.signals == ["KILL", "STOP"] and opts.netns
    opts = bench.options(p.parse_args(["-e", "tcp/h:1", "bench", "pick", "--no-progress"]))
    assert isinstance(opts, PickBenchOptions) and opts.connect == ["tcp/h:1"]
    assert not opts.progress_bar
    with pytest.raises(ValueError, match="signals \\['HUP'\\]: choose among KILL, STOP"):
        FaultOptions(signals=["HUP"])
