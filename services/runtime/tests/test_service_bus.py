"""The server/client pair over a real router process."""

import threading
import time

import pytest
import zenoh

from grasp_bus import keys
from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import GripperReply, GripperRequest, encode
from grasp_runtime.client import alive_instances, call, call_retry, count_calls, wait_alive
from grasp_runtime.config import make_config
from grasp_runtime.server import Handler, Service


def _req(command):
    return GripperRequest(command=command, owner=["grasp/operator/v3/alive/test"], motion_id="t")


def _gripper(req):
    if req.command == "close":
        time.sleep(2.0)  # slower than the caller's timeout in test_timeout
    return GripperReply(command=req.command, opening=0.05)


def _boom(req):
    raise RuntimeError("handler bug")


@pytest.fixture
def served(router):
    with zenoh.open(make_config(connect=[router])) as s:
        svc = Service(
            s,
            "testsvc",
            {
                "gripper": Handler(GripperRequest, _gripper, max_payload=1000),
                "boom": Handler(GripperRequest, _boom),
            },
        )
        yield svc
        svc.close()


def _key(resource, version="v3"):
    return keys.key("testsvc", resource, version)


def test_reply_and_liveliness(served, session):
    assert wait_alive(session, "testsvc", timeout=5)[0].endswith(served.instance)
    rep = call_retry(session, _key("gripper"), _req("open"), GripperReply)
    assert rep.opening == 0.05


@pytest.mark.parametrize(
    "key,payload,code,text",
    [
        (_key("gripper", "v9"), None, ErrorCode.VERSION_MISMATCH, "speaks v3"),
        (_key("nothing"), None, ErrorCode.UNKNOWN_RESOURCE, "no resource 'nothing'"),
        (_key("gripper"), b"\x93\x01\x02", ErrorCode.BAD_REQUEST, "not a valid GripperRequest"),
        (_key("gripper"), b"x" * 5000, ErrorCode.PAYLOAD_TOO_LARGE, "exceeds the 1000-byte"),
        (_key("boom"), None, ErrorCode.INTERNAL, "handler bug"),
    ],
)
def test_errors_are_replies_and_service_keeps_serving(served, session, key, payload, code, text):
    call_retry(session, _key("gripper"), _req("open"), GripperReply)
    with pytest.raises(BusError) as e:
        call(session, key, _req("open"), GripperReply, timeout=3, payload=payload)
    assert e.value.code == code and text in e.value.message
    assert "grasp-testsvc" in e.value.message
    assert call(session, _key("gripper"), _req("open"), GripperReply).opening == 0.05


def test_timeout_is_a_failure(served, session):
    call_retry(session, _key("gripper"), _req("open"), GripperReply)
    t0 = time.monotonic()
    with pytest.raises(BusError) as e:
        call(session, _key("gripper"), _req("close"), GripperReply, timeout=0.5)
    assert e.value.code == ErrorCode.TIMEOUT
    assert time.monotonic() - t0 < 1.5


def test_zero_replies_is_a_failure(session):
    with pytest.raises(BusError) as e:
        call(
            session,
            keys.key("nobody", "here"),
            _req("open"),
            GripperReply,
            timeout=1,
        )
    assert e.value.code == ErrorCode.NO_REPLY and "zero replies" in e.value.message


def test_token_goes_when_service_closes(router, session):
    with zenoh.open(make_config(connect=[router])) as s:
        svc = Service(s, "ephemeral", {})
        wait_alive(session, "ephemeral", timeout=5)
        svc.close()
    deadline = time.monotonic() + 5
    while alive_instances(session, "ephemeral") and time.monotonic() < deadline:
        time.sleep(0.1)
    assert alive_instances(session, "ephemeral") == []


def test_concurrent_queries_do_not_block_each_other(served, session):
    call_retry(session, _key("gripper"), _req("open"), GripperReply)
    results = []
    slow = threading.Thread(
        target=lambda: results.append(
            call(session, _key("gripper"), _req("close"), GripperReply, timeout=5)
        )
    )
    slow.start()
    time.sleep(0.2)
    t0 = time.monotonic()
    call(session, _key("gripper"), _req("open"), GripperReply, timeout=5)
    assert time.monotonic() - t0 < 1.0
    slow.join()
    assert results[0].command == "close"


def test_count_calls_counts_its_own_block_only(served, session):
    """Nested blocks each count their calls; a call from another thread counts in none."""
    call_retry(session, _key("gripper"), _req("open"), GripperReply)
    with count_calls() as outer:
        call(session, _key("gripper"), _req("open"), GripperReply)
        with count_calls() as inner:
            call(session, _key("gripper"), _req("open"), GripperReply)
        other = threading.Thread(
            target=call, args=(session, _key("gripper"), _req("open"), GripperReply)
        )
        other.start()
        other.join()
    assert (inner.calls, outer.calls) == (1, 2) and outer.by_resource == {"gripper": 2}
    assert outer.bytes_out == 2 * len(encode(_req("open"))) and outer.bytes_in > 0
    assert outer.totals() == {"calls": 2, "bytes_out": outer.bytes_out, "bytes_in": outer.bytes_in}
