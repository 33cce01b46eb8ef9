"""grasp_bus: the one contract every zgrasp service shares (keys, messages, config, errors)."""

from grasp_bus.errors import BusError, ErrorCode

__all__ = ["BusError", "ErrorCode"]
