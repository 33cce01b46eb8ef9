"""Versioned Zenoh key expressions, defined once: ``grasp/<service>/<version>/<resource>``.

A breaking message change is a new version; services answer a query on a version they do
not speak with an error reply that names both versions.
"""

from __future__ import annotations

PREFIX = "grasp"
VERSION = "v3"

# Every name under grasp/<service>/ but the router, in start order. How each one runs (module,
# image, dependencies) is grasp_ops.wiring's table, checked against these names.
SERVICES = ("sim", "detector", "angle", "planner", "operator")
# The services a pick needs (``grasp status`` checks these by default; grasp-stack runs them).
# grasp-router answers health too, under grasp/router/ (zenohd does not, so it is reported
# but not required).
NEEDED = ("sim", "detector", "angle", "planner")


def key(service: str, resource: str, version: str = VERSION) -> str:
    """Build the key of one resource of a service."""
    return f"{PREFIX}/{service}/{version}/{resource}"


INSTANCE = "i-"  # the chunk after the service that names one instance: grasp/<svc>/i-<id>/...


def service_space(service: str) -> str:
    """Key expression matching every resource of every version of a service.

    ``v$*`` matches any version chunk (v1, v2, ...) but no instance chunk (``i-<id>``), so an
    instance key reaches that instance only, not every replica's shared queryable.
    """
    return f"{PREFIX}/{service}/v$*/**"


def alive(service: str, instance: str | None = None) -> str:
    """Liveliness key of one service instance, or of all instances with ``instance=None``."""
    return key(service, f"alive/{instance}") if instance else key(service, "alive/**")


def instance_key(service: str, instance: str, resource: str, version: str = VERSION) -> str:
    """Key of one resource of one instance: ``grasp/<service>/i-<instance>/<version>/<resource>``.

    No service's shared queryable (``service_space``: ``grasp/<service>/v$*/**``) matches it,
    so a query on this key reaches that instance only; access control rules match every
    instance with ``grasp/<service>/i-$*/...`` (a verbatim ``@`` chunk could not be matched).
    """
    return f"{PREFIX}/{service}/{INSTANCE}{instance}/{version}/{resource}"


def instance_space(service: str, instance: str) -> str:
    """Key expression of every resource of one instance."""
    return f"{PREFIX}/{service}/{INSTANCE}{instance}/**"


def instance_in(key_expr: str) -> str:
    """The instance a key names (``grasp/<svc>/i-<id>/...`` -> ``<id>``), or "" for a shared key."""
    parts = str(key_expr).split("/")
    if len(parts) >= 3 and parts[2].startswith(INSTANCE):
        return parts[2][len(INSTANCE) :]
    return ""


def stream_token(service: str, instance: str | None = None) -> str:
    """Liveliness key of an instance that takes a share of a stream (detector stream mode)."""
    return key(service, f"stream/{instance}") if instance else key(service, "stream/*")


def instance_of(alive_key: str) -> str:
    """The instance id at the end of a liveliness key."""
    return str(alive_key).rsplit("/", 1)[-1]


def parse(key_expr: str) -> tuple[str, str, str]:
    """Split a concrete key into (service, version, resource); raise ValueError if malformed.

    An instance chunk (``grasp/<service>/i-<instance>/...``) is skipped.
    """
    parts = str(key_expr).split("/")
    if len(parts) >= 3 and parts[2].startswith(INSTANCE):
        parts = parts[:2] + parts[3:]
    if len(parts) < 4 or parts[0] != PREFIX:
        raise ValueError(
            f"key {key_expr!r} is not of the form {PREFIX}/<service>/<version>/<resource>"
        )
    return parts[1], parts[2], "/".join(parts[3:])


# Simulator
SIM_FRAME = key("sim", "frame")
SIM_STATE = key("sim", "state")  # published stream, and a query for the state now (Zenoh idiom)
SIM_ROBOT = key("sim", "robot")
SIM_RESET = key("sim", "reset")
SIM_CAPTURE = key("sim", "capture")
SIM_EXECUTE = key("sim", "execute")
SIM_GRIPPER = key("sim", "gripper")
SIM_TRUTH = key("sim", "truth")
SIM_STOP = key("sim", "stop")
SIM_HEARTBEAT = key("sim", "heartbeat")  # the motion owner's deadman pulses (puts)
# who moved the arm: AuditEntry puts as they happen, and a query for the last ones
SIM_AUDIT = key("sim", "audit")

# Detector
DETECTOR_DETECT = key("detector", "detect")
# the arm's lane (the planner only): served first, with a slot kept free (grasp_detector.lanes)
DETECTOR_DETECT_PRIORITY = key("detector", "detect-priority")
DETECTOR_DETECTIONS = key("detector", "detections")

# Angle
ANGLE_ESTIMATE = key("angle", "estimate")
ANGLE_RELOAD = key("angle", "reload")
ANGLE_WEIGHTS = key("angle", "weights")  # the served checkpoint's bytes (fine-tuning)
ANGLE_AUDIT = key("angle", "audit")  # who reloaded what: AuditEntry puts, and a query

# Planner
PLANNER_GRASP = key("planner", "grasp")
PLANNER_PROGRESS = key("planner", "progress")  # PickProgress puts: each stage as it starts and ends

# Queries whose request and reply each service also publishes (``Tap`` on
# grasp/<svc>/v3/tap/<resource>) so recordings see them; True = the request carries an image
# and is left out of the tap.
TAPPED: dict[tuple[str, str], bool] = {
    ("sim", "execute"): False,
    ("sim", "capture"): False,
    ("sim", "gripper"): False,
    ("sim", "reset"): False,
    ("sim", "stop"): False,
    ("planner", "grasp"): False,
    ("detector", "detect"): True,
    ("detector", "detect-priority"): True,
    ("angle", "estimate"): True,
}


def tap(service: str, resource: str = "*") -> str:
    """Key of the taps of one resource (``*``: all) of a service."""
    return key(service, f"tap/{resource}")


# Every service answers this (grasp_runtime.server); the supervisor and ``grasp status`` use it.
HEALTH = "health"
# The services that keep an audit (grasp_runtime.audit) and answer ``audit``; ``grasp audit``
# asks every instance of each.
AUDITED = ("sim", "angle")
