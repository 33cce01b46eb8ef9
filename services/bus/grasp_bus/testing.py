"""Test helpers (a pytest plugin): a real router and real service processes on loopback.

Every process a test starts is stopped by its own pid when the test ends; nothing is killed
by name.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator

import pytest
import zenoh

from grasp_bus.client import wait_alive
from grasp_bus.config import make_config


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nobody listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Proc:
    """A child process that is stopped (SIGTERM, then SIGKILL) by pid."""

    def __init__(
        self, argv: list[str], env: dict[str, str] | None = None, log_path: str | None = None
    ) -> None:
        self.argv = argv
        self.log_path = log_path
        self._log = open(log_path, "wb") if log_path else subprocess.DEVNULL  # noqa: SIM115
        self.proc = subprocess.Popen(
            argv,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            env={**os.environ, **(env or {})},
            start_new_session=True,
        )

    @property
    def pid(self) -> int:
        """The child's pid."""
        return self.proc.pid

    def alive(self) -> bool:
        """Whether the process still runs."""
        return self.proc.poll() is None

    def log(self) -> str:
        """What the process wrote so far (for failure messages)."""
        if not self.log_path:
            return ""
        with open(self.log_path, "rb") as f:
            return f.read().decode("utf-8", "replace")[-4000:]

    def stop(self, timeout: float = 5.0) -> None:
        """SIGTERM, wait, SIGKILL."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self._log is not subprocess.DEVNULL:
            self._log.close()


def wait_port(port: int, timeout: float = 15.0) -> None:
    """Block until 127.0.0.1:port accepts connections."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.3):
                return
        except OSError:
            time.sleep(0.05)
    raise TimeoutError(f"nothing listens on 127.0.0.1:{port} after {timeout} s")


def start_router(log_path: str | None = None) -> tuple[str, Proc]:
    """A grasp_bus.router process on a free loopback port, listening; (endpoint, process)."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = Proc([sys.executable, "-m", "grasp_bus.router", "-l", endpoint], log_path=log_path)
    try:
        wait_port(port)
    except TimeoutError:
        proc.stop()
        raise
    return endpoint, proc


def start_service(
    module: str, endpoint: str, name: str, args: list[str], tmp: str, timeout: float = 90.0
) -> Proc:
    """Start ``python -m module -e endpoint args`` and wait for its liveliness token."""
    proc = Proc(
        [sys.executable, "-m", module, "-e", endpoint, *args],
        log_path=os.path.join(tmp, f"{name}-{time.monotonic_ns()}.log"),
    )
    with zenoh.open(make_config(connect=[endpoint], connect_timeout=10)) as s:
        deadline = time.monotonic() + timeout
        while True:
            if not proc.alive():
                raise RuntimeError(f"{module} exited with {proc.proc.returncode}:\n{proc.log()}")
            try:
                wait_alive(s, name, timeout=1.0)
                return proc
            except Exception:
                if time.monotonic() > deadline:
                    proc.stop()
                    raise RuntimeError(
                        f"{module} not alive after {timeout} s:\n{proc.log()}"
                    ) from None


@pytest.fixture(scope="session")
def router(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A real router process (grasp_bus.router) on a free loopback port; yields its endpoint."""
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
