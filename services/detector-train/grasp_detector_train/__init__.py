"""grasp_detector_train: trains and evaluates the detector and its verifiers (the served image does not install it)."""
