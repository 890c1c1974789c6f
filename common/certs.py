"""A small certificate authority for the robot + workstation split (docs/deployment.md).

One CA per site; one certificate per service role and machine, whose common name carries the
role, the host and a serial (``planner@ws1#7``), so that the router's access-control list
(:mod:`common.acl`) can grant each process exactly its own traffic. Keys are P-256, written with
mode 0600; certificates carry DNS and IP subject alternative names (a client checks the router's
name against them) and live 30 days by default.

Zenoh has no certificate revocation lists: revoking a certificate marks it in the index, and the
router config generated from the index then denies its common name (the router must be
restarted to load it). The CA's state is ``<dir>/index.json``; the files of one machine are
``<dir>/<host>/`` (its certificates, keys and ``ca.pem``), to be copied to that machine.

Everything is done with the ``openssl`` command (1.1.1 or 3.x), so no extra Python package is
needed.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import shutil
import subprocess
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

from common.atomic import write_atomic
from common.keys import check_name

CA_DAYS = 365
"""Default lifetime of the CA certificate, days."""
CERT_DAYS = 30
"""Default lifetime of a service certificate, days: short, so a lost one expires soon."""
CURVE = "P-256"
"""Elliptic curve of every key (fast to generate, accepted by rustls)."""


@dataclass
class Issued:
    """One certificate the CA issued, as recorded in ``index.json``."""

    common_name: str
    """``<role>@<host>#<serial>``: what the router's ACL matches."""
    role: str
    """Service role (capture, fusion, planner, ..., router)."""
    host: str
    """Machine it was issued for; its files are under ``<dir>/<host>/``."""
    serial: int
    """Certificate serial number, unique within this CA."""
    not_after: str
    """Expiry, ISO 8601 UTC."""
    sans: list[str] = field(default_factory=list)
    """Subject alternative names, ``DNS:...`` / ``IP:...``."""
    revoked: bool = False
    """Revoked certificates are denied by the generated ACL."""


def common_name(role: str, host: str, serial: int) -> str:
    """The common name of a certificate: role, host and serial."""
    return f"{check_name(role, 'role')}@{check_name(host, 'host')}#{serial}"


def _openssl(*args: str, stdin: bytes | None = None) -> bytes:
    if shutil.which("openssl") is None:
        raise RuntimeError("the openssl command is needed to create certificates; install openssl")
    result = subprocess.run(["openssl", *args], input=stdin, capture_output=True, timeout=60)
    if result.returncode != 0:
        raise RuntimeError(f"openssl {args[0]} failed: {result.stderr.decode(errors='replace').strip()}")
    return result.stdout


def _write_private(path: Path, content: bytes) -> None:
    """Write a secret readable by its owner only (mode 0600 from creation on)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists():
        path.unlink()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as out:
        out.write(content)


def _new_key() -> bytes:
    return _openssl("genpkey", "-algorithm", "EC", "-pkeyopt", f"ec_paramgen_curve:{CURVE}")


def _index_path(directory: Path) -> Path:
    return Path(directory) / "index.json"


def load_index(directory: str | Path) -> dict:
    """The CA's index: ``next_serial``, ``issued`` (list of :class:`Issued` dicts), ``router``."""
    path = _index_path(Path(directory))
    if not path.exists():
        raise FileNotFoundError(f"{directory}: no CA here (index.json missing); run `recompose certs init`")
    return json.loads(path.read_text())


def issued(directory: str | Path) -> list[Issued]:
    """Every certificate the CA in ``directory`` issued, revoked ones included."""
    return [Issued(**entry) for entry in load_index(directory)["issued"]]


def _save_index(directory: Path, index: dict) -> None:
    write_atomic(_index_path(directory), (json.dumps(index, indent=2) + "\n").encode())


def init_ca(directory: str | Path, *, days: int = CA_DAYS, name: str = "recompose CA") -> Path:
    """Create a CA in ``directory``: ``ca.pem``, ``ca-key.pem`` (0600) and ``index.json``.

    Refuses to overwrite an existing CA. Keep ``ca-key.pem`` off the robot and the workstation.
    """
    directory = Path(directory)
    if _index_path(directory).exists() or (directory / "ca-key.pem").exists():
        raise FileExistsError(f"{directory}: a CA already exists here")
    if days < 1:
        raise ValueError(f"days: expected >= 1, got {days}")
    directory.mkdir(parents=True, exist_ok=True)
    os.chmod(directory, 0o700)
    key = _new_key()
    _write_private(directory / "ca-key.pem", key)
    with tempfile.TemporaryDirectory() as scratch:
        out = Path(scratch) / "ca.pem"
        _openssl("req", "-x509", "-new", "-key", str(directory / "ca-key.pem"), "-sha256", "-days", str(days),
                 "-subj", f"/CN={name}", "-addext", "basicConstraints=critical,CA:TRUE,pathlen:0",
                 "-addext", "keyUsage=critical,keyCertSign,cRLSign", "-out", str(out))
        shutil.copyfile(out, directory / "ca.pem")
    _save_index(directory, {"next_serial": 1, "issued": [], "router": None})
    return directory / "ca.pem"


def _sans(host: str, ips: list[str], dns: list[str]) -> list[str]:
    names = [f"DNS:{host}"] + [f"DNS:{check_name(d, 'dns name')}" for d in dns if d != host]
    for ip in ips:
        names.append(f"IP:{ipaddress.ip_address(ip)}")
    return names


def issue(directory: str | Path, role: str, host: str, *, ips: list[str] | None = None,
          dns: list[str] | None = None, days: int = CERT_DAYS) -> Issued:
    """Issue the certificate of ``role`` on ``host``: ``<dir>/<host>/<role>.pem`` and
    ``<role>-key.pem`` (0600), with ``ca.pem`` copied next to them.

    A new issue for the same role and host replaces the files (renewal); revoke the old common
    name if it may have leaked.
    """
    directory = Path(directory)
    index = load_index(directory)
    if days < 1:
        raise ValueError(f"days: expected >= 1, got {days}")
    serial = int(index["next_serial"])
    cn = common_name(role, host, serial)
    sans = _sans(host, list(ips or []), list(dns or []))
    machine = directory / host
    machine.mkdir(parents=True, exist_ok=True)
    os.chmod(machine, 0o700)
    key = _new_key()
    with tempfile.TemporaryDirectory() as scratch:
        scratch_dir = Path(scratch)
        _write_private(scratch_dir / "key.pem", key)
        (scratch_dir / "ext.cnf").write_text(
            "basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\n"
            "extendedKeyUsage=serverAuth,clientAuth\n" f"subjectAltName={','.join(sans)}\n")
        csr = _openssl("req", "-new", "-key", str(scratch_dir / "key.pem"), "-subj", f"/CN={cn}")
        certificate = _openssl("x509", "-req", "-CA", str(directory / "ca.pem"),
                               "-CAkey", str(directory / "ca-key.pem"), "-set_serial", str(serial),
                               "-days", str(days), "-sha256", "-extfile", str(scratch_dir / "ext.cnf"),
                               stdin=csr)
    _write_private(machine / f"{role}-key.pem", key)
    (machine / f"{role}.pem").write_bytes(certificate)
    shutil.copyfile(directory / "ca.pem", machine / "ca.pem")
    not_after = datetime.datetime.now(datetime.timezone.utc) + datetime.timedelta(days=days)
    entry = Issued(cn, role, host, serial, not_after.replace(microsecond=0).isoformat(), sans)
    index["next_serial"] = serial + 1
    index["issued"].append(asdict(entry))
    _save_index(directory, index)
    return entry


def revoke(directory: str | Path, name: str) -> list[Issued]:
    """Revoke the certificate with common name ``name``, or every live one of ``role@host``.

    Returns what was revoked; raises ``KeyError`` when nothing matched.
    """
    directory = Path(directory)
    index = load_index(directory)
    revoked = []
    for entry in index["issued"]:
        if entry["revoked"]:
            continue
        if name in (entry["common_name"], f"{entry['role']}@{entry['host']}"):
            entry["revoked"] = True
            revoked.append(Issued(**entry))
    if not revoked:
        raise KeyError(f"no live certificate named {name!r} (a common name such as planner@ws1#3, or planner@ws1)")
    _save_index(directory, index)
    return revoked


def set_router(directory: str | Path, settings: dict | None) -> None:
    """Remember how the router config is generated, so issue and revoke can regenerate it."""
    directory = Path(directory)
    index = load_index(directory)
    index["router"] = settings
    _save_index(directory, index)
