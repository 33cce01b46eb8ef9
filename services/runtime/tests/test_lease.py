"""The motion lease (grasp_runtime.motion): owner gone, heartbeat missed, deadline, lag.

The Lease rules alone, then the whole loop over a real router: a MotionCaller's heartbeats
and liveliness tokens reaching a sim-side lease (a stand-in for grasp-sim's control loop that
checks the lease each step, as grasp_sim.control does). Every wait leaves at least 3x margin
over the heartbeat timeout, heartbeat period or deadline it waits on.
"""

import threading
import time

import pytest
import zenoh

from grasp_bus import keys
from grasp_bus.errors import BusError, ErrorCode, Reason
from grasp_bus.messages import GripperReply, GripperRequest, Heartbeat, decode
from grasp_runtime.client import call
from grasp_runtime.config import make_config
from grasp_runtime.motion import HEARTBEAT_PERIOD, HEARTBEAT_TIMEOUT, Lease, MotionCaller
from grasp_runtime.presence import presence_of
from grasp_runtime.server import Handler, Service

OWNER = "grasp/operator/v3/alive/lease-test"
HOLD = 2.0  # s each stand-in motion lasts when nothing stops it


def test_heartbeats_keep_a_lease_and_silence_ends_it():
    lease = Lease([OWNER], "m1", heartbeat_timeout=0.2, duration=30)
    end = time.monotonic() + 0.6
    while time.monotonic() < end:  # beats every 0.05 s: 4x inside the 0.2 s timeout
        lease.beat()
        assert lease.check() is None
        time.sleep(0.05)
    time.sleep(0.6)  # 3x the timeout without a beat
    assert "no heartbeat from its owner" in (lease.check() or "")


def test_the_deadline_ends_a_lease_despite_heartbeats():
    lease = Lease([OWNER], "m2", heartbeat_timeout=5.0, duration=0.1, margin=0.1)
    assert lease.deadline - lease.started == pytest.approx(0.21)
    assert lease.check() is None
    end = time.monotonic() + 0.7  # 3x the 0.21 s allowed
    while time.monotonic() < end:
        lease.beat()
        time.sleep(0.05)
    assert "its deadline passed" in (lease.check() or "")


def test_only_an_owner_leaving_ends_a_lease_and_the_first_reason_wins():
    lease = Lease([OWNER, "grasp/planner/v3/alive/p1"], "m3", heartbeat_timeout=5, duration=30)
    lease.owner_gone("grasp/detector/v3/alive/d1")
    assert lease.check() is None
    lease.owner_gone("grasp/planner/v3/alive/p1")
    lease.fail("a later reason")
    why = lease.check()
    assert why and "grasp/planner/v3/alive/p1 went away" in why


def test_a_stalled_sim_ends_a_real_time_motion():
    lease = Lease([OWNER], "m4", heartbeat_timeout=5, duration=30)
    assert lease.check(behind_s=Lease.LAG_LIMIT / 2) is None
    assert "behind its schedule" in (lease.check(behind_s=Lease.LAG_LIMIT * 1.5) or "")


class _LeasedSim:
    """A stand-in grasp-sim: each gripper motion lasts HOLD s unless its lease says stop."""

    def __init__(self, session: zenoh.Session) -> None:
        self.lease: Lease | None = None
        self._sub = session.declare_subscriber(keys.SIM_HEARTBEAT, self._on_beat)
        presence_of(session).on_departure(self._on_departure)
        self.service = Service(session, "sim", {"gripper": Handler(GripperRequest, self._move)})

    def _on_beat(self, sample: zenoh.Sample) -> None:
        beat = decode(sample.payload.to_bytes(), Heartbeat)
        if self.lease is not None and beat.motion_id == self.lease.motion_id:
            self.lease.beat()

    def _on_departure(self, token: str) -> None:
        if self.lease is not None:
            self.lease.owner_gone(token)

    def _move(self, req: GripperRequest) -> GripperReply:
        self.lease = Lease(req.owner, req.motion_id, req.heartbeat_timeout, duration=HOLD)
        end = time.monotonic() + HOLD
        while time.monotonic() < end:
            why = self.lease.check()
            if why:
                raise BusError(ErrorCode.FAILED, f"motion stopped: {why}")
            time.sleep(0.02)
        return GripperReply(command=req.command, opening=0.05)

    def close(self) -> None:
        self.service.close()
        self._sub.undeclare()


@pytest.fixture
def sim(router):
    with zenoh.open(make_config(connect=[router])) as s:
        fake = _LeasedSim(s)
        yield fake
        fake.close()


@pytest.fixture
def caller(session, sim):
    token = session.liveliness().declare_token(OWNER)
    deadline = time.monotonic() + 10
    while not presence_of(session).instances("sim"):
        assert time.monotonic() < deadline, "the stand-in sim never appeared"
        time.sleep(0.05)
    mc = MotionCaller(session, OWNER)
    yield mc
    mc.close()
    token.undeclare()


def test_heartbeats_carry_a_motion_over_the_bus(caller):
    assert HEARTBEAT_TIMEOUT >= 3 * HEARTBEAT_PERIOD
    rep = caller.gripper(GripperRequest(command="close"), timeout=10)
    assert rep.opening == 0.05


def test_the_owner_leaving_stops_the_motion(caller, router):
    with zenoh.open(make_config(connect=[router])) as other:
        requester = "grasp/operator/v3/alive/lease-requester"
        token = other.liveliness().declare_token(requester)
        time.sleep(0.3)  # the token reaches the sim before the motion starts
        threading.Timer(0.4, token.undeclare).start()
        t0 = time.monotonic()
        with pytest.raises(BusError) as e:
            caller.gripper(GripperRequest(command="close"), timeout=10, on_behalf_of=[requester])
    assert e.value.reason == Reason.ERROR_REPLY and e.value.code == ErrorCode.FAILED
    assert f"its owner {requester} went away" in e.value.message
    assert time.monotonic() - t0 < HOLD  # stopped, not finished


def test_missing_heartbeats_stop_the_motion(session, caller):
    """A caller that sends no heartbeats (frozen, cut off): stopped after its timeout."""
    req = GripperRequest(command="close", owner=[OWNER], motion_id="silent", heartbeat_timeout=0.2)
    t0 = time.monotonic()
    with pytest.raises(BusError) as e:
        call(session, keys.key("sim", "gripper"), req, GripperReply, timeout=10, retry=False)
    waited = time.monotonic() - t0
    assert "no heartbeat from its owner" in e.value.message
    assert waited < HOLD  # 0.2 s timeout, motion of 2 s: over 3x margin either side
