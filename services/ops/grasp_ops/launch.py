"""Starting and stopping zgrasp processes, written once: the stack, the tests and the benches.

Every process gets its own session (so a signal to the launcher's group does not reach it)
and is stopped by its own pid, never by name. The stack's children also get SIGTERM if the
stack dies (``die_with_parent``: Linux PR_SET_PDEATHSIG, which fires when the launching
*thread* ends, so it is only for launchers that spawn from a long-lived thread).
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from typing import IO

import zenoh

from grasp_runtime.client import wait_alive
from grasp_runtime.config import make_config


def _die_with_parent() -> None:
    """In the child: get SIGTERM when the stack dies, even by SIGKILL (Linux prctl)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass  # not Linux: children outlive a killed stack, as before


def spawn(
    argv: list[str],
    stdout: IO | int | None = None,
    env: dict[str, str] | None = None,
    die_with_parent: bool = False,
) -> subprocess.Popen:
    """Start ``argv`` in a session of its own, output (and errors) to ``stdout``."""
    return subprocess.Popen(
        argv,
        stdout=stdout,
        stderr=subprocess.STDOUT if stdout is not None else None,
        env=env,
        start_new_session=True,
        preexec_fn=_die_with_parent if die_with_parent else None,
    )


def wait_endpoint(endpoint: str, timeout: float) -> None:
    """Block until a ``tcp/`` or ``tls/host:port`` endpoint accepts connections; else TimeoutError."""
    hostport = endpoint.split("/", 1)[1]
    host, _, port = hostport.rpartition(":")
    wait_port(int(port), timeout, host.strip("[]"))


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
        self.proc = spawn(argv, stdout=self._log, env={**os.environ, **(env or {})})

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
        """SIGCONT (a frozen process cannot take SIGTERM), SIGTERM, wait, SIGKILL."""
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.proc.pid, signal.SIGCONT)
            self.proc.terminate()
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self._log is not subprocess.DEVNULL:
            self._log.close()


def wait_port(port: int, timeout: float = 15.0, host: str = "127.0.0.1") -> None:
    """Block until host:port accepts connections."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, port), timeout=0.3):
                return
        except OSError:
            time.sleep(0.05)
    raise TimeoutError(f"nothing listens on {host}:{port} after {timeout} s")


def start_router(log_path: str | None = None, secure: str | None = None) -> tuple[str, Proc]:
    """A grasp_ops.router process on a free loopback port, listening; (endpoint, process).

    With ``secure`` (a `grasp certs` directory) it listens on TLS only, with access control.
    """
    port = free_port()
    endpoint = f"tls/localhost:{port}" if secure else f"tcp/127.0.0.1:{port}"
    extra = ["--secure", str(secure)] if secure else []
    proc = Proc(
        [sys.executable, "-m", "grasp_ops.router", "-l", endpoint, *extra], log_path=log_path
    )
    try:
        wait_port(port)
    except TimeoutError:
        proc.stop()
        raise
    return endpoint, proc


def start_service(
    module: str,
    endpoint: str,
    name: str,
    args: list[str],
    tmp: str,
    timeout: float = 90.0,
    secure: str | None = None,
) -> Proc:
    """Start ``python -m module -e endpoint args`` and wait for its liveliness token.

    With ``secure`` the service logs in with its own identity and the wait uses the
    operator's.
    """
    extra = ["--secure", str(secure)] if secure else []
    proc = Proc(
        [sys.executable, "-m", module, "-e", endpoint, *extra, *args],
        log_path=os.path.join(tmp, f"{name}-{time.monotonic_ns()}.log"),
    )
    conf = make_config(connect=[endpoint], connect_timeout=10, secure=secure)
    with zenoh.open(conf) as s:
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
