"""grasp_robotics: SCARA kinematics, the grasp strategy, crops and image decoding for zgrasp."""
