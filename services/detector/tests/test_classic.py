"""The classic OpenCV detector: the three objects in seeded scenes, unknown shapes rejected."""

import numpy as np
import pytest

from grasp_detector.boxes import iou
from grasp_detector.classic import MODEL_ID, ClassicDetector


@pytest.mark.parametrize("seed", [7, 8])
def test_finds_the_three_objects(render_scene, seed):
    rgb, truth = render_scene(seed)
    assert set(truth) == {"cylinder", "parallelepiped", "toroid"}
    dets = ClassicDetector().detect(rgb)
    assert sorted(d.label for d in dets) == sorted(truth)
    for d in dets:
        assert iou(np.array([d.box]), truth[d.label][None])[0, 0] > 0.8


def test_empty_table_and_bad_input():
    det = ClassicDetector()
    assert det.model_id == MODEL_ID
    assert det.detect(np.full((224, 224, 3), 180, np.uint8)) == []
    with pytest.raises(ValueError, match="uint8 RGB"):
        det.detect(np.zeros((224, 224), np.uint8))


def test_synthetic_ring_and_cross():
    import cv2

    img = np.full((224, 224, 3), 200, np.uint8)
    cv2.circle(img, (60, 60), 25, (220, 40, 40), -1)  # a flat ring: toroid
    cv2.circle(img, (60, 60), 10, (200, 200, 200), -1)
    cv2.rectangle(img, (140, 120), (200, 132), (30, 60, 220), -1)  # a cross: unknown
    cv2.rectangle(img, (164, 96), (176, 156), (30, 60, 220), -1)
    dets = ClassicDetector().detect(img)
    assert [d.label for d in dets] == ["toroid"]
    assert iou(np.array([dets[0].box]), np.array([[35, 35, 86, 86]]))[0, 0] > 0.9
