"""The operator console in the browser (``grasp console``): see grasp_operator.console.server.

Only the subcommand's flags live here, so the CLI builds its parser without importing the
web server (starlette): a command that is not ``console`` starts that much sooner.
"""

from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    """The ``console`` subcommand (served by grasp_operator.console.server.serve)."""
    c = sub.add_parser("console", help="the operator console in the browser (live view, buttons)")
    c.add_argument("--port", type=int, default=8080, help="HTTP port (default 8080)")
    c.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to bind (default 127.0.0.1: this machine only; the page has no login, "
        "so anyone who reaches a wider address can drive the robot)",
    )
    c.add_argument(
        "--detect-hz",
        type=float,
        default=5.0,
        help="detections drawn on the live view this often (0: none; default 5)",
    )
    c.add_argument("--data-dir", default="out/console", help="Acquisition and retrain output")
