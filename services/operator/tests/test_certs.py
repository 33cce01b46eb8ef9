"""grasp certs: what it writes, with which modes; reruns keep, --rotate and --revoke change one."""

import json
import stat
import subprocess
import sys

import pytest

from grasp_operator.certs import make_certs
from grasp_runtime import security


def _mode(p) -> int:
    return stat.S_IMODE(p.stat().st_mode)


def test_every_identity_gets_a_cert_a_0600_key_and_a_password(tmp_path):
    out = tmp_path / "certs"
    res = make_certs(out, names=["detector-2"])
    assert res["identities"] == [*security.IDENTITIES, "detector-2"]
    assert _mode(out) == 0o700
    for n in res["identities"]:
        assert b"BEGIN CERTIFICATE" in (out / f"{n}.pem").read_bytes()
        assert b"PRIVATE KEY" in (out / f"{n}.key").read_bytes()
        assert _mode(out / f"{n}.key") == 0o600 and _mode(out / f"{n}.password") == 0o600
        assert len((out / f"{n}.password").read_text().strip()) >= 24
    assert _mode(out / "usrpwd.txt") == 0o600 and _mode(out / "zenohd.json5") == 0o600
    lines = (out / "usrpwd.txt").read_text().splitlines()
    assert sorted(line.split(":")[0] for line in lines) == sorted(res["identities"])
    acl = json.loads((out / "access_control.json5").read_text())
    assert acl["default_permission"] == "deny"
    assert {s["id"] for s in acl["subjects"]} == set(res["identities"])


def test_certificates_name_their_identity_and_the_router_hosts(tmp_path):
    from cryptography import x509

    make_certs(tmp_path, hosts=["localhost", "127.0.0.1", "robot.lan"])
    cert = x509.load_pem_x509_certificate((tmp_path / "router.pem").read_bytes())
    cn = cert.subject.get_attributes_for_oid(x509.oid.NameOID.COMMON_NAME)[0].value
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert cn == "router" and "robot.lan" in san.get_values_for_type(x509.DNSName)
    ca = x509.load_pem_x509_certificate((tmp_path / "ca.pem").read_bytes())
    cert.verify_directly_issued_by(ca)


def _files(d) -> dict:
    return {p.name: p.read_bytes() for p in d.iterdir() if p.is_file()}


def test_a_rerun_keeps_everything_and_makes_only_what_is_missing(tmp_path):
    first = make_certs(tmp_path, names=["operator-console"])
    assert first["ca"] == "made" and first["kept"] == [] and _mode(tmp_path / "ca.key") == 0o600
    before = _files(tmp_path)
    again = make_certs(tmp_path)  # what the compose init does on every `up`
    assert again["ca"] == "kept" and again["made"] == again["rotated"] == []
    assert "operator-console" in again["kept"] and again["reload"] == ""
    assert _files(tmp_path) == before
    (tmp_path / "detector.key").unlink()
    (tmp_path / "angle.password").write_text("")
    res = make_certs(tmp_path)
    assert sorted(res["rotated"]) == ["angle", "detector"]
    after = _files(tmp_path)
    changed = {n for n in after if after[n] != before.get(n)}
    assert changed == {
        "angle.pem",
        "angle.key",
        "angle.password",
        "detector.pem",
        "detector.key",
        "detector.password",
        "usrpwd.txt",
    }  # fmt: skip (zenohd.json5 names usrpwd.txt and holds only the router's own password)


def test_rotate_reissues_one_identity_with_the_same_ca(tmp_path):
    from cryptography import x509

    make_certs(tmp_path, names=["detector-2"])
    before = _files(tmp_path)
    res = make_certs(tmp_path, rotate=["planner"])
    assert res["rotated"] == ["planner"] and "planner" not in res["kept"] and res["reload"]
    after = _files(tmp_path)
    changed = {n for n in after if after[n] != before[n]}
    assert changed == {"planner.pem", "planner.key", "planner.password", "usrpwd.txt"}
    ca = x509.load_pem_x509_certificate(after["ca.pem"])
    x509.load_pem_x509_certificate(after["planner.pem"]).verify_directly_issued_by(ca)
    pw = (tmp_path / "planner.password").read_text().strip()
    assert f"planner:{pw}" in (tmp_path / "usrpwd.txt").read_text().splitlines()
    assert _mode(tmp_path / "planner.key") == 0o600
    with pytest.raises(ValueError, match="no such identity"):
        make_certs(tmp_path, rotate=["detector-9"])


def test_revoke_removes_the_identity_until_it_is_named_again(tmp_path):
    make_certs(tmp_path, names=["detector-2"])
    res = make_certs(tmp_path, revoke=["detector-2"])
    assert res["revoked"] == ["detector-2"] and "detector-2" not in res["identities"]
    assert not list(tmp_path.glob("detector-2.*"))
    assert "detector-2:" not in (tmp_path / "usrpwd.txt").read_text()
    acl = json.loads((tmp_path / "access_control.json5").read_text())
    assert "detector-2" not in {s["id"] for s in acl["subjects"]}
    zenohd = json.loads((tmp_path / "zenohd.json5").read_text())
    assert "detector-2" not in {s["id"] for s in zenohd["access_control"]["subjects"]}
    assert (tmp_path / "revoked.txt").read_text().startswith("detector-2 ")
    assert "detector-2" not in make_certs(tmp_path)["identities"]  # a rerun does not undo it
    with pytest.raises(PermissionError, match="was revoked"):
        security.Credentials(tmp_path, "detector-2").check()
    # a stack identity can be revoked too, and stays out until named again
    make_certs(tmp_path, revoke=["angle"])
    assert "angle" not in make_certs(tmp_path)["identities"]
    back = make_certs(tmp_path, names=["detector-2"])
    assert "detector-2" in back["made"] and security.revoked_in(tmp_path) == ["angle"]
    with pytest.raises(ValueError, match="cannot be revoked"):
        make_certs(tmp_path, revoke=["router"])
    with pytest.raises(ValueError, match="does not exist"):
        make_certs(tmp_path, revoke=["detector-7"])
    with pytest.raises(ValueError, match="already revoked"):
        make_certs(tmp_path, revoke=["angle"])
    before = _files(tmp_path)
    with pytest.raises(ValueError, match="at once"):
        make_certs(tmp_path, names=["detector-2"], revoke=["detector-2"])
    with pytest.raises(ValueError, match="does not exist"):  # nothing is deleted first
        make_certs(tmp_path, revoke=["detector-2", "detector-7"])
    assert _files(tmp_path) == before


def test_a_directory_without_the_ca_key_or_with_new_ca_is_reissued_whole(tmp_path):
    make_certs(tmp_path)
    before = _files(tmp_path)
    (tmp_path / "ca.key").unlink()  # made before the CA key was kept
    with pytest.raises(ValueError, match="no usable CA key"):  # not a silent re-issue of all
        make_certs(tmp_path, rotate=["planner"])
    res = make_certs(tmp_path)
    assert res["ca"] == "made" and res["kept"] == [] and res["reload"]
    after = _files(tmp_path)
    assert all(after[n] != before[n] for n in ("ca.pem", "router.key", "planner.password"))
    res = make_certs(tmp_path, new_ca=True)
    assert res["ca"] == "made" and _files(tmp_path)["ca.pem"] != after["ca.pem"]


def test_the_cli_rotates_and_revokes(tmp_path):
    run = [sys.executable, "-m", "grasp_operator", "--json", "certs", "--out", str(tmp_path)]
    r = subprocess.run([*run, "--name", "detector-2"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    r = subprocess.run(
        [*run, "--rotate", "planner", "--revoke", "detector-2"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["rotated"] == ["planner"] and res["revoked"] == ["detector-2"]
    r = subprocess.run([*run, "--revoke", "router"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "cannot be revoked" in r.stderr


def test_a_bad_identity_name_is_a_usage_error(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "grasp_operator", "certs", "--out", str(tmp_path), "--name", "x y"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "name it after a role" in r.stderr
    with pytest.raises(ValueError, match="role"):
        security.role_of("router-2")  # there is one router
