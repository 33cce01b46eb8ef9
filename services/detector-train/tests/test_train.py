"""The Faster R-CNN and the crop verifiers train by their own commands (smoke scale)."""

import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")


def test_train_command_makes_a_detector_and_exports_only_it(tmp_path, capsys):
    """--export copies the checkpoint alone: no verifier or card lands beside it."""
    from grasp_detector.detect import make_detector
    from grasp_detector_train.train import main
    from grasp_sim.dataset import make_detection

    data = tmp_path / "data"
    make_detection(12, 4, seed=3, out=data, progress=False, distractor_p=1.0)
    export = tmp_path / "pkg" / "detector.pt"
    rc = main(
        [
            "--data", str(data), "--epochs", "1", "--batch-size", "4", "--threads", "1",
            "--out", str(tmp_path / "run"), "--export", str(export), "--no-progress",
        ]
    )  # fmt: skip
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert sorted(p.name for p in export.parent.iterdir()) == ["detector.pt"]
    assert (tmp_path / "run" / "RUN.md").is_file()
    det = make_detector("faster-rcnn", export, verifier="none")
    assert det.model_id == f"{summary['model_id']}+flips"
    import numpy as np

    assert isinstance(det.detect(np.zeros((224, 224, 3), np.uint8)), list)
    # the run folder's last.pt (optimizer, rng state, args) resumes under weights_only=True
    run = tmp_path / "run"
    rc = main(
        [
            "--data", str(data), "--epochs", "2", "--batch-size", "4", "--threads", "1",
            "--out", str(run), "--resume", str(run / "last.pt"), "--no-progress",
        ]
    )  # fmt: skip
    assert rc == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["epochs_run"] == 2


def test_shadow_negatives_join_the_detectors_hard_negatives(tmp_path):
    import numpy as np

    from grasp_detector_train.engine import load_split
    from grasp_detector_train.train import with_record_negatives
    from grasp_sim.dataset import make_detection

    make_detection(6, 0, seed=41, out=tmp_path, progress=False, hard_p=1.0,
                   hard_cases=("arm_shadow",))  # fmt: skip
    data = load_split(tmp_path, "train")
    hard = with_record_negatives(data)
    shadows = [len(r["shadow_boxes"]) for r in data.records]
    assert sum(shadows) > 0  # the gripper's shadow is in these views
    for h, u, n, r in zip(hard, data.hard, shadows, data.records, strict=True):
        assert len(h) == len(u) + n
        np.testing.assert_allclose(h[len(u) :], np.array(r["shadow_boxes"]).reshape(-1, 4), 1e-5)


def test_bf16_trains_both_networks_and_keeps_float32_weights(tmp_path, capsys):
    """--bf16 autocasts the forward passes only: the saved weights are float32 and serve."""
    import numpy as np
    import torch

    from grasp_detector.checkpoint import load_checkpoint, load_verifier
    from grasp_detector_train import verifier_train
    from grasp_detector_train.train import main
    from grasp_sim.dataset import make_detection

    data = tmp_path / "data"
    make_detection(8, 4, seed=5, out=data, progress=False, distractor_p=1.0)
    run = tmp_path / "run"
    rc = main(
        [
            "--data", str(data), "--epochs", "1", "--batch-size", "4", "--threads", "1",
            "--out", str(run), "--no-progress", "--bf16",
        ]
    )  # fmt: skip
    assert rc == 0
    json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    vargs = ["train", "--data", str(data), "--val", str(data), "--minutes", "0.03", "--bf16",
             "--threads", "1", "--no-progress", "--out", str(run / "verifier.pt")]  # fmt: skip
    assert verifier_train.main(vargs) == 0
    det = load_checkpoint(run / "final.pt")
    assert det.meta["args"]["bf16"] is True
    params = list(det.model.parameters())
    assert all(p.dtype == torch.float32 and torch.isfinite(p).all() for p in params)
    ver = load_verifier(run / "verifier.pt")
    probs = ver.probabilities(np.zeros((224, 224, 3), np.uint8), np.array([[10, 10, 60, 60]]))
    assert probs.shape == (1, 5) and np.isclose(probs.sum(), 1.0, atol=1e-4)


def test_metric_verifier_trains_on_camera_heights_and_needs_one_to_serve(tmp_path, capsys):
    """--metric: crops at least a fixed number of metres wide, scaled by each image's recorded
    camera height; the checkpoint records the window and refuses to guess a missing height."""
    import numpy as np
    import pytest

    from grasp_detector.checkpoint import load_verifier
    from grasp_detector.verifier import metric_side
    from grasp_detector_train.verifier_train import main
    from grasp_sim.camera import record_camera
    from grasp_sim.dataset import make_detection

    data = tmp_path / "data"
    make_detection(6, 3, seed=13, out=data, progress=False, distractor_p=1.0)
    out = tmp_path / "v.pt"
    args = ["train", "--data", str(data), "--val", str(data), "--minutes", "0.03",
            "--threads", "1", "--metric", "0.075", "--no-progress", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["steps"] >= 1
    ver = load_verifier(out)
    assert ver.metric == 0.075 and ver.meta["args"]["metric"] == 0.075
    rgb = np.zeros((224, 224, 3), np.uint8)
    box = np.array([[100, 100, 120, 120]], np.float32)
    with pytest.raises(ValueError, match="needs the image's camera"):
        ver.probabilities(rgb, box)
    cam = record_camera(json.loads((data / "train.json").read_text())["images"][0])
    assert ver.probabilities(rgb, box, camera=cam).shape == (1, 5)
    # at 0.35 m the window is wider than 1.3 x a 20 px box: the crop is metric
    assert metric_side(0.35, 0.075, cam.fx) > 1.3 * 20
    # a dataset made before camera_height was recorded cannot train one, and says so
    for split in ("train", "test"):
        js = json.loads((data / f"{split}.json").read_text())
        for r in js["images"]:
            r.pop("camera_height")
            r.pop("camera")
        (data / f"{split}.json").write_text(json.dumps(js))
    with pytest.raises(SystemExit, match="has no camera_height: --metric needs"):
        main(args)
