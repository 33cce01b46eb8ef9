import argparse
import json

import pytest

from grasp_runtime.config import DEFAULT_ENDPOINT, add_zenoh_args, config_from_args, make_config


def _get(conf, key):
    return json.loads(conf.get_json(key))


def test_defaults_are_client_to_local_router_without_multicast(monkeypatch):
    monkeypatch.delenv("GRASP_ZENOH_CONNECT", raising=False)
    conf = make_config()
    assert _get(conf, "mode") == "client"
    assert _get(conf, "connect/endpoints") == [DEFAULT_ENDPOINT]
    assert _get(conf, "scouting/multicast/enabled") is False
    assert _get(conf, "connect/timeout_ms") == {"client": -1}


def test_env_then_flags(monkeypatch):
    monkeypatch.setenv("GRASP_ZENOH_CONNECT", "tcp/zenoh:7447,tcp/10.0.0.2:7447")
    assert _get(make_config(), "connect/endpoints") == ["tcp/zenoh:7447", "tcp/10.0.0.2:7447"]
    parser = add_zenoh_args(argparse.ArgumentParser())
    args = parser.parse_args(["-e", "tcp/127.0.0.1:9000", "--cfg", "transport/link/tx/lease:3000"])
    conf = config_from_args(args)
    assert _get(conf, "connect/endpoints") == ["tcp/127.0.0.1:9000"]
    assert _get(conf, "transport/link/tx/lease") == 3000


def test_bad_cfg_item_is_explained():
    with pytest.raises(ValueError, match="KEY:VALUE"):
        make_config(cfg=["no-colon"])
