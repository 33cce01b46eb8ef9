"""The shipped models on a handful of fresh sim crops (grasp_sim is installed with the tests).

Not skippable: this is the only test of the shipped angle weights on sim crops.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from grasp_angle.evaluate import eval_crops, run_kind  # noqa: E402
from grasp_robotics.crops import angle_error_deg  # noqa: E402


def test_shipped_models_on_fresh_sim_crops():
    crops, labels, _ = eval_crops(16, seed=987_654)
    for kind, bar in (("rgb", 3.0), ("binary", 6.0)):
        pred, model = run_kind(kind, crops, None, "dihedral")
        mae = float(np.abs(angle_error_deg(pred, labels)).mean())
        assert mae < bar, (kind, model, mae)
