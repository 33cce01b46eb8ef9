"""The local stack: the router and every installed service as processes, run together.

It waits until each service's liveliness token is up before saying the stack is ready, and on
Ctrl-C or SIGTERM stops every process it started (by its own pid), leaving none behind.
``--then CMD`` runs one command against the ready stack and then stops it (the README's demo).
"""

from __future__ import annotations

import argparse
import importlib.util
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import zenoh

from grasp_bus.client import wait_alive
from grasp_bus.config import make_config
from grasp_bus.errors import BusError
from grasp_bus.logs import setup_logging

log = logging.getLogger("grasp-stack")

# (service name, module run with ``python -m``), in start order.
SERVICES: list[tuple[str, str]] = [
    ("sim", "grasp_sim.main"),
    ("detector", "grasp_detector.main"),
    ("angle", "grasp_angle.main"),
    ("planner", "grasp_planner.main"),
]


def installed_services() -> list[str]:
    """Names of the services whose package is importable in this environment."""
    return [name for name, mod in SERVICES if importlib.util.find_spec(mod.split(".")[0])]


def _port_of(endpoint: str) -> tuple[str, int]:
    hostport = endpoint.split("/", 1)[1]
    host, _, port = hostport.rpartition(":")
    return host.strip("[]"), int(port)


def _wait_port(endpoint: str, timeout: float) -> None:
    host, port = _port_of(endpoint)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.1)
    raise BusError("timeout", f"router did not open {endpoint} within {timeout:.0f} s")


class Stack:
    """Processes of one local stack; ``stop()`` ends them all, newest first."""

    def __init__(
        self,
        endpoint: str,
        services: list[str],
        service_args: dict[str, list[str]],
        start_router: bool = True,
        log_dir: str | None = None,
    ) -> None:
        self.endpoint = endpoint
        self.services = services
        self.service_args = service_args
        self.start_router = start_router
        self.log_dir = log_dir
        self.procs: list[tuple[str, subprocess.Popen]] = []

    def _spawn(self, name: str, argv: list[str]) -> subprocess.Popen:
        out = None
        if self.log_dir:
            os.makedirs(self.log_dir, exist_ok=True)
            out = open(os.path.join(self.log_dir, f"{name}.log"), "ab")  # noqa: SIM115
        proc = subprocess.Popen(
            argv, stdout=out, stderr=subprocess.STDOUT if out else None, start_new_session=True
        )
        self.procs.append((name, proc))
        log.info("started %s (pid %d): %s", name, proc.pid, " ".join(argv))
        return proc

    def start(self, timeout: float = 60.0) -> None:
        """Start router and services; return once every service is alive on the bus."""
        py = sys.executable
        if self.start_router:
            self._spawn("router", [py, "-m", "grasp_bus.router", "-l", self.endpoint])
            _wait_port(self.endpoint, timeout)
        mods = dict(SERVICES)
        for name in self.services:
            self._spawn(
                name, [py, "-m", mods[name], "-e", self.endpoint, *self.service_args.get(name, [])]
            )
        with zenoh.open(make_config(connect=[self.endpoint], connect_timeout=timeout)) as s:
            for name in self.services:
                deadline = time.monotonic() + timeout
                while True:
                    self.check()
                    try:
                        wait_alive(s, name, timeout=1.0)
                        break
                    except BusError:
                        if time.monotonic() > deadline:
                            raise BusError(
                                "timeout", f"grasp-{name} not alive after {timeout:.0f} s"
                            ) from None
                log.info("grasp-%s is alive", name)

    def check(self) -> None:
        """Raise if any process of the stack has exited."""
        for name, proc in self.procs:
            if proc.poll() is not None:
                raise BusError(
                    "failed", f"{name} (pid {proc.pid}) exited with code {proc.returncode}"
                )

    def stop(self, grace: float = 5.0) -> None:
        """SIGTERM every process (newest first), SIGKILL what is left after ``grace`` s."""
        for _name, proc in reversed(self.procs):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace
        for name, proc in reversed(self.procs):
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s (pid %d) ignored SIGTERM; killing", name, proc.pid)
                proc.kill()
                proc.wait()
        self.procs.clear()


def main(argv: list[str] | None = None) -> int:
    """Run the local stack until a signal, or until ``--then`` finishes."""
    parser = argparse.ArgumentParser(prog="grasp-stack", description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "-l",
        "--listen",
        default=os.environ.get("GRASP_ZENOH_CONNECT", "tcp/127.0.0.1:7447"),
        help="router endpoint (default %(default)s)",
    )
    parser.add_argument(
        "--services",
        default=None,
        help="comma-separated services to start (default: all installed: "
        + ",".join(installed_services())
        + ")",
    )
    parser.add_argument(
        "--no-router", action="store_true", help="use a router that is already running"
    )
    parser.add_argument(
        "--sim-args", default="", help="extra flags for grasp-sim, e.g. '--rate 15'"
    )
    parser.add_argument(
        "--log-dir", default=None, help="write each process's log to DIR/<name>.log"
    )
    parser.add_argument(
        "--timeout", type=float, default=90.0, help="seconds to wait for each service"
    )
    parser.add_argument(
        "--then",
        default=None,
        metavar="CMD",
        help="run CMD (a shell command) once the stack is up, then stop; exit with its code",
    )
    args = parser.parse_args(argv)
    setup_logging()
    services = args.services.split(",") if args.services else installed_services()
    unknown = sorted(set(services) - set(dict(SERVICES)))
    if unknown:
        parser.error(f"unknown services: {', '.join(unknown)} (known: {', '.join(dict(SERVICES))})")
    stack = Stack(
        args.listen, services, {"sim": args.sim_args.split()}, not args.no_router, args.log_dir
    )
    stop = threading.Event()

    def _on_signal(signum: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    code = 0
    try:
        stack.start(timeout=args.timeout)
        log.info("stack ready on %s: %s", args.listen, ", ".join(services))
        if args.then:
            env = dict(os.environ, GRASP_ZENOH_CONNECT=args.listen)
            child = subprocess.Popen(args.then, shell=True, env=env)
            while child.poll() is None and not stop.is_set():
                time.sleep(0.1)
            if child.poll() is None:
                child.terminate()
                child.wait()
            code = child.returncode
        else:
            while not stop.wait(0.5):
                stack.check()
    except BusError as err:
        log.error("%s", err)
        code = 1
    finally:
        stack.stop()
        log.info("stack stopped")
    return code


if __name__ == "__main__":
    raise SystemExit(main())
