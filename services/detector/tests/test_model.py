"""The model builds as the paper describes it, pools like roi_align, and checkpoints round-trip."""

import pytest
import torch
from torchvision.ops import roi_align

from grasp_detector.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from grasp_detector.model import MatmulRoIAlign, ModelConfig, build_model, fuse_for_inference


def test_matmul_roi_align_equals_torchvision():
    torch.manual_seed(0)
    feat = torch.randn(2, 8, 28, 28)
    props = [
        torch.tensor([[10.0, 12.0, 50.0, 60.0], [-20.0, 0.0, 40.0, 30.0], [3.0, 4.0, 5.0, 6.0]]),
        torch.tensor([[100.0, 30.0, 140.0, 44.0], [200.0, -5.0, 240.0, 30.0]]),
    ]
    ours = MatmulRoIAlign(7, 2)({"0": feat}, props, [(224, 224)] * 2)
    rois = torch.cat(
        [torch.cat([torch.full((len(p), 1), float(i)), p], 1) for i, p in enumerate(props)]
    )
    ref = roi_align(feat, rois, 7, spatial_scale=1 / 8, sampling_ratio=2, aligned=True)
    assert ours.shape == ref.shape == (5, 8, 7, 7)
    assert torch.allclose(ours, ref, atol=1e-4)


def test_matmul_roi_align_gradient_matches():
    feat = torch.randn(1, 4, 28, 28, requires_grad=True)
    boxes = [torch.tensor([[20.0, 30.0, 90.0, 80.0]])]
    MatmulRoIAlign()({"0": feat}, boxes, [(224, 224)]).sum().backward()
    g_ours = feat.grad.clone()
    feat.grad = None
    rois = torch.tensor([[0.0, 20.0, 30.0, 90.0, 80.0]])
    roi_align(feat, rois, 7, 1 / 8, 2, aligned=True).sum().backward()
    assert torch.allclose(g_ours, feat.grad, atol=1e-4)


def test_compact_model_trains_and_infers():
    torch.manual_seed(0)
    model = build_model("compact")
    assert model.roi_heads.box_predictor.cls_score.out_features == 4  # 3 objects + background
    images = [torch.rand(3, 224, 224) for _ in range(2)]
    targets = [
        {"boxes": torch.tensor([[10.0, 20.0, 60.0, 70.0]]), "labels": torch.tensor([1])},
        {"boxes": torch.tensor([[100.0, 100.0, 140.0, 160.0]]), "labels": torch.tensor([3])},
    ]
    losses = model(images, targets)
    assert set(losses) == {"loss_classifier", "loss_box_reg", "loss_objectness", "loss_rpn_box_reg"}
    sum(losses.values()).backward()
    model.eval()
    with torch.inference_mode():
        out = model(images[:1])[0]
    assert set(out) == {"boxes", "labels", "scores"}


def test_fused_model_gives_the_same_detections():
    torch.manual_seed(1)
    model = build_model("compact").eval()
    for m in model.modules():  # non-trivial BN statistics
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.1, 0.1)
            m.running_var.uniform_(0.5, 2.0)
    x = [torch.rand(3, 224, 224)]
    with torch.inference_mode():
        feats = model.backbone(x[0][None])
        fused = fuse_for_inference(model).backbone(x[0][None])
    assert torch.allclose(feats, fused, atol=1e-4)


def test_vgg16_variant_is_the_papers():
    model = build_model("vgg16")
    convs = [m for m in model.backbone.modules() if isinstance(m, torch.nn.Conv2d)]
    assert len(convs) == 13 and model.backbone.out_channels == 512
    assert model.roi_heads.box_head.fc7.out_features == 1024


def test_checkpoint_round_trip(tmp_path):
    torch.manual_seed(0)
    cfg = ModelConfig()
    model = build_model("compact", cfg)
    path = tmp_path / "d.pt"
    model_id = save_checkpoint(path, model, cfg, args={"lr": 1.0}, epoch=3)
    loaded = load_checkpoint(path)
    assert loaded.model_id == model_id and model_id.startswith("faster-rcnn-compact-")
    assert loaded.meta["args"] == {"lr": 1.0} and loaded.meta["epoch"] == 3
    for a, b in zip(model.state_dict().values(), loaded.model.state_dict().values(), strict=True):
        assert torch.equal(a, b)


def test_bad_checkpoints_are_refused(tmp_path):
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable"):
        load_checkpoint(junk)
    torch.save({"model": {}}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="not a grasp-detector checkpoint"):
        load_checkpoint(tmp_path / "other.pt")


def test_hard_negatives_join_the_sampled_rois_as_background():
    torch.manual_seed(0)
    model = build_model("compact")
    heads = model.roi_heads
    heads.hard_negative_copies = 4
    proposals = [torch.tensor([[0.0, 0.0, 30.0, 30.0], [50.0, 50.0, 90.0, 90.0]])]
    targets = [
        {
            "boxes": torch.tensor([[50.0, 50.0, 90.0, 90.0]]),
            "labels": torch.tensor([2]),
            "hard_negatives": torch.tensor(
                [[150.0, 150.0, 190.0, 180.0], [52.0, 50.0, 90.0, 92.0]]
            ),
        }
    ]
    props, _, labels, regression = heads.select_training_samples(proposals, targets)
    hard = props[0][-4:]
    assert torch.allclose(hard[0], targets[0]["hard_negatives"][0])  # the box itself first
    assert torch.all(labels[0][-4:] == 0) and regression[0].shape == (len(props[0]), 4)
    # the second "hard negative" overlaps the real object: none of its copies is added
    assert len(props[0]) == len(proposals[0]) + 1 + 4
