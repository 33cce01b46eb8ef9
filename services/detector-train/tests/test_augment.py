"""Augmentations move boxes exactly with the pixels (grasp_detector_train.augment)."""

import numpy as np
import pytest

from grasp_detector_train.augment import TrainPreset, dihedral


def _box_of(mask):
    ys, xs = np.nonzero(mask)
    return np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], float)


@pytest.mark.parametrize("k", [0, 1, 2, 3])
@pytest.mark.parametrize("flip", [False, True])
def test_dihedral_boxes_follow_pixels(k, flip):
    img = np.zeros((224, 224, 3), np.uint8)
    img[30:70, 150:200, 0] = 255  # box x 150..200, y 30..70
    img[100:180, 10:40, 1] = 255
    boxes = np.array([[150, 30, 200, 70], [10, 100, 40, 180]], float)
    out, b = dihedral(img, boxes, k, flip)
    assert np.allclose(b[0], _box_of(out[..., 0] > 0))
    assert np.allclose(b[1], _box_of(out[..., 1] > 0))


def test_train_preset_shapes():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (224, 224, 3), dtype=np.uint8)
    t, b = TrainPreset()(img, np.array([[1, 2, 30, 40]], float), rng)
    assert t.shape == (3, 224, 224) and float(t.min()) >= 0 and float(t.max()) <= 1
    assert b.shape == (1, 4) and np.all(b >= 0) and np.all(b <= 224)
