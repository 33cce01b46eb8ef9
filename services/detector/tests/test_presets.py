"""The eval preset checks its input and converts it as training did."""

import numpy as np
import pytest

from grasp_detector.presets import eval_preset


def test_eval_preset_checks_size_and_type():
    assert eval_preset(np.zeros((224, 224, 3), np.uint8)).shape == (3, 224, 224)
    with pytest.raises(ValueError, match="224x224"):
        eval_preset(np.zeros((100, 100, 3), np.uint8))
    with pytest.raises(ValueError, match="uint8 RGB"):
        eval_preset(np.zeros((224, 224), np.uint8))
