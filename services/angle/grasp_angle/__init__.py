"""grasp-angle: the parallelepiped's rotation from a 50x50 crop (the paper's regression CNN)."""
