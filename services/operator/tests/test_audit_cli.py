"""``grasp audit``'s --since and the caller the CLI writes (the bus part is tests/test_audit.py)."""

import pytest

from grasp_bus.messages import MAX_CALLER, ResetRequest, decode, encode
from grasp_operator.audit import parse_since, who
from grasp_operator.status import UsageError


def test_since_takes_seconds_ago_or_an_iso_time():
    assert parse_since(None) == 0.0
    assert parse_since("300", now=1000.0) == 700.0
    assert parse_since("2026-12-18T22:00:00") == parse_since("2026-12-18T22:00:00+00:00")
    assert parse_since("2026-12-18T23:00:00+01:00") == parse_since("2026-12-18T22:00:00Z")
    for bad in ("yesterday", "-5", "nan"):
        with pytest.raises(UsageError, match="--since"):
            parse_since(bad)


def test_the_cli_names_itself_within_the_limit_and_the_bus_refuses_longer_names():
    name = who("reset")
    assert name.startswith("grasp reset (") and len(name) <= MAX_CALLER
    decode(encode(ResetRequest(seed=1, caller=name)), ResetRequest)
    with pytest.raises(Exception, match="caller must be at most"):
        decode(encode(ResetRequest(seed=1, caller="x" * (MAX_CALLER + 1))), ResetRequest)
