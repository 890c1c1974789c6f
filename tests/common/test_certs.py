"""The certificate authority of common/certs.py, checked with openssl itself."""

from __future__ import annotations

import shutil
import stat
import subprocess

import pytest

from common import certs

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl is not installed")


def _text(path) -> str:
    return subprocess.run(["openssl", "x509", "-in", str(path), "-noout", "-text"], capture_output=True,
                          text=True, check=True).stdout


def test_issue_writes_a_verifiable_certificate_with_role_host_serial_and_sans(tmp_path):
    certs.init_ca(tmp_path)
    entry = certs.issue(tmp_path, "router", "robot1", ips=["10.0.0.2", "127.0.0.1"], dns=["robot1.local"])
    assert entry.common_name == "router@robot1#1" and entry.serial == 1
    text = _text(tmp_path / "robot1" / "router.pem")
    assert "CN = router@robot1#1" in text
    assert "DNS:robot1, DNS:robot1.local, IP Address:10.0.0.2, IP Address:127.0.0.1" in text
    assert "TLS Web Server Authentication, TLS Web Client Authentication" in text
    subprocess.run(["openssl", "verify", "-CAfile", str(tmp_path / "ca.pem"), str(tmp_path / "robot1" / "router.pem")],
                   check=True, capture_output=True)
    assert (tmp_path / "robot1" / "ca.pem").read_bytes() == (tmp_path / "ca.pem").read_bytes()


def test_keys_are_private_and_lifetimes_short(tmp_path):
    certs.init_ca(tmp_path)
    certs.issue(tmp_path, "planner", "ws1")
    for key in (tmp_path / "ca-key.pem", tmp_path / "ws1" / "planner-key.pem"):
        assert stat.S_IMODE(key.stat().st_mode) == 0o600
    dates = subprocess.run(["openssl", "x509", "-in", str(tmp_path / "ws1" / "planner.pem"), "-noout", "-checkend",
                            str((certs.CERT_DAYS + 1) * 86400)], capture_output=True, text=True)
    assert dates.returncode == 1, "a service certificate must expire within CERT_DAYS"
    assert certs.CERT_DAYS <= 30


def test_serials_are_unique_and_revoke_matches_a_name_or_role_at_host(tmp_path):
    certs.init_ca(tmp_path)
    first = certs.issue(tmp_path, "planner", "ws1")
    second = certs.issue(tmp_path, "planner", "ws1")
    other = certs.issue(tmp_path, "recorder", "ws1")
    assert len({first.serial, second.serial, other.serial}) == 3
    assert [e.common_name for e in certs.revoke(tmp_path, first.common_name)] == [first.common_name]
    assert [e.common_name for e in certs.revoke(tmp_path, "planner@ws1")] == [second.common_name]
    with pytest.raises(KeyError, match="no live certificate"):
        certs.revoke(tmp_path, "planner@ws1")
    assert {e.common_name: e.revoked for e in certs.issued(tmp_path)} == {
        first.common_name: True, second.common_name: True, other.common_name: False}


def test_bad_input_is_refused(tmp_path):
    with pytest.raises(FileNotFoundError, match="certs init"):
        certs.issue(tmp_path, "planner", "ws1")
    certs.init_ca(tmp_path)
    with pytest.raises(FileExistsError):
        certs.init_ca(tmp_path)
    with pytest.raises(ValueError, match="host"):
        certs.issue(tmp_path, "planner", "ws/1")
    with pytest.raises(ValueError):
        certs.issue(tmp_path, "planner", "ws1", ips=["not-an-ip"])
