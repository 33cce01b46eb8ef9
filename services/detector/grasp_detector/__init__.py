"""grasp-detector: Faster R-CNN and classic OpenCV object detection for zgrasp."""

__version__ = "0.1.0"
