"""Logging set-up shared by every service, so their logs read the same."""

from __future__ import annotations

import logging
import os


def setup_logging(level: str | None = None) -> None:
    """Log to stderr with time, service and level; GRASP_LOG_LEVEL overrides the level."""
    logging.basicConfig(
        level=(level or os.environ.get("GRASP_LOG_LEVEL", "INFO")).upper(),
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
