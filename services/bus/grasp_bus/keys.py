"""Versioned Zenoh key expressions, defined once: ``grasp/<service>/<version>/<resource>``.

A breaking message change is a new version; services answer a query on a version they do
not speak with an error reply that names both versions.
"""

from __future__ import annotations

PREFIX = "grasp"
VERSION = "v1"

SERVICES = ("sim", "detector", "angle", "planner", "operator")


def key(service: str, resource: str, version: str = VERSION) -> str:
    """Build the key of one resource of a service."""
    return f"{PREFIX}/{service}/{version}/{resource}"


def service_space(service: str) -> str:
    """Key expression matching every resource of every version of a service."""
    return f"{PREFIX}/{service}/**"


def alive(service: str, instance: str | None = None) -> str:
    """Liveliness key of one service instance, or of all instances with ``instance=None``."""
    return key(service, f"alive/{instance}") if instance else key(service, "alive/**")


def parse(key_expr: str) -> tuple[str, str, str]:
    """Split a concrete key into (service, version, resource); raise ValueError if malformed."""
    parts = str(key_expr).split("/")
    if len(parts) < 4 or parts[0] != PREFIX:
        raise ValueError(
            f"key {key_expr!r} is not of the form {PREFIX}/<service>/<version>/<resource>"
        )
    return parts[1], parts[2], "/".join(parts[3:])


# Simulator
SIM_FRAME = key("sim", "frame")
SIM_STATE = key("sim", "state")
SIM_ROBOT = key("sim", "robot")
SIM_RESET = key("sim", "reset")
SIM_CAPTURE = key("sim", "capture")
SIM_EXECUTE = key("sim", "execute")
SIM_GRIPPER = key("sim", "gripper")
SIM_TRUTH = key("sim", "truth")
SIM_STOP = key("sim", "stop")

# Detector
DETECTOR_DETECT = key("detector", "detect")
DETECTOR_DETECTIONS = key("detector", "detections")

# Angle
ANGLE_ESTIMATE = key("angle", "estimate")
ANGLE_RELOAD = key("angle", "reload")

# Planner
PLANNER_GRASP = key("planner", "grasp")
