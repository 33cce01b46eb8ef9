"""Box geometry: IoU (torchvision's), intersection over area, jitter."""

import numpy as np

from grasp_detector.boxes import ioa, iou, jitter


def test_iou_and_ioa():
    a = np.array([[0, 0, 10, 10], [5, 5, 15, 15]], np.float32)
    b = np.array([[0, 0, 10, 20]], float)
    assert np.allclose(iou(a, b), [[0.5], [50 / 250]])
    assert np.allclose(ioa(a, b), [[1.0], [0.5]])
    assert iou(a, np.zeros((0, 4))).shape == (2, 0) and iou(a, a).dtype == np.float64
    empty = np.array([[3, 3, 3, 3]], float)
    assert iou(empty, empty)[0, 0] == 0.0  # not NaN


def test_jitter_is_seeded_and_keeps_the_box_nearby():
    box = np.array([50, 60, 90, 80], np.float32)
    j = jitter(box, np.random.default_rng(1), 0.05, 0.08)
    assert np.array_equal(j, jitter(box, np.random.default_rng(1), 0.05, 0.08))
    assert j.dtype == np.float32 and iou(j[None], box[None])[0, 0] > 0.5
