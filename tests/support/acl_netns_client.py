"""The workstation side of the veth ACL test, run inside a network namespace.

``python acl_netns_client.py SITE_DIR ENDPOINT ROBOT LOOPBACK_PORT`` opens sessions with the
site's certificates toward ``ENDPOINT`` (the router's address on the veth pair), does the
workstation's actions of tests/common/test_acl.py, and prints one JSON object saying what it
saw; the robot side (capture and fusion on the router's machine) sees the rest.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import zenoh
from acl_site import Site, eventually


def _received(session: zenoh.Session, key: str, timeout_s: float) -> bool:
    samples = []
    subscriber = session.declare_subscriber(key, samples.append)
    try:
        return eventually(lambda: bool(samples), timeout_s)
    finally:
        subscriber.undeclare()


def _answered(session: zenoh.Session, key: str, timeout_s: float) -> bool:
    return eventually(lambda: any(r.ok is not None for r in session.get(key, timeout=0.3)), timeout_s)


def _connects(site: Site, identity: str | None, endpoint: str) -> bool:
    config = site.client_config(identity, endpoint)
    config["connect"]["timeout_ms"] = 500
    try:
        zenoh.open(zenoh.Config.from_json5(json.dumps(config))).close()
    except zenoh.ZError:
        return False
    return True


def main(site_dir: str, endpoint: str, robot: str, loopback_port: str) -> None:
    site = Site(Path(site_dir), endpoint, router=None, identity_files={})
    for name, host in (("planner", "ws"), ("perception", "ws")):
        site.identity_files[name] = (site.directory / host / f"{name}.pem", site.directory / host / f"{name}-key.pem")
    site.identity_files["intruder"] = (site.directory / "ws3" / "intruder.pem", site.directory / "ws3" / "intruder-key.pem")
    topic = f"recompose/{robot}"
    seen = {}
    with zenoh.open(zenoh.Config.from_json5(json.dumps(site.client_config("planner")))) as planner, \
            zenoh.open(zenoh.Config.from_json5(json.dumps(site.client_config("perception")))) as perception, \
            zenoh.open(zenoh.Config.from_json5(json.dumps(site.client_config("intruder")))) as intruder:
        deadline = time.monotonic() + 1.5
        while time.monotonic() < deadline:
            planner.put(f"{topic}/nav/goal", b"planner")
            planner.put(f"{topic}/sensor/rgbd", b"forged")
            intruder.put(f"{topic}/nav/goal", b"intruder")
            time.sleep(0.05)
        seen["planner subscribe fusion/state"] = _received(planner, f"{topic}/fusion/state", 3.0)
        seen["perception subscribe sensor/rgbd"] = _received(perception, f"{topic}/sensor/rgbd", 0.6)
        seen["planner query fusion/state"] = _answered(planner, f"{topic}/fusion/state", 3.0)
        seen["perception query fusion/state"] = _answered(perception, f"{topic}/fusion/state", 0.6)
    address = endpoint.split("/", 1)[1].rsplit(":", 1)[0]
    seen["no certificate connects"] = _connects(site, None, endpoint)
    seen["router's loopback port reachable"] = _connects(site, "planner", f"tls/{address}:{loopback_port}")
    print(json.dumps(seen))


if __name__ == "__main__":
    main(*sys.argv[1:])
