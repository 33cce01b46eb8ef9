import cv2
import numpy as np
import pytest

from grasp_angle.baseline import classic_angle, mask_angle
from grasp_angle.bench import synthetic_crop
from grasp_angle.presets import (
    DIHEDRAL,
    TrainAugment,
    dihedral_image,
    dihedral_label,
    dihedral_unlabel,
    mean_angle,
    resize_crop,
    rotate_crop,
)
from grasp_robotics.crops import angle_error_deg

ANGLES = [0.0, 12.0, 37.5, 45.0, 80.0, 101.0, 135.0, 163.0, 178.0]


def _measured(img):
    """Orientation of the mask's second moments: a sub-pixel measuring stick for the tests."""
    if img.ndim == 3:  # weight = distance from the background colour (anti-aliased edges)
        f = img.astype(np.float32)
        border = np.concatenate([f[0], f[-1], f[:, 0], f[:, -1]])
        w = np.linalg.norm(f - np.median(border, axis=0), axis=2)
    else:
        w = (img > 127).astype(np.float32)
    m = cv2.moments(w)
    theta = 0.5 * np.degrees(np.arctan2(2 * m["mu11"], m["mu20"] - m["mu02"]))
    return (-theta) % 180.0  # image y points down


@pytest.mark.parametrize("a", ANGLES)
def test_classic_baseline_on_a_clean_rectangle(a):
    assert abs(angle_error_deg(classic_angle(synthetic_crop(a)), a)) < 2.5


@pytest.mark.parametrize("a", ANGLES)
def test_synthetic_rectangle_has_its_angle(a):
    # the measuring stick of the other tests: minAreaRect on a drawn 2:1 box
    assert abs(angle_error_deg(_measured(synthetic_crop(a)), a)) < 1.5


@pytest.mark.parametrize("a", ANGLES)
@pytest.mark.parametrize("k,flip", DIHEDRAL)
def test_dihedral_labels(a, k, flip):
    img = dihedral_image(synthetic_crop(a), k, flip)
    assert abs(angle_error_deg(_measured(img), dihedral_label(a, k, flip))) < 1.5
    assert dihedral_unlabel(dihedral_label(a, k, flip), k, flip) == pytest.approx(a % 180)


def test_flips_and_quarter_turn_by_hand():
    # counter-clockwise as displayed adds; a mirror maps a -> 180 - a
    assert dihedral_label(30.0, 1, False) == pytest.approx(120.0)
    assert dihedral_label(30.0, 0, True) == pytest.approx(150.0)
    up_down = np.flipud(synthetic_crop(30.0))
    assert abs(angle_error_deg(_measured(up_down), 150.0)) < 1.5


@pytest.mark.parametrize("r", [-150.0, -40.0, 7.0, 25.0, 90.0, 133.0])
def test_rotation_adds_counter_clockwise(r):
    a = 20.0
    img = rotate_crop(synthetic_crop(a, size=200), r, scale=0.8)
    assert abs(angle_error_deg(_measured(img), a + r)) < 1.0


@pytest.mark.parametrize("kind", ["rgb", "binary"])
def test_train_augment_keeps_labels_true(kind):
    rng = np.random.default_rng(0)
    aug = TrainAugment(kind, p_rotate=0.7)
    for a in rng.uniform(0, 180, 40):
        img, label = aug(synthetic_crop(float(a), size=200), float(a), rng)
        assert img.shape == ((200, 200, 3) if kind == "rgb" else (200, 200))
        assert img.dtype == np.uint8 and 0 <= label < 180
        assert abs(angle_error_deg(_measured(img), label)) < 1.0


def test_mean_angle_wraps():
    assert abs(angle_error_deg(mean_angle(np.array([179.0, 1.0])), 0.0)) < 1e-9
    assert mean_angle(np.array([170.0, 176.0])) == pytest.approx(173.0)


def test_resize_crop_keeps_binary_binary():
    big = np.zeros((120, 120), np.uint8)
    big[30:90, 50:70] = 255
    out = resize_crop(big, "binary")
    assert out.shape == (50, 50) and set(np.unique(out)) == {0, 255}
    assert abs(angle_error_deg(mask_angle(out), 90.0)) < 1.5
