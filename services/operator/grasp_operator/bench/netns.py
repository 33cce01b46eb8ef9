"""A service behind a network link of its own: a network namespace joined by a veth pair.

Tests use it to put one zgrasp service "on another machine": the process runs inside a fresh
network namespace (``argv()``), reaches the router only over a veth pair with private /30
addresses, and the link can be cut and restored (``cut()`` / ``restore()``) as a pulled cable
would be: no RST, no FIN, packets just stop arriving.

Only what this module creates is ever touched: its own namespace (named with the pid) and its
own veth pair. ``close()`` deletes both; it is idempotent and safe after a half-done setup.
Needs root and iproute2; ``available()`` says whether this machine allows it, and why not.

Example::

    with NetnsLink() as link:
        proc = subprocess.Popen(link.argv(["python", "-m", "grasp_detector.main",
                                           "-e", f"tcp/{link.host_addr}:7447"]))
        link.cut()
        link.restore()
"""

from __future__ import annotations

import itertools
import os
import re
import shutil
import subprocess
from types import TracebackType

PREFIX = "10.213"  # 10.213.X.0/30: .1 on the root side, .2 inside the namespace
_counter = itertools.count()


class NetnsError(RuntimeError):
    """An ``ip`` command failed; the message names the command and what it printed."""


def _ip(*args: str, check: bool = True, timeout: float = 10.0) -> subprocess.CompletedProcess:
    """Run ``ip ARGS``; raise NetnsError with its stderr when it fails and ``check`` is set."""
    argv = ["ip", *args]
    try:
        done = subprocess.run(argv, capture_output=True, text=True, timeout=timeout, check=False)
    except (OSError, subprocess.TimeoutExpired) as err:
        raise NetnsError(f"`{' '.join(argv)}` could not run: {err}") from err
    if check and done.returncode != 0:
        raise NetnsError(
            f"`{' '.join(argv)}` failed with exit code {done.returncode}: "
            f"{(done.stderr or done.stdout).strip()}"
        )
    return done


def _used_subnets() -> set[int]:
    """Third octets X of every 10.213.X.* IPv4 address already on this host's root namespace."""
    out = _ip("-4", "-o", "addr", "show", check=False).stdout
    return {int(m) for m in re.findall(rf"inet {re.escape(PREFIX)}\.(\d+)\.", out)}


class NetnsLink:
    """A network namespace joined to the root namespace by a veth pair with /30 addresses.

    Attributes:
        name: the namespace (``zgrasp-<pid>-<n>``).
        host_if: the veth end in the root namespace (the one ``cut()`` takes down).
        ns_if: the veth end inside the namespace.
        host_addr: the root side's address, e.g. ``10.213.X.1`` (listen here).
        ns_addr: the namespace side's address, e.g. ``10.213.X.2``.
    """

    def __init__(self, subnet: int | None = None) -> None:
        """Create the namespace, the veth pair and the addresses; undo all of it on failure.

        Args:
            subnet: the third octet X of 10.213.X.0/30; default: one derived from the pid
                that no address on this host uses yet.
        """
        pid = os.getpid()
        n = next(_counter)
        self.name = f"zgrasp-{pid}-{n}"
        self.host_if = f"zg{pid:x}n{n}h"[:15]
        self.ns_if = f"zg{pid:x}n{n}p"[:15]
        if subnet is None:
            used = _used_subnets()
            free = [x for x in ((pid + n + i) % 254 + 1 for i in range(254)) if x not in used]
            if not free:
                raise NetnsError(f"every {PREFIX}.X.0/30 subnet is in use on this host")
            subnet = free[0]
        if not 0 <= subnet <= 255:
            raise ValueError(f"subnet must be 0..255, got {subnet}")
        self.subnet = subnet
        self.host_addr = f"{PREFIX}.{subnet}.1"
        self.ns_addr = f"{PREFIX}.{subnet}.2"
        self._made_ns = False
        self._made_veth = False
        self._closed = False
        try:
            self._setup()
        except BaseException:
            self.close()
            raise

    def _setup(self) -> None:
        _ip("netns", "add", self.name)
        self._made_ns = True
        _ip("link", "add", self.host_if, "type", "veth", "peer", "name", self.ns_if)
        self._made_veth = True
        _ip("link", "set", self.ns_if, "netns", self.name)
        _ip("addr", "add", f"{self.host_addr}/30", "dev", self.host_if)
        _ip("-n", self.name, "addr", "add", f"{self.ns_addr}/30", "dev", self.ns_if)
        _ip("-n", self.name, "link", "set", "lo", "up")
        _ip("-n", self.name, "link", "set", self.ns_if, "up")
        _ip("link", "set", self.host_if, "up")

    # --- use -----------------------------------------------------------------------------------

    def argv(self, cmd: list[str]) -> list[str]:
        """``cmd`` run inside the namespace (``ip netns exec`` execs it: same pid)."""
        return ["ip", "netns", "exec", self.name, *cmd]

    def cut(self) -> None:
        """Take the root-side end down: the link is cut, silently, in both directions."""
        _ip("link", "set", self.host_if, "down")

    def restore(self) -> None:
        """Bring the root-side end up again (its address and route come back with it)."""
        _ip("link", "set", self.host_if, "up")

    def is_up(self) -> bool:
        """Whether the root-side end is administratively up."""
        out = _ip("-o", "link", "show", "dev", self.host_if, check=False).stdout
        m = re.search(r"<([^>]*)>", out)
        return bool(m and "UP" in m.group(1).split(","))

    # --- teardown ------------------------------------------------------------------------------

    def close(self) -> None:
        """Delete the veth pair and the namespace (idempotent; only what this object made).

        Processes still inside the namespace keep it alive in the kernel after the name is
        gone, without any link: stop them first.
        """
        if self._closed:
            return
        errors: list[str] = []
        if (
            self._made_veth
            and _ip("link", "show", "dev", self.host_if, check=False).returncode == 0
        ):
            try:
                _ip("link", "del", self.host_if)  # takes its peer with it
            except NetnsError as err:
                errors.append(str(err))
        self._made_veth = False
        if self._made_ns and os.path.exists(f"/var/run/netns/{self.name}"):
            try:
                _ip("netns", "del", self.name)
            except NetnsError as err:
                errors.append(str(err))
        self._made_ns = False
        self._closed = True
        if errors:
            raise NetnsError("; ".join(errors))

    def __enter__(self) -> NetnsLink:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return (
            f"NetnsLink({self.name}: {self.host_if} {self.host_addr} <-> "
            f"{self.ns_if} {self.ns_addr})"
        )


def available() -> tuple[bool, str]:
    """Whether namespaces with veth links can be made here: ``(ok, why not)``.

    Checks root, iproute2, and makes (then deletes) a trial NetnsLink.
    """
    if os.name != "posix" or not os.path.isdir("/proc/self/ns"):
        return False, "not Linux: network namespaces need Linux"
    if os.geteuid() != 0:
        return False, "network namespaces need root (euid is not 0)"
    if shutil.which("ip") is None:
        return False, "iproute2's `ip` is not installed"
    try:
        NetnsLink().close()
    except NetnsError as err:
        return False, f"cannot make a network namespace with a veth link here: {err}"
    return True, ""
