"""The pytest plugin: a real router (and a session on it) for every test.

Process helpers live in grasp_ops.launch (production code never imports this module); they
are re-exported here for the tests. Every process a test starts is stopped by its own pid.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import zenoh

from grasp_ops.launch import Proc, free_port, start_router, start_service, wait_port
from grasp_runtime.config import make_config

__all__ = ["Proc", "free_port", "router", "session", "start_router", "start_service", "wait_port"]


@pytest.fixture(scope="session")
def router(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A real router process (grasp_ops.router) on a free loopback port; yields its endpoint."""
    log = tmp_path_factory.mktemp("router") / "router.log"
    endpoint, proc = start_router(str(log))
    try:
        yield endpoint
    finally:
        proc.stop()


@pytest.fixture
def session(router: str) -> Iterator[zenoh.Session]:
    """A client session on the test router."""
    with zenoh.open(make_config(connect=[router], connect_timeout=10)) as s:
        yield s
