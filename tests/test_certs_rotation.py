"""Key rotation and revocation with real processes: a secure router and a client per identity.

`grasp certs --rotate` / `--revoke` change the files; the router (grasp_ops.router) picks them
up on SIGHUP. Each check opens a real client session with the files a process would hold.
"""

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from grasp_bus import keys
from grasp_bus.errors import BusError
from grasp_bus.messages import HealthReply, HealthRequest
from grasp_operator.certs import make_certs
from grasp_ops.testing import start_router, wait_port
from grasp_runtime import security
from grasp_runtime.client import call_retry
from grasp_runtime.config import make_config

CLIENTS = ("sim", "detector", "detector-2", "angle", "planner", "operator")


@pytest.fixture
def bus(tmp_path):
    certs = tmp_path / "certs"
    make_certs(certs, names=["detector-2"])
    endpoint, proc = start_router(str(tmp_path / "router.log"), secure=str(certs))
    try:
        yield certs, endpoint, proc
    finally:
        proc.stop()
    assert proc.proc.returncode == 0, proc.log()  # SIGTERM after reloads: a clean exit


def _conf(endpoint: str, d: Path, identity: str) -> zenoh.Config:
    return make_config(connect=[endpoint], connect_timeout=3, secure=str(d), identity=identity)


def _health(s: zenoh.Session, startup: float = 0.0) -> HealthReply:
    key = keys.key("router", keys.HEALTH)
    return call_retry(s, key, HealthRequest(), HealthReply, timeout=3, startup=startup)


def _works(endpoint: str, d: Path, identity: str) -> bool:
    """Whether ``identity`` with the files in ``d`` opens a session and is allowed to call."""
    try:
        with zenoh.open(_conf(endpoint, d, identity)) as s:
            return _health(s, startup=3).service == "grasp-router"
    except (zenoh.ZError, BusError):
        return False


def _keep(certs: Path, identity: str, dest: Path) -> Path:
    """A copy of the files one process holds (the CA and its own), as a client machine has."""
    dest.mkdir()
    for name in ("ca.pem", f"{identity}.pem", f"{identity}.key", f"{identity}.password"):
        shutil.copy2(certs / name, dest / name)
    return dest


def _certs(certs: Path, *args: str) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "grasp_operator", "certs", "--out", str(certs), *args],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr


def _reload(proc, endpoint: str) -> None:
    """SIGHUP the router and wait until it serves again with the new files."""
    before = proc.log().count("grasp-router reloaded")
    os.kill(proc.pid, signal.SIGHUP)
    deadline = time.monotonic() + 15
    while proc.log().count("grasp-router reloaded") == before:
        assert proc.alive() and time.monotonic() < deadline, proc.log()
        time.sleep(0.1)
    wait_port(int(endpoint.rsplit(":", 1)[1]))


def _reconnected(s: zenoh.Session, within: float) -> bool:
    deadline = time.monotonic() + within
    while time.monotonic() < deadline:
        try:
            if _health(s).service == "grasp-router":
                return True
        except BusError:
            pass
        time.sleep(0.2)
    return False


def test_rotate_refuses_the_old_planner_and_admits_the_new_one(bus, tmp_path):
    certs, ep, router = bus
    assert all(_works(ep, certs, n) for n in CLIENTS)
    old = _keep(certs, "planner", tmp_path / "old-planner")
    sim = zenoh.open(_conf(ep, certs, "sim"))  # a running service, across the reload
    planner = zenoh.open(_conf(ep, certs, "planner"))  # holds the old password in memory
    try:
        _certs(certs, "--rotate", "planner")
        assert _works(ep, old, "planner")  # the router has not reloaded yet
        _reload(router, ep)
        assert not _works(ep, old, "planner"), "the old planner password still logs in"
        wrong = _keep(certs, "planner", tmp_path / "new-cert-old-password")
        shutil.copy2(old / "planner.password", wrong / "planner.password")
        assert not _works(ep, wrong, "planner")
        assert all(_works(ep, certs, n) for n in CLIENTS)  # the new planner and the others
        assert _reconnected(sim, 10), "the sim's session did not come back after the reload"
        assert not _reconnected(planner, 3)  # a rotated process must restart with its new files
    finally:
        sim.close()
        planner.close()


def test_revoke_refuses_detector_2_while_the_others_connect(bus, tmp_path):
    certs, ep, router = bus
    held = _keep(certs, "detector-2", tmp_path / "detector-2")  # what its machine still has
    session = zenoh.open(_conf(ep, held, "detector-2"))
    try:
        assert _health(session, startup=3).service == "grasp-router"
        _certs(certs, "--revoke", "detector-2")
        _reload(router, ep)
        # its open session is cut at the reload and cannot log in again
        assert not _reconnected(session, 4)
    finally:
        session.close()
    t0 = time.monotonic()
    with pytest.raises(zenoh.ZError):
        zenoh.open(_conf(ep, held, "detector-2")).close()
    assert time.monotonic() - t0 < 10
    assert all(_works(ep, certs, n) for n in CLIENTS if n != "detector-2")
    # its certificate is still signed by the CA (Zenoh 1.10's TLS has no revocation list):
    # with another identity's valid password it logs in as nobody, and may do nothing
    stolen = _keep(certs, "detector", tmp_path / "stolen")
    for ext in ("pem", "key"):
        shutil.copy2(held / f"detector-2.{ext}", stolen / f"detector.{ext}")
    assert not _works(ep, stolen, "detector")
    # the issuing directory says what happened, before anything goes on the wire
    with pytest.raises(PermissionError, match="was revoked"):
        _conf(ep, certs, "detector-2")
    assert "detector-2" not in (certs / security.USRPWD_FILE).read_text()


def test_a_reload_with_a_broken_directory_keeps_the_old_config(bus):
    certs, ep, router = bus
    dictionary = certs / security.USRPWD_FILE
    dictionary.rename(certs / "moved")
    os.kill(router.pid, signal.SIGHUP)
    deadline = time.monotonic() + 10
    while "reload refused" not in router.log():
        assert router.alive() and time.monotonic() < deadline, router.log()
        time.sleep(0.1)
    assert "usrpwd.txt is missing" in router.log()
    (certs / "moved").rename(dictionary)
    assert _works(ep, certs, "planner")


def test_a_cli_of_a_revoked_identity_says_it_cannot_log_in(bus, tmp_path):
    certs, ep, router = bus
    held = _keep(certs, "detector-2", tmp_path / "detector-2")
    _certs(certs, "--revoke", "detector-2")
    _reload(router, ep)
    r = subprocess.run(
        [sys.executable, "-m", "grasp_operator", "-e", ep, "--secure", str(held)]
        + ["--identity", "detector-2", "--connect-timeout", "3", "status"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 3, r.stderr
    assert "revoked" in r.stderr and "detector-2" in r.stderr, r.stderr


def test_a_running_secure_stack_picks_after_a_revocation_and_reload(tmp_path):
    """The reload drops every link for a moment; the stack's services come back and pick."""
    from stacks import LocalStack

    certs = tmp_path / "certs"
    make_certs(certs, names=["detector-2"])
    (tmp_path / "stack").mkdir()
    stack = LocalStack(tmp_path / "stack", secure=str(certs))
    try:
        held = _keep(certs, "detector-2", tmp_path / "detector-2")
        _certs(certs, "--revoke", "detector-2")
        _reload(stack.router, stack.endpoint)
        assert not _works(stack.endpoint, held, "detector-2")
        stack.reset(4400)
        res = stack.pick("cylinder", place_back=False)
        assert res.success, res.error
        assert stack.lifted("cylinder") > 0.08
        assert all(p.alive() for p in stack.procs()), "a service died at the reload"
    finally:
        stack.close()
