"""grasp certs: what it writes, with which modes, and how a rerun rotates."""

import json
import stat
import subprocess
import sys

import pytest

from grasp_operator.certs import identities_in, make_certs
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


def test_a_rerun_rotates_everything_and_keeps_extra_identities(tmp_path):
    make_certs(tmp_path, names=["operator-console"])
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    make_certs(tmp_path)
    assert "operator-console" in identities_in(tmp_path)
    for name in ("ca.pem", "router.key", "operator-console.key", "planner.password"):
        assert (tmp_path / name).read_bytes() != before[name], name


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
