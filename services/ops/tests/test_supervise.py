"""The supervisor's restart policy (grasp_ops.supervise), as data and on a real process.

Policy defaults: a crashed process restarts after 0.5 s, doubling up to 10 s; a 6th end
within 120 s gives it up; restarts older than the window no longer count.
"""

import logging
import os
import signal
import time

import pytest
import zenoh

from grasp_ops.launch import free_port
from grasp_ops.stack import Stack
from grasp_ops.supervise import Child, Policy
from grasp_runtime.config import make_config


def _ends(child: Child, policy: Policy, times: list[float]) -> list[tuple[int, str]]:
    return [child.schedule_restart(policy, "(pid 1) exited with code 1", t) for t in times]


def test_defaults_are_the_documented_policy():
    p = Policy()
    assert (p.backoff, p.max_backoff, p.max_restarts, p.window) == (0.5, 10.0, 5, 120.0)


def test_backoff_doubles_then_gives_up_after_five_in_the_window():
    c, p = Child("sim", ["x"]), Policy()
    events = _ends(c, p, [0.0, 1.0, 2.0, 3.0, 4.0])
    assert [lvl for lvl, _ in events] == [logging.WARNING] * 5
    assert c.due == pytest.approx(4.0 + 8.0)  # due 8 s after the fifth end
    assert [m.rsplit(" in ", 1)[1] for _, m in events] == [
        "0.5 s",
        "1.0 s",
        "2.0 s",
        "4.0 s",
        "8.0 s",
    ]
    assert "restart 5/5" in events[-1][1] and not c.gave_up
    level, msg = c.schedule_restart(p, "(pid 1) exited with code 1", 5.0)
    assert level == logging.ERROR and c.gave_up and c.proc is None
    assert "gave up after 5 restarts in 120 s" in msg


def test_backoff_is_capped_at_max_backoff():
    c, p = Child("sim", ["x"]), Policy(max_restarts=10)
    delays = []
    for t in range(8):
        c.schedule_restart(p, "ended", float(t))
        delays.append(c.due - t)
    assert delays == [0.5, 1.0, 2.0, 4.0, 8.0, 10.0, 10.0, 10.0]


def test_restarts_older_than_the_window_do_not_count():
    c, p = Child("sim", ["x"]), Policy()
    _ends(c, p, [0.0, 1.0, 2.0, 3.0, 4.0])
    level, msg = c.schedule_restart(p, "ended", 125.0)  # the five are over 120 s old
    assert level == logging.WARNING and not c.gave_up
    assert "restart 1/5 in 0.5 s" in msg and c.due == pytest.approx(125.5)


def test_restarts_inside_the_window_still_count():
    c, p = Child("sim", ["x"]), Policy()
    _ends(c, p, [0.0, 100.0, 101.0, 102.0, 103.0])
    level, _ = c.schedule_restart(p, "ended", 119.0)
    assert level == logging.ERROR and c.gave_up


def _wait(pred, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


@pytest.fixture
def router_stack(tmp_path):
    stack = Stack(
        f"tcp/127.0.0.1:{free_port()}",
        [],
        {},
        log_dir=str(tmp_path),
        policy=Policy(max_restarts=2, window=120.0, hung_after=0),
    )
    try:
        stack.start(timeout=30)
        yield stack
    finally:
        stack.stop()


def test_a_killed_process_is_restarted_after_its_backoff_then_given_up(router_stack):
    """The real thing: grasp-stack's router SIGKILLed, restarted (0.5 s, then 1 s), given up."""
    stack = router_stack
    router = stack.child("router")
    for n, delay in ((1, 0.5), (2, 1.0)):
        pid = router.pid
        os.kill(pid, signal.SIGKILL)
        router.proc.wait()
        t0 = time.monotonic()
        _wait(lambda: (stack.supervise(), router.proc is None)[1], 5, "the crash to be seen")
        assert f"restart {n}/2 in {delay:.1f} s" in router.events[-1]
        _wait(lambda: (stack.supervise(), router.pid is not None)[1], 10 + delay, "the restart")
        assert router.pid != pid and time.monotonic() - t0 >= delay - 0.05
    os.kill(router.pid, signal.SIGKILL)
    router.proc.wait()
    _wait(lambda: (stack.supervise(), router.gave_up)[1], 5, "the supervisor to give up")
    assert "gave up after 2 restarts" in router.events[-1]
    assert stack.status()["router"] == {
        "pid": None,
        "restarts": 2,
        "gave_up": True,
        "events": router.events,
    }


def test_a_sighup_reloads_the_router_in_place(router_stack, tmp_path):
    """grasp-router's SIGHUP (how `grasp certs --rotate/--revoke` take effect): same pid,
    a new session on the same port, and the supervisor sees nothing to restart."""
    stack = router_stack
    router = stack.child("router")
    pid, log = router.pid, tmp_path / "router.log"
    os.kill(pid, signal.SIGHUP)
    _wait(lambda: "grasp-router reloaded" in log.read_text(), 15, "the reload")
    for _ in range(10):
        stack.supervise()
        time.sleep(0.1)
    assert router.pid == pid and router.events == []
    with zenoh.open(make_config(connect=[stack.endpoint], connect_timeout=5)) as s:
        assert s.info.routers_zid()
