"""Faster R-CNN as the paper describes it: backbone, RPN with anchors, RoI pooling, FC heads.

Built on torchvision's FasterRCNN. ``compact`` (the default) is a small from-scratch backbone
sized for real time on a CPU at the sim's native frame size (FRAME_SIZE, 224x224): conv/BN/ReLU stages to stride 8
with stride-16 context added back, a light RPN head, anchors matched to the 15-80 px objects
of the gripper camera, few proposals at test time. ``vgg16`` is the paper's variant (VGG16
conv layers to conv5_3, stride 16, 512 channels, the original Faster R-CNN head sizes).
Nothing is pretrained: no weights can be downloaded here. Checkpoints are written and read
by grasp_detector.checkpoint.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.nn import functional as F
from torchvision.models.detection import FasterRCNN
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead
from torchvision.models.detection.roi_heads import RoIHeads
from torchvision.models.detection.transform import GeneralizedRCNNTransform
from torchvision.ops import MultiScaleRoIAlign, box_iou

from grasp_bus.messages import FRAME_SIZE, OBJECT_NAMES

CLASSES = OBJECT_NAMES  # label i+1; 0 is background
BACKBONES = ("compact", "vgg16")
IMAGE_SIZE = FRAME_SIZE  # the networks' native input: the sim's frames (the contract's)
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
DEFAULT_WEIGHTS = WEIGHTS_DIR / "detector.pt"


def _cbr(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride, 1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class CompactBackbone(nn.Module):
    """Conv/BN/ReLU stages to stride 8, with a stride-16 stage upsampled and added back.

    Stride 8 keeps 15 px objects several cells wide for the RoI pooling; the stride-16 stage
    gives the receptive field of the largest (80 px) objects at little cost.
    """

    def __init__(
        self, widths: tuple[int, int, int, int] = (16, 32, 64, 128), out_channels: int = 64
    ):
        super().__init__()
        w1, w2, w3, w4 = widths
        self.stem = nn.Sequential(_cbr(3, w1, 2), _cbr(w1, w2, 2), _cbr(w2, w2))  # stride 4
        self.stage8 = nn.Sequential(_cbr(w2, w3, 2), _cbr(w3, w3))  # stride 8
        self.stage16 = nn.Sequential(_cbr(w3, w4, 2), _cbr(w4, w4), _cbr(w4, w4))  # stride 16
        self.lat8 = nn.Conv2d(w3, out_channels, 1)
        self.lat16 = nn.Conv2d(w4, out_channels, 1)
        self.fuse = _cbr(out_channels, out_channels)
        self.out_channels = out_channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Image batch (N, 3, H, W) -> stride-8 features (N, out_channels, H/8, W/8)."""
        c8 = self.stage8(self.stem(x))
        c16 = self.stage16(c8)
        p = self.lat8(c8) + F.interpolate(self.lat16(c16), size=c8.shape[-2:], mode="nearest")
        return self.fuse(p)


class VGG16Backbone(nn.Module):
    """VGG16's 13 conv layers (conv1_1 .. conv5_3, last max-pool dropped): stride 16, 512 ch."""

    def __init__(self) -> None:
        super().__init__()
        from torchvision.models import vgg16

        self.body = vgg16(weights=None).features[:-1]
        self.out_channels = 512

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Image batch -> conv5_3 features."""
        return self.body(x)


def _bilinear_weights(lo: torch.Tensor, hi: torch.Tensor, bins: int, samples: int, size: int):
    """(R, bins, size) weights: roi_align's bilinear taps on one axis, averaged per bin."""
    k = bins * samples
    steps = (torch.arange(k, dtype=lo.dtype, device=lo.device) + 0.5) / k
    pos = lo[:, None] + (hi - lo)[:, None] * steps  # (R, k) sample coordinates
    valid = (pos >= -1.0) & (pos <= size)  # roi_align: samples beyond one cell out are zero
    pos = pos.clamp(0, size - 1)
    grid = torch.arange(size, dtype=lo.dtype, device=lo.device)
    tent = (1 - (pos[..., None] - grid).abs()).clamp_min(0) * valid[..., None]  # (R, k, size)
    return tent.reshape(-1, bins, samples, size).mean(dim=2)


class MatmulRoIAlign(nn.Module):
    """RoIAlign (aligned, bilinear, 2x2 samples per bin) as two matrix products per image.

    Bilinear sampling is separable, so each RoI's pooled map is Wy @ F @ Wx^T with small
    dense weight matrices; the result equals torchvision.ops.roi_align(aligned=True) on one
    feature map, with the signature of MultiScaleRoIAlign. Reason: the CPU backward of
    roi_align (and of grid_sample) scatters one sample at a time and took over half of every
    training step here; matrix products run at BLAS speed both ways.
    """

    def __init__(self, output_size: int = 7, sampling_ratio: int = 2) -> None:
        super().__init__()
        self.output_size = output_size
        self.sampling_ratio = sampling_ratio

    def forward(
        self,
        features: dict[str, torch.Tensor],
        proposals: list[torch.Tensor],
        image_shapes: list[tuple[int, int]],
    ) -> torch.Tensor:
        """Pool (R, C, S, S) features for the boxes of every image, in image order."""
        feat = next(iter(features.values()))
        _, c, fh, fw = feat.shape
        scale = fh / float(max(h for h, _ in image_shapes))
        s, sr = self.output_size, self.sampling_ratio
        out = []
        for i, boxes in enumerate(proposals):
            r = boxes.shape[0]
            if r == 0:
                out.append(feat.new_zeros((0, c, s, s)))
                continue
            b = boxes.to(feat.dtype) * scale - 0.5  # aligned: pixel i's centre at coordinate i
            wx = _bilinear_weights(b[:, 0], b[:, 2], s, sr, fw)  # (R, S, W)
            wy = _bilinear_weights(b[:, 1], b[:, 3], s, sr, fh)  # (R, S, H)
            f = feat[i].permute(1, 0, 2).reshape(fh, c * fw)  # (H, C*W)
            t = (wy.reshape(r * s, fh) @ f).reshape(r, s * c, fw)  # (R, Sy*C, W)
            pooled = torch.bmm(t, wx.transpose(1, 2)).reshape(r, s, c, s)  # (R, Sy, C, Sx)
            out.append(pooled.permute(0, 2, 1, 3))
        return torch.cat(out, dim=0)


class DetectorRoIHeads(RoIHeads):
    """RoIHeads that also train on hard negatives: boxes of unknown objects, as background.

    Unknown distractor objects are what false positives come from, and among the ~100
    background RoIs sampled per image they are rare. A target may carry
    ``hard_negatives`` (N, 4): each box and ``hard_negative_copies - 1`` jittered copies are
    added to the sampled RoIs with the background label (copies overlapping a real object at
    IoU >= 0.4 are left out). Only training changes; the weights keep torchvision's layout.
    """

    hard_negative_copies = 8
    jitter = 0.1  # std of centre shift and log-scale, relative to the box size

    def select_training_samples(self, proposals, targets):  # noqa: D102 (torchvision's)
        proposals, matched_idxs, labels, regression = super().select_training_samples(
            proposals, targets
        )
        regression = list(regression)
        if self.hard_negative_copies <= 0:
            return proposals, matched_idxs, labels, regression
        for i, t in enumerate(targets):
            hard = t.get("hard_negatives")
            if hard is None or hard.numel() == 0:
                continue
            boxes = self._jittered(hard.to(proposals[i].dtype))
            if t["boxes"].numel():
                boxes = boxes[box_iou(boxes, t["boxes"].to(boxes.dtype)).max(dim=1).values < 0.4]
            n = boxes.shape[0]
            proposals[i] = torch.cat([proposals[i], boxes])
            labels[i] = torch.cat([labels[i], labels[i].new_zeros(n)])
            matched_idxs[i] = torch.cat([matched_idxs[i], matched_idxs[i].new_zeros(n)])
            regression[i] = torch.cat([regression[i], regression[i].new_zeros((n, 4))])
        return proposals, matched_idxs, labels, regression

    def _jittered(self, boxes: torch.Tensor) -> torch.Tensor:
        k = self.hard_negative_copies
        wh = (boxes[:, 2:] - boxes[:, :2]).clamp_min(1.0)
        c = (boxes[:, :2] + boxes[:, 2:]) / 2
        noise = torch.randn((k, *boxes.shape), dtype=boxes.dtype) * self.jitter
        noise[0] = 0  # the box itself
        c = c + noise[..., :2] * wh
        wh = wh * noise[..., 2:].exp()
        return torch.cat([c - wh / 2, c + wh / 2], dim=-1).reshape(-1, 4)


class NativeSizeTransform(GeneralizedRCNNTransform):
    """GeneralizedRCNNTransform that skips the resize when the image already has its size.

    The sim renders at the model's size; torchvision would still interpolate by 1.0.
    """

    def resize(
        self, image: torch.Tensor, target: dict[str, torch.Tensor] | None = None
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor] | None]:
        """Resize only images whose sides differ from min_size/max_size."""
        h, w = image.shape[-2:]
        if min(h, w) != self.min_size[-1] or max(h, w) != self.max_size:
            return super().resize(image, target)
        return image, target


class LightRPNHead(nn.Module):
    """RPN head: one 3x3 conv to ``mid`` channels, then objectness and box deltas per anchor.

    torchvision's RPNHead keeps the backbone's width in its 3x3 conv; a narrower one halves
    the head's cost on the compact backbone.
    """

    def __init__(self, in_channels: int, mid: int, num_anchors: int) -> None:
        super().__init__()
        self.conv = nn.Sequential(nn.Conv2d(in_channels, mid, 3, padding=1), nn.ReLU(inplace=True))
        self.cls_logits = nn.Conv2d(mid, num_anchors, 1)
        self.bbox_pred = nn.Conv2d(mid, num_anchors * 4, 1)
        for layer in (self.conv[0], self.cls_logits, self.bbox_pred):
            nn.init.normal_(layer.weight, std=0.01)
            nn.init.constant_(layer.bias, 0)

    def forward(self, x: list[torch.Tensor]) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Per feature level: objectness logits (N, A, H, W) and deltas (N, 4A, H, W)."""
        logits, deltas = [], []
        for f in x:
            t = self.conv(f)
            logits.append(self.cls_logits(t))
            deltas.append(self.bbox_pred(t))
        return logits, deltas


@dataclass
class ModelConfig:
    """Everything build_model needs; stored in every checkpoint so it rebuilds the same net."""

    backbone: str = "compact"
    widths: tuple[int, int, int, int] = (16, 32, 64, 128)
    out_channels: int = 64
    rpn_mid: int = 64
    representation: int = 128
    anchor_sizes: tuple[int, ...] = (16, 24, 32, 48, 64, 96)
    aspect_ratios: tuple[float, ...] = (0.5, 1.0, 2.0)
    min_size: int = IMAGE_SIZE
    max_size: int = IMAGE_SIZE
    rpn_pre_nms_top_n_train: int = 600
    rpn_post_nms_top_n_train: int = 300
    rpn_pre_nms_top_n_test: int = 100
    rpn_post_nms_top_n_test: int = 20
    rpn_batch_size_per_image: int = 128
    box_batch_size_per_image: int = 128
    box_detections_per_img: int = 10
    box_score_thresh: float = 0.05
    roi_pool: str = "matmul"  # "matmul" (MatmulRoIAlign) or "torchvision" (MultiScaleRoIAlign)
    hard_negative_copies: int = 8  # per unknown-object box, when the data has them (training)
    extra: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def for_backbone(cls, backbone: str) -> ModelConfig:
        """Defaults per backbone: the VGG16 variant uses the original paper's head sizes."""
        if backbone not in BACKBONES:
            raise ValueError(f"unknown backbone {backbone!r} (known: {', '.join(BACKBONES)})")
        if backbone == "vgg16":
            return cls(
                backbone="vgg16",
                out_channels=512,
                rpn_mid=512,
                representation=1024,
                anchor_sizes=(16, 32, 64, 128),
            )
        return cls()

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python form (lists, not tuples) for checkpoints and model cards."""
        d = dict(self.__dict__)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        """Inverse of to_dict."""
        known = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items() if k != "extra"}
        return cls(**known, extra=dict(d.get("extra", {})))


def build_model(backbone: str = "compact", config: ModelConfig | None = None) -> FasterRCNN:
    """Faster R-CNN with four classes (three objects + background), randomly initialised."""
    cfg = config or ModelConfig.for_backbone(backbone)
    backbone = cfg.backbone if config is not None else backbone
    if backbone == "compact":
        body: nn.Module = CompactBackbone(tuple(cfg.widths), cfg.out_channels)
    elif backbone == "vgg16":
        body = VGG16Backbone()
    else:
        raise ValueError(f"unknown backbone {backbone!r} (known: {', '.join(BACKBONES)})")
    anchors = AnchorGenerator(
        sizes=(tuple(cfg.anchor_sizes),), aspect_ratios=(tuple(cfg.aspect_ratios),)
    )
    roi_pool = MultiScaleRoIAlign(featmap_names=["0"], output_size=7, sampling_ratio=2)
    rep = cfg.representation
    model = FasterRCNN(
        body,
        num_classes=None,
        min_size=cfg.min_size,
        max_size=cfg.max_size,
        rpn_anchor_generator=anchors,
        rpn_head=LightRPNHead(
            body.out_channels, cfg.rpn_mid, anchors.num_anchors_per_location()[0]
        ),
        rpn_pre_nms_top_n_train=cfg.rpn_pre_nms_top_n_train,
        rpn_post_nms_top_n_train=cfg.rpn_post_nms_top_n_train,
        rpn_pre_nms_top_n_test=cfg.rpn_pre_nms_top_n_test,
        rpn_post_nms_top_n_test=cfg.rpn_post_nms_top_n_test,
        rpn_batch_size_per_image=cfg.rpn_batch_size_per_image,
        box_roi_pool=roi_pool,
        box_head=TwoMLPHead(body.out_channels * 7 * 7, rep),
        box_predictor=FastRCNNPredictor(rep, len(CLASSES) + 1),
        box_batch_size_per_image=cfg.box_batch_size_per_image,
        box_detections_per_img=cfg.box_detections_per_img,
        box_score_thresh=cfg.box_score_thresh,
    )
    t = model.transform
    model.transform = NativeSizeTransform(t.min_size, t.max_size, t.image_mean, t.image_std)
    rh = model.roi_heads
    model.roi_heads = DetectorRoIHeads(
        rh.box_roi_pool,
        rh.box_head,
        rh.box_predictor,
        fg_iou_thresh=0.5,
        bg_iou_thresh=0.5,
        batch_size_per_image=cfg.box_batch_size_per_image,
        positive_fraction=0.25,
        bbox_reg_weights=None,
        score_thresh=cfg.box_score_thresh,
        nms_thresh=0.5,
        detections_per_img=cfg.box_detections_per_img,
    )
    model.roi_heads.hard_negative_copies = cfg.hard_negative_copies
    if cfg.roi_pool == "matmul":  # FasterRCNN's constructor insists on MultiScaleRoIAlign
        model.roi_heads.box_roi_pool = MatmulRoIAlign(7, 2)
    return model


def fuse_for_inference(model: FasterRCNN) -> FasterRCNN:
    """Fold every BatchNorm into its conv (eval only): the same outputs, fewer kernels."""
    from torch.ao.quantization import fuse_modules

    model.eval()
    for module in model.backbone.modules():
        if isinstance(module, nn.Sequential) and len(module) == 3:
            a, b, c = module
            if (
                isinstance(a, nn.Conv2d)
                and isinstance(b, nn.BatchNorm2d)
                and isinstance(c, nn.ReLU)
            ):
                fuse_modules(module, [["0", "1", "2"]], inplace=True)
    return model
