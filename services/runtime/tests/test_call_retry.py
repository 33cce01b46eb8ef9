"""call_retry: what it asks again and what not, decided by BusError.reason, on a real router.

Each test serves its own service name, so no instance cache or suspect list of another test
leaks in. A service that "dies" is a real process killed with SIGKILL.
"""

import os
import signal
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from grasp_bus import keys
from grasp_bus.errors import BusError, ErrorCode, Reason
from grasp_bus.messages import GripperReply, GripperRequest
from grasp_ops.launch import Proc
from grasp_runtime.client import IDEMPOTENT, call, call_retry, retries
from grasp_runtime.config import make_config
from grasp_runtime.presence import presence_of
from grasp_runtime.server import Handler, Service

SLOW_SERVER = str(Path(__file__).with_name("slow_server.py"))
REQ = GripperRequest(command="open", owner=["grasp/operator/v3/alive/test"], motion_id="t")


def _opened(req: GripperRequest) -> GripperReply:
    return GripperReply(command=req.command, opening=0.05)


class _Served:
    """An in-process instance of ``name`` on its own session, started now or after a delay."""

    def __init__(self, router: str, name: str, handlers: dict[str, Handler], delay: float = 0):
        self.router, self.name, self.handlers = router, name, handlers
        self.session: zenoh.Session | None = None
        self.service: Service | None = None
        self._timer = threading.Timer(delay, self._start)
        self._timer.start()

    def _start(self) -> None:
        self.session = zenoh.open(make_config(connect=[self.router]))
        self.service = Service(self.session, self.name, self.handlers)

    def close(self) -> None:
        self._timer.cancel()
        self._timer.join()
        if self.service is not None:
            self.service.close()
        if self.session is not None:
            self.session.close()


@pytest.fixture
def serve(router):
    made: list[_Served] = []

    def _serve(name: str, handlers: dict[str, Handler], delay: float = 0.0) -> _Served:
        made.append(_Served(router, name, handlers, delay))
        return made[-1]

    yield _serve
    for s in made:
        s.close()


@pytest.fixture
def slow_process(router, tmp_path):
    procs: list[Proc] = []

    def _start(name: str, session: zenoh.Session) -> Proc:
        proc = Proc([sys.executable, SLOW_SERVER, router, name], log_path=str(tmp_path / name))
        procs.append(proc)
        deadline = time.monotonic() + 30
        while not presence_of(session).refresh(name, timeout=0.5):
            assert proc.alive() and time.monotonic() < deadline, proc.log()
        while not presence_of(session).instances(name):  # the cache call() reads
            assert time.monotonic() < deadline
            time.sleep(0.05)
        return proc

    yield _start
    for p in procs:
        p.stop()


def _kill_when_busy(proc: Proc) -> threading.Thread:
    """SIGKILL the process once its handler has the query (mid-call, whatever the load)."""

    def kill() -> None:
        deadline = time.monotonic() + 30
        while "busy" not in proc.log() and time.monotonic() < deadline:
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)

    t = threading.Thread(target=kill)
    t.start()
    return t


@pytest.mark.parametrize("resource", ["estimate", "gripper"])
def test_retries_by_reason(resource):
    """Nobody on the bus: always; gone or zero replies: idempotent only; the rest: never."""
    idem = resource in IDEMPOTENT
    assert retries(Reason.NOBODY, resource)
    assert retries(Reason.GONE, resource) == idem
    assert retries(Reason.ZERO_REPLIES, resource) == idem
    for never in (Reason.TIMEOUT, Reason.ERROR_REPLY, Reason.NO_ROUTER, Reason.NOT_SENT, None):
        assert not retries(never, resource)


def test_nobody_is_retried_until_the_service_starts(session, serve):
    """Even a motion (gripper) is asked again while no instance holds a token."""
    key = keys.key("rtlate", "gripper")
    with pytest.raises(BusError) as e:
        call(session, key, REQ, GripperReply, timeout=2)
    assert e.value.reason == Reason.NOBODY and e.value.code == ErrorCode.NO_REPLY
    serve("rtlate", {"gripper": Handler(GripperRequest, _opened)}, delay=1.0)
    t0 = time.monotonic()
    rep = call_retry(session, key, REQ, GripperReply, timeout=5, startup=20)
    assert rep.opening == 0.05 and time.monotonic() - t0 >= 0.9


def test_nobody_gives_up_after_startup(session):
    t0 = time.monotonic()
    with pytest.raises(BusError) as e:
        call_retry(session, keys.key("rtnever", "estimate"), REQ, GripperReply, 2, startup=1.0)
    assert e.value.reason == Reason.NOBODY
    assert 1.0 <= time.monotonic() - t0 < 10


def _counting(calls: list[float], fn):
    def handler(req: GripperRequest) -> GripperReply:
        calls.append(time.monotonic())
        return fn(req)

    return handler


def test_timeout_is_not_retried(session, serve):
    calls: list[float] = []

    def slow(req: GripperRequest) -> GripperReply:
        time.sleep(1.5)
        return _opened(req)

    serve("rttimeout", {"estimate": Handler(GripperRequest, _counting(calls, slow))})
    key = keys.key("rttimeout", "estimate")
    with pytest.raises(BusError) as e:
        call_retry(session, key, REQ, GripperReply, timeout=0.3, startup=20)
    assert e.value.reason == Reason.TIMEOUT and e.value.code == ErrorCode.TIMEOUT
    time.sleep(2.0)  # a second query would have reached the handler by now
    assert len(calls) == 1


def test_error_reply_is_not_retried(session, serve):
    calls: list[float] = []

    def missing(req: GripperRequest) -> GripperReply:
        raise BusError(ErrorCode.NOT_FOUND, "no such thing")

    serve("rterror", {"estimate": Handler(GripperRequest, _counting(calls, missing))})
    key = keys.key("rterror", "estimate")
    t0 = time.monotonic()
    with pytest.raises(BusError) as e:
        call_retry(session, key, REQ, GripperReply, timeout=5, startup=20)
    assert e.value.reason == Reason.ERROR_REPLY and e.value.code == ErrorCode.NOT_FOUND
    assert "no such thing" in e.value.message and len(calls) == 1
    assert time.monotonic() - t0 < 10  # not retried for the 20 s of startup


def test_gone_during_a_motion_is_not_retried(session, slow_process):
    proc = slow_process("rtgonemotion", session)
    killer = _kill_when_busy(proc)
    t0 = time.monotonic()
    with pytest.raises(BusError) as e:
        call_retry(session, keys.key("rtgonemotion", "gripper"), REQ, GripperReply, 20, 20)
    killer.join()
    assert e.value.reason == Reason.GONE, e.value.message
    assert time.monotonic() - t0 < 10  # ended by the token's departure, not the 20 s timeout


def test_gone_during_an_idempotent_call_is_retried(session, slow_process, router, serve):
    proc = slow_process("rtgoneidem", session)
    killer = _kill_when_busy(proc)
    t0 = time.monotonic()
    done: list[GripperReply] = []
    caller = threading.Thread(
        target=lambda: done.append(
            call_retry(session, keys.key("rtgoneidem", "estimate"), REQ, GripperReply, 20, 20)
        )
    )
    caller.start()
    killer.join()  # the first instance died mid-call; a second one comes up only now
    serve("rtgoneidem", {"estimate": Handler(GripperRequest, _opened)})
    caller.join(timeout=30)
    assert done and done[0].opening == 0.05 and not proc.alive()
    assert time.monotonic() - t0 < 15


def test_a_lost_router_is_not_retried(tmp_path):
    from grasp_ops.launch import start_router

    endpoint, router = start_router(str(tmp_path / "router.log"))
    try:
        with zenoh.open(make_config(connect=[endpoint], connect_timeout=10)) as s:
            deadline = time.monotonic() + 10
            while not s.info.routers_zid():
                assert time.monotonic() < deadline
                time.sleep(0.05)
            router.stop()
            while s.info.routers_zid():  # the session notices its link closed
                assert time.monotonic() < deadline + 10
                time.sleep(0.05)
            t0 = time.monotonic()
            with pytest.raises(BusError) as e:
                call_retry(s, keys.key("rtlost", "estimate"), REQ, GripperReply, 2, startup=20)
        assert e.value.reason == Reason.NO_ROUTER and e.value.service == "router"
        assert time.monotonic() - t0 < 10  # not retried for the 20 s of startup
    finally:
        router.stop()
