"""First contact (grasp_runtime.connect): a closed port answers fast, in words."""

import time

import pytest

from grasp_ops.testing import free_port
from grasp_runtime.config import make_config
from grasp_runtime.connect import FIRST_CONTACT_S, Unreachable, endpoints_of, open_session


def test_a_closed_port_is_unreachable_within_the_connect_timeout_naming_the_endpoint():
    ep = f"tcp/127.0.0.1:{free_port()}"
    conf = make_config(connect=[ep], connect_timeout=FIRST_CONTACT_S)
    assert endpoints_of(conf) == [ep]
    t0 = time.monotonic()
    with pytest.raises(Unreachable) as e:
        open_session(conf, FIRST_CONTACT_S)
    took = time.monotonic() - t0
    assert took < FIRST_CONTACT_S + 1.0, f"{took:.2f} s"
    text = e.value.explain()
    assert ep in text and "grasp-stack" in text and "docker compose up" in text
    assert "orchestrator.rs" not in text  # zenoh's source location only when asked for
    assert "Unable to connect" in e.value.explain(verbose=True)
