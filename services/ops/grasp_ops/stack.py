"""The local stack: the router and every installed service as processes, run together.

It waits until each service's liveliness token is up before saying the stack is ready, then
supervises: a crashed process is restarted with backoff and a limit, a hung one (its health
query unanswered) is killed and restarted, each event is logged, and the rest keeps running
(see Policy, in grasp_ops.supervise). On Ctrl-C or SIGTERM it stops every process it started
(by its own pid), leaving none behind. ``--then CMD`` runs one command against the ready
stack and then stops it.
"""

from __future__ import annotations

import argparse
import contextlib
import faulthandler
import importlib.util
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import zenoh

from grasp_bus.errors import BusError, ErrorCode
from grasp_ops.health import State, probe
from grasp_ops.launch import spawn, wait_endpoint
from grasp_ops.supervise import Child, Policy
from grasp_ops.wiring import STACK_MODULES
from grasp_runtime import security
from grasp_runtime.client import wait_alive
from grasp_runtime.config import make_config
from grasp_runtime.logs import setup_logging
from grasp_runtime.presence import presence_of

log = logging.getLogger("grasp-stack")

SERVICES: list[tuple[str, str]] = list(STACK_MODULES.items())  # (name, module), in order


def installed_services() -> list[str]:
    """Names of the services whose package is importable in this environment."""
    return [name for name, mod in SERVICES if importlib.util.find_spec(mod.split(".")[0])]


def _wait_port(endpoint: str, timeout: float) -> None:
    try:
        wait_endpoint(endpoint, timeout)
    except TimeoutError:
        raise BusError(
            ErrorCode.TIMEOUT, f"router did not open {endpoint} within {timeout:.0f} s"
        ) from None


class Stack:
    """Processes of one local stack, supervised; ``stop()`` ends them all, router last."""

    def __init__(
        self,
        endpoint: str,
        services: list[str],
        service_args: dict[str, list[str]],
        start_router: bool = True,
        log_dir: str | None = None,
        policy: Policy | None = None,
        wrap: dict[str, list[str]] | None = None,
        extra_listen: list[str] | None = None,
        secure: str | None = None,
    ) -> None:
        """Processes to run; nothing starts before start().

        ``wrap[name]`` prefixes a service's command (e.g. ``ip netns exec NS``) and
        ``extra_listen`` adds router endpoints (host addresses, same port). ``secure`` (a
        `grasp certs` directory) runs every process in secure mode.
        """
        self.endpoint = endpoint
        self.secure = secure
        self._secure_args = ["--secure", str(secure)] if secure else []
        self._scheme = endpoint.split("/", 1)[0]
        self.wrap = wrap or {}
        self.extra_listen = extra_listen or []
        self.services = services
        self.service_args = service_args
        self.start_router = start_router
        self.log_dir = log_dir
        self.policy = policy or Policy()
        self.children: list[Child] = []
        self._session: zenoh.Session | None = None
        self._next_health = 0.0
        self._pool = ThreadPoolExecutor(max_workers=6, thread_name_prefix="stack-health")
        self.startup_timeout = 90.0

    @property
    def procs(self) -> list[tuple[str, subprocess.Popen]]:
        """(name, process) of every running child."""
        return [(c.name, c.proc) for c in self.children if c.proc is not None]

    def child(self, name: str) -> Child:
        """The child of that name."""
        return next(c for c in self.children if c.name == name)

    def _event(self, c: Child, level: int, msg: str) -> None:
        c.events.append(msg)
        log.log(level, "%s", msg)

    def _spawn(self, c: Child) -> None:
        out = None
        if self.log_dir:
            os.makedirs(self.log_dir, exist_ok=True)
            out = open(os.path.join(self.log_dir, f"{c.name}.log"), "ab")  # noqa: SIM115
        c.proc = spawn(c.argv, stdout=out, die_with_parent=True)
        if out is not None:
            out.close()  # the child has its own descriptor
        c.started, c.last_ok, c.due = time.monotonic(), 0.0, None
        log.info("started %s (pid %d): %s", c.name, c.proc.pid, " ".join(c.argv))

    def start(self, timeout: float = 60.0) -> None:
        """Start router and services; return once every service is alive on the bus."""
        self.startup_timeout = max(timeout, 30.0)
        py = sys.executable
        if self.start_router:
            port = self.endpoint.rsplit(":", 1)[1]
            extra = [a for h in self.extra_listen for a in ("-l", f"{self._scheme}/{h}:{port}")]
            argv = [py, "-m", "grasp_ops.router", "-l", self.endpoint, *extra, *self._secure_args]
            self.children.append(Child("router", argv))
            self._spawn(self.children[-1])
            _wait_port(self.endpoint, timeout)
        mods = dict(SERVICES)
        for name in self.services:
            endpoint = self.endpoint
            if name in self.wrap and self.extra_listen:  # behind its own link: the far address
                port = self.endpoint.rsplit(":", 1)[1]
                endpoint = f"{self._scheme}/{self.extra_listen[0]}:{port}"
            argv = [
                *self.wrap.get(name, []),
                py,
                "-m",
                mods[name],
                "-e",
                endpoint,
                *self._secure_args,
                *self.service_args.get(name, []),
            ]
            self.children.append(Child(name, argv))
            self._spawn(self.children[-1])
        conf = make_config(connect=[self.endpoint], connect_timeout=timeout, secure=self.secure)
        self._session = zenoh.open(conf)
        for name in self.services:
            deadline = time.monotonic() + timeout
            while True:
                self.check()
                try:
                    wait_alive(self._session, name, timeout=1.0)
                    break
                except BusError:
                    if time.monotonic() > deadline:
                        raise BusError(
                            ErrorCode.TIMEOUT, f"grasp-{name} not alive after {timeout:.0f} s"
                        ) from None
            log.info("grasp-%s is alive", name)

    def check(self) -> None:
        """Raise if any process of the stack has exited (during start-up)."""
        for c in self.children:
            if c.proc is not None and c.proc.poll() is not None:
                raise BusError(
                    ErrorCode.FAILED,
                    f"{c.name} (pid {c.proc.pid}) exited with code {c.proc.returncode}",
                )

    # --- healing -------------------------------------------------------------------------

    def _schedule_restart(self, c: Child, why: str) -> None:
        level, msg = c.schedule_restart(self.policy, why, time.monotonic())
        self._event(c, level, msg)

    def _health(self) -> dict[int, float]:
        """Pid -> monotonic time, for every instance that answered health just now."""
        assert self._session is not None
        presence = presence_of(self._session)
        names = ["router", *self.services] if self.start_router else list(self.services)
        jobs = []
        for name in names:
            for inst in presence.refresh(name, timeout=0.5):  # asked of the router each round
                timeout = self.policy.health_timeout
                jobs.append(self._pool.submit(probe, self._session, name, inst, timeout))
        answered: dict[int, float] = {}
        for j in jobs:
            h = j.result()
            if h.state == State.ALIVE and h.pid is not None:
                answered[h.pid] = time.monotonic()
            else:
                log.debug("health: grasp-%s %s %s: %s", h.service, h.instance, h.state, h.error)
        return answered

    def supervise(self) -> None:
        """One round: restart what crashed (after its backoff), kill and restart what hung."""
        now = time.monotonic()
        for c in self.children:
            if c.gave_up:
                continue
            if c.proc is not None and c.proc.poll() is not None:
                self._schedule_restart(
                    c, f"(pid {c.proc.pid}) exited with code {c.proc.returncode}"
                )
            elif c.proc is None and c.due is not None and now >= c.due:
                self._spawn(c)
                if c.name == "router":
                    try:
                        _wait_port(self.endpoint, 10.0)
                    except BusError as err:  # judged as a crash on the next round
                        log.warning("router restart: %s", err.message)
        if self.policy.hung_after <= 0 or now < self._next_health or self._session is None:
            return
        self._next_health = now + self.policy.health_period
        answered = self._health()
        now = time.monotonic()
        log.debug("health answered by pids %s", sorted(answered))
        for c in self.children:
            if c.pid is not None and c.pid in answered:
                if not c.last_ok:
                    self._event(
                        c,
                        logging.INFO,
                        f"{c.name} (pid {c.pid}) healthy {answered[c.pid] - c.started:.1f} s "
                        "after its start",
                    )
                c.last_ok = answered[c.pid]
        router_down = self.start_router and self.child("router").pid not in answered
        for c in self.children:
            if c.pid is None:
                continue
            if c.name != "router" and router_down:
                if c.last_ok:  # nobody can answer while the router is down: not their fault
                    c.last_ok = now
                continue
            since = now - (c.last_ok or c.started)
            limit = self.policy.hung_after if c.last_ok else self.startup_timeout
            if since > limit:
                pid = c.pid
                self._event(
                    c,
                    logging.WARNING,
                    f"{c.name} (pid {pid}) hung: no health answer for {since:.1f} s; killing it",
                )
                os.kill(pid, signal.SIGKILL)
                c.proc.wait()
                self._schedule_restart(c, f"(pid {pid}) was hung and killed")

    def status(self) -> dict:
        """Each child: running pid, restarts, whether it was given up, and its events."""
        return {
            c.name: {
                "pid": c.pid,
                "restarts": len(c.restarts),
                "gave_up": c.gave_up,
                "events": list(c.events),
            }
            for c in self.children
        }

    def stop(self, grace: float = 5.0) -> None:
        """SIGTERM the services (newest first), then the router; SIGKILL what ignores it."""
        if self._session is not None:
            self._session.close()
            self._session = None
        self._pool.shutdown(wait=False, cancel_futures=True)
        running = [c for c in reversed(self.children) if c.proc is not None]
        # services first, while the router still carries their goodbyes; the router last
        for group in (
            [c for c in running if c.name != "router"],
            [c for c in running if c.name == "router"],
        ):
            for c in group:
                if c.proc.poll() is None:
                    with contextlib.suppress(ProcessLookupError):
                        os.kill(c.proc.pid, signal.SIGCONT)  # a frozen child cannot take SIGTERM
                    c.proc.send_signal(signal.SIGTERM)
            deadline = time.monotonic() + grace
            for c in group:
                try:
                    c.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    log.warning("%s (pid %d) ignored SIGTERM; killing", c.name, c.proc.pid)
                    c.proc.kill()
                    c.proc.wait()
        self.children.clear()


def build_parser() -> argparse.ArgumentParser:
    """grasp-stack's flags."""
    parser = argparse.ArgumentParser(prog="grasp-stack", description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "-l",
        "--listen",
        default=os.environ.get("GRASP_ZENOH_CONNECT"),
        help="router endpoint (default tcp/127.0.0.1:7447; tls/localhost:7447 with --secure)",
    )
    parser.add_argument(
        "--secure",
        default=os.environ.get(security.ENV_SECURE) or None,
        metavar="DIR",
        help="secure mode for every process: TLS, mTLS, user/password and access control, "
        "with the files of `grasp certs --out DIR` (env GRASP_SECURE_DIR)",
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
        "--max-restarts", type=int, default=5, help="restarts per service within --restart-window"
    )
    parser.add_argument("--restart-window", type=float, default=120.0, metavar="S")
    parser.add_argument(
        "--hung-after",
        type=float,
        default=8.0,
        metavar="S",
        help="kill and restart a service whose health query went unanswered for S s (0: never)",
    )
    parser.add_argument(
        "--then",
        default=None,
        metavar="CMD",
        help="run CMD (a shell command) once the stack is up, then stop; exit with its code",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the local stack until a signal, or until ``--then`` finishes."""
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging()
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # `kill -USR1` dumps every thread
    services = args.services.split(",") if args.services else installed_services()
    unknown = sorted(set(services) - set(dict(SERVICES)))
    if unknown:
        parser.error(f"unknown services: {', '.join(unknown)} (known: {', '.join(dict(SERVICES))})")
    policy = Policy(
        max_restarts=args.max_restarts, window=args.restart_window, hung_after=args.hung_after
    )
    args.listen = args.listen or (
        security.DEFAULT_SECURE_ENDPOINT if args.secure else "tcp/127.0.0.1:7447"
    )
    if args.secure and not args.listen.startswith("tls/"):
        parser.error(f"--secure speaks TLS only: --listen {args.listen} must be tls/HOST:PORT")
    if not args.secure:
        log.warning(
            "OPEN bus on %s: no TLS, no authentication, no access control; for development "
            "on loopback only (deploy with --secure DIR, made by `grasp certs --out DIR`)",
            args.listen,
        )
    stack = Stack(
        args.listen,
        services,
        {"sim": args.sim_args.split()},
        not args.no_router,
        args.log_dir,
        policy,
        secure=args.secure,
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
            if args.secure:
                env[security.ENV_SECURE] = args.secure
            child = subprocess.Popen(args.then, shell=True, env=env)
            while child.poll() is None and not stop.is_set():
                stack.supervise()
                time.sleep(0.1)
            if child.poll() is None:
                child.terminate()
                child.wait()
            code = child.returncode
        else:
            while not stop.wait(0.2):
                stack.supervise()
    except BusError as err:
        log.error("%s", err)
        code = 1
    finally:
        stack.stop()
        log.info("stack stopped")
    return code


if __name__ == "__main__":
    raise SystemExit(main())
