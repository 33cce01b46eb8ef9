"""The one health probe (grasp_ops.health): alive, hung and absent, on a real router."""

import os
import threading
import time

import pytest
import zenoh

from grasp_bus import keys
from grasp_bus.errors import Reason
from grasp_bus.messages import GripperReply, GripperRequest
from grasp_ops.health import State, overall, probe, probe_service
from grasp_runtime.client import call_retry, wait_alive
from grasp_runtime.config import make_config
from grasp_runtime.server import Handler, Service

REQ = GripperRequest(command="open", owner=["grasp/operator/v3/alive/test"], motion_id="t")


BUSY = threading.Event()


def _busy(req: GripperRequest) -> GripperReply:
    BUSY.set()
    time.sleep(3.0)
    return GripperReply(command=req.command, opening=0.0)


@pytest.fixture
def one_worker(router):
    """An instance with a single worker: one slow query keeps its health unanswered."""
    with zenoh.open(make_config(connect=[router])) as s:
        svc = Service(s, "probed", {"gripper": Handler(GripperRequest, _busy)}, workers=1)
        yield svc
        svc.close()


def test_alive_hung_absent(session, one_worker):
    wait_alive(session, "probed", timeout=10)
    h = probe(session, "probed", one_worker.instance, timeout=3)
    assert h.state == State.ALIVE and h.pid == os.getpid() and h.uptime_s >= 0
    assert h.as_dict()["pid"] == os.getpid()
    [row] = probe_service(session, "probed", timeout=3)
    assert row.instance == one_worker.instance and overall([row]) == State.ALIVE

    key = keys.key("probed", "gripper")
    busy = threading.Thread(target=call_retry, args=(session, key, REQ, GripperReply, 10))
    busy.start()
    assert BUSY.wait(10)  # the single worker is now asleep for 3 s
    h = probe(session, "probed", one_worker.instance, timeout=0.5)
    busy.join()
    assert h.state == State.HUNG and h.reason == Reason.TIMEOUT and h.pid is None
    assert overall([row, h]) == State.HUNG and h.as_dict()["error"]

    h = probe(session, "probed", "no-such-instance", timeout=1)
    assert h.state == State.ABSENT and h.reason == Reason.ZERO_REPLIES
    assert overall([]) == State.ABSENT and probe_service(session, "nobody", timeout=1) == []


def test_container_healthcheck(router, tmp_path, monkeypatch, capsys):
    """The images' HEALTHCHECK probes the instance its container's service wrote down."""
    from grasp_ops import healthcheck
    from grasp_runtime.server import INSTANCE_FILE_ENV

    path = tmp_path / "instance"
    monkeypatch.setenv(INSTANCE_FILE_ENV, str(path))
    monkeypatch.setenv("GRASP_ZENOH_CONNECT", router)
    assert healthcheck.main(["checked"]) == 1  # no file yet: still starting
    with zenoh.open(make_config(connect=[router])) as s:
        svc = Service(s, "checked", {})
        try:
            assert path.read_text().split() == ["checked", svc.instance]
            assert healthcheck.main(["checked"]) == 0
            assert healthcheck.main(["other"]) == 1
        finally:
            svc.close()
    path.write_text("checked gone-instance\n")
    assert healthcheck.main(["checked"]) == 1
    err = capsys.readouterr().err
    assert "no instance file" in err and "names checked, not other" in err
    assert "grasp-checked gone-instance is absent" in err
