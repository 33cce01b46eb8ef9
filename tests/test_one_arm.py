"""One pick, one arm (issue 32, item 6): a second sim on the bus is refused, a replacement is used.

Real processes: a stack (tests/stacks.py), a second ``python -m grasp_sim.main`` started on its
router mid-stack, stopped and killed by pid. What the arms did is read from each sim itself,
by its instance key (state and joint trace), not from what the planner says.
"""

import os
import signal
import sys
import time

import numpy as np
import pytest
from stacks import LocalStack

from grasp_bus import keys
from grasp_bus.messages import RobotState, StateRequest, TraceReply, TraceRequest
from grasp_ops.launch import Proc
from grasp_runtime.client import call_retry
from grasp_runtime.presence import presence_of

SEED = 3103  # a cylinder the two-finger gripper picks (test_pick_integration's scene)


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    s = LocalStack(tmp_path_factory.mktemp("onearm"))
    yield s
    s.close()


def _sims(stack, n: int, timeout: float = 60) -> list[str]:
    """Wait until exactly ``n`` sims hold a token; their instance ids."""
    presence = presence_of(stack.session)
    deadline = time.monotonic() + timeout
    while len(sims := presence.refresh("sim")) != n:
        assert time.monotonic() < deadline, f"expected {n} sims on the bus, saw {sims}"
        time.sleep(0.2)
    return sims


def _start_sim(stack) -> Proc:
    log = os.path.join(stack.tmp, f"sim-extra-{time.monotonic_ns()}.log")
    cmd = [sys.executable, "-m", "grasp_sim.main", "-e", stack.endpoint, "--rate", "5"]
    return Proc([*cmd, "--pace", "fast"], log_path=log)


def _state(stack, inst: str) -> RobotState:
    return call_retry(stack.session, keys.SIM_STATE, StateRequest(), RobotState, instance=inst)


def _trace(stack, inst: str, since: float) -> TraceReply:
    req = TraceRequest(since=since)
    return call_retry(stack.session, keys.key("sim", "trace"), req, TraceReply, instance=inst)


def _pick_ok(stack, inst: str) -> None:
    """A pick succeeds, and it moved sim ``inst`` (its trace since the pick is not empty)."""
    stack.reset(SEED, gripper="two")
    t0 = time.time()
    res = stack.pick("cylinder", place_back=False)
    assert res.success, f"{res.error} {[(st.name, st.ok, st.detail) for st in res.stages]}"
    assert len(_trace(stack, inst, t0).q) > 10, f"the pick did not move sim {inst}"


def test_a_second_sim_is_refused_then_a_replacement_is_picked_up(stack):
    (first,) = _sims(stack, 1)
    extra = _start_sim(stack)
    try:
        sims = _sims(stack, 2)
        second = next(s for s in sims if s != first)
        before = {s: np.array(_state(stack, s).q) for s in sims}
        t0 = time.time()
        res = stack.pick("cylinder", place_back=False)
        assert not res.success and res.error.code == "failed", res.error
        msg = res.error.message
        assert first in msg and second in msg and "nothing moved" in msg, msg
        assert [st.name for st in res.stages] == ["describe"], res.stages
        time.sleep(0.3)
        for s in sims:  # neither arm moved: same joints, no control step traced
            assert np.allclose(_state(stack, s).q, before[s], atol=1e-6), f"sim {s} moved"
            assert _trace(stack, s, t0).q == [], f"sim {s} traced motion after the refusal"
    finally:
        extra.stop()  # by its pid (SIGTERM, then SIGKILL)
    assert _sims(stack, 1) == [first]
    _pick_ok(stack, first)

    # the sim dies (SIGKILL by pid) and another takes its place: the next pick uses it
    os.kill(stack.sim.pid, signal.SIGKILL)
    stack.sim.proc.wait(timeout=10)
    stack.sim = _start_sim(stack)
    (replacement,) = _sims(stack, 1)
    assert replacement != first
    _pick_ok(stack, replacement)
