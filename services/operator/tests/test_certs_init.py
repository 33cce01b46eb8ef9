"""The compose init (grasp_operator.certs_init): made once, kept after, one identity per volume."""

import os
import stat

import pytest
import zenoh

from grasp_operator import certs_init
from grasp_runtime import security
from grasp_runtime.config import make_config

UID = os.getuid()  # the owner the files get (10001 in compose, where the init runs as root)


@pytest.fixture
def volumes(tmp_path):
    v = tmp_path / "identities"
    for n in security.IDENTITIES:
        (v / n).mkdir(parents=True)
    return v


def _listing(d):
    return sorted(p.name for p in d.iterdir())


def test_each_volume_gets_only_its_identitys_files(tmp_path, volumes):
    (volumes / "detector" / "planner.key").write_text("left from before")
    r = certs_init.run(tmp_path / "master", volumes, UID)
    assert r["made"] and r["identities"] == sorted(security.IDENTITIES)
    for n in security.IDENTITIES:
        assert _listing(volumes / n) == sorted(certs_init.files_of(n))
        for p in (volumes / n).iterdir():
            assert stat.S_IMODE(p.stat().st_mode) == 0o400 and p.stat().st_uid == UID
            assert p.read_bytes() == (tmp_path / "master" / p.name).read_bytes()
    # least privilege: the detector's volume holds nothing of the planner's (or the router's)
    assert not [p for p in _listing(volumes / "detector") if "planner" in p or "usrpwd" in p]
    assert "usrpwd.txt" in _listing(volumes / "router")


def test_a_rerun_keeps_the_certificates_and_an_incomplete_set_is_completed(tmp_path, volumes):
    master = tmp_path / "master"
    first = certs_init.run(master, volumes, UID)
    assert first["made"] and first["new_ca"]
    again = certs_init.run(master, volumes, UID)
    assert not again["made"] and again["ca_sha256"] == first["ca_sha256"]
    assert set(again["changed"].values()) == {0}
    # a half-made set: grasp certs keeps the CA (ca.key is kept) and re-issues only the
    # identity that lost a file; the router's volume takes its new password
    (master / "planner.key").unlink()
    remade = certs_init.run(master, volumes, UID)
    assert remade["made"] and not remade["new_ca"]
    assert remade["ca_sha256"] == first["ca_sha256"]
    assert remade["changed"]["planner"] >= 2 and remade["changed"]["router"] >= 1
    assert all(remade["changed"][n] == 0 for n in ("sim", "detector", "angle", "operator"))


def test_a_volume_named_after_no_role_is_refused(tmp_path, volumes):
    (volumes / "plannr").mkdir()
    with pytest.raises(ValueError, match="plannr"):
        certs_init.run(tmp_path / "master", volumes, UID)


def test_the_open_override_makes_nothing_and_warns(tmp_path, volumes, capsys):
    assert (
        certs_init.main(["--open", "--master", str(tmp_path / "m"), "--volumes", str(volumes)]) == 0
    )
    assert "OPEN bus" in capsys.readouterr().err and not (tmp_path / "m").exists()


def test_a_router_and_a_client_run_from_their_own_volumes_alone(tmp_path, volumes):
    """What compose mounts is enough: the router's volume for the router, the detector's for it."""
    from grasp_ops.launch import start_router

    certs_init.run(tmp_path / "master", volumes, UID)
    ep, router = start_router(str(tmp_path / "router.log"), secure=str(volumes / "router"))
    try:
        conf = make_config(
            connect=[ep], connect_timeout=10, process="detector", secure=volumes / "detector"
        )
        with zenoh.open(conf) as s:
            assert s.info.routers_zid(), "the detector's session reached no router"
        # the planner's identity cannot be taken from the detector's volume
        with pytest.raises(FileNotFoundError, match="planner"):
            make_config(
                connect=[ep], process="detector", secure=volumes / "detector", identity="planner"
            )
    finally:
        router.stop()
