"""Least privilege on the router: who publishes, subscribes, queries and serves what.

:data:`TRAFFIC` is the one table of every role's traffic (it mirrors docs/messages.md); the
router's zenoh ``access_control`` section is generated from it and from the CA's index
(:mod:`common.certs`), one subject per role listing the common names of that role's live
certificates. Default permission is deny: a certificate of no role, a revoked one, or a
connection without a certificate can do nothing on any key. Nothing is trusted because of the
interface it comes from: processes on the robot connect over TLS on loopback with their own
certificate like the workstation's do.

How one grant becomes zenoh rules, seen from the router's face to that process:

- ``publishes``: ingress ``put``; egress ``declare_subscriber`` (so the publisher learns who listens:
  its own keys, and the wider subscriptions that cover them, :func:`readers_of`);
- ``subscribes``: ingress ``declare_subscriber``; egress ``put``;
- ``queries``: ingress ``query``; egress ``reply`` and ``declare_queryable``;
- ``serves``: ingress ``declare_queryable`` and ``reply``; egress ``query``;
- ``tokens``: ingress ``liveliness_token``;
- ``watches``: ingress ``declare_liveliness_subscriber`` and ``liveliness_query``; egress
  ``liveliness_token`` and ``reply``.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from common import certs, keys
from common.certs import Issued

ANY = "*"
"""A key chunk matching any robot, service or worker (one router serves one site)."""


@dataclass(frozen=True)
class Grant:
    """The key expressions one role may use, per kind of traffic."""

    publishes: tuple[str, ...] = ()
    """Keys it puts samples on."""
    subscribes: tuple[str, ...] = ()
    """Keys it subscribes to."""
    queries: tuple[str, ...] = ()
    """Keys it sends queries (``get``) to."""
    serves: tuple[str, ...] = ()
    """Keys it declares queryables on (and replies from)."""
    tokens: tuple[str, ...] = ()
    """Liveliness tokens it declares."""
    watches: tuple[str, ...] = ()
    """Liveliness tokens it subscribes to or queries."""


def _topics(*names: str) -> tuple[str, ...]:
    """Per-robot topic keys of any robot (``recompose/*/<name>``, see :func:`common.keys.topic`)."""
    return tuple(f"{keys.ROOT}/{ANY}/{name}" for name in names)


def _health(role: str) -> str:
    """Health keys of every instance of ``role`` (see :func:`common.keys.health`)."""
    return f"{keys.ROOT}/health/{role}/{ANY}"


def _rpc(role: str) -> str:
    """Every method of every worker of an expert (see :func:`common.keys.rpc`)."""
    return f"{keys.ROOT}/rpc/{role}/**"


def _workers_alive(role: str) -> str:
    """Liveliness tokens of every worker of an expert (see :func:`common.keys.worker_alive`)."""
    return f"{keys.ROOT}/alive/{role}/{ANY}"


def _robot_alive(role: str) -> str:
    """Liveliness tokens of a per-robot service of any robot (see :func:`common.keys.robot_alive`)."""
    return f"{keys.ROOT}/{ANY}/alive/{role}"


def _ros(*topics: str) -> tuple[str, ...]:
    """ROS 2 topics as zenoh-bridge-ros2dds carries them, behind a bridge of any namespace
    (``**/cmd_vel`` matches ``cmd_vel`` and ``bot1/cmd_vel``; see services.capture.ros2.messages.ros_key)."""
    return tuple(f"**/{topic}" for topic in topics)


ROS_TO_CAPTURE = _ros("odom", "e_stop", "tf", "tf_static", "tf_static/**", "camera/**",
                      "navigate_to_pose/_action/feedback", "navigate_to_pose/_action/status")
"""What the robot's ROS 2 side publishes for capture, through the bridge (default topic names)."""
ROS_FROM_CAPTURE = _ros("cmd_vel", "tf", "recompose/markers")
"""What capture publishes into ROS 2: velocity, the map-to-odometry tf, the recomposition's markers."""
ROS_ACTIONS = _ros("navigate_to_pose/_action/send_goal", "navigate_to_pose/_action/get_result",
                   "navigate_to_pose/_action/cancel_goal")
"""Nav2's NavigateToPose as the bridge serves it: capture queries, the bridge serves."""


def _schema(role: str) -> str:
    """The schema queryables of every instance of ``role`` (see :func:`common.keys.schema`)."""
    return f"{keys.ROOT}/schema/{role}/{ANY}"


def _expert(role: str) -> Grant:
    """An expert worker: serves its methods under ``recompose/rpc/<role>/**`` and its schema,
    holds its token."""
    return Grant(publishes=(_health(role),), serves=(_rpc(role), _schema(role)), tokens=(_workers_alive(role),))


def _per_robot(role: str, publishes: tuple[str, ...] = (), serves: tuple[str, ...] = (),
               **traffic: tuple[str, ...]) -> Grant:
    """A per-robot service: its own traffic, plus its health, its schema and its liveliness token."""
    return Grant(publishes=publishes + (_health(role),), serves=serves + (_schema(role),),
                 tokens=(_robot_alive(role),), **traffic)


TRAFFIC: dict[str, Grant] = {
    "capture": _per_robot("capture",
                          publishes=_topics(keys.RGBD, keys.VIEW, keys.NAV_STATUS, keys.OPERATOR_STATE) + ROS_FROM_CAPTURE,
                          subscribes=_topics(keys.NAV_GOAL, keys.LOCALISATION, keys.RECOMPOSITION,
                                             keys.OPERATOR_COMMAND, keys.PLANNER_HEARTBEAT) + ROS_TO_CAPTURE,
                          queries=ROS_ACTIONS + _ros("tf_static/**"), watches=_ros("tf_static/**")),
    "fusion": _per_robot("fusion", publishes=_topics(keys.FUSION_STATE, keys.LOCALISATION),
                         subscribes=_topics(keys.RGBD, keys.VIEW), serves=_topics(keys.FUSION_STATE),
                         queries=(_rpc("segmentation"),), watches=(_workers_alive("segmentation"), _robot_alive("planner"))),
    "planner": _per_robot("planner",
                          publishes=_topics(keys.NAV_GOAL, keys.RECOMPOSITION, keys.INTEREST, keys.SCAN_DONE,
                                            keys.PLANNER_HEARTBEAT),
                          subscribes=_topics(keys.FUSION_STATE, keys.NAV_STATUS, keys.OPERATOR_COMMAND),
                          serves=_topics(keys.SCAN_DONE, keys.RECOMPOSITION),
                          queries=_topics(keys.FUSION_STATE) + (_rpc("perception"), _rpc("retrieval"), keys.SCHEMAS),
                          watches=(_robot_alive(ANY), _workers_alive("perception"),
                                   _workers_alive("retrieval"))),
    "recorder": _per_robot("recorder", subscribes=_topics("**"), queries=_topics(keys.SCAN_DONE, keys.RECOMPOSITION)),
    "operator": Grant(publishes=_topics(keys.OPERATOR_COMMAND), subscribes=_topics(keys.OPERATOR_STATE)),
    "viewer": Grant(subscribes=_topics(keys.RGBD, keys.FUSION_STATE, keys.RECOMPOSITION, keys.INTEREST, keys.NAV_GOAL,
                                       keys.NAV_STATUS, keys.VIEW, keys.SCAN_DONE)),
    "bridge": Grant(publishes=ROS_TO_CAPTURE, subscribes=ROS_FROM_CAPTURE, serves=ROS_ACTIONS,
                    tokens=_ros("tf_static/**"), queries=_ros("tf_static/**")),
    "segmentation": _expert("segmentation"),
    "perception": _expert("perception"),
    "retrieval": _expert("retrieval"),
}
"""Every role's traffic on the router: the one table the ACL is generated from."""


def for_robot(robot: str | None) -> dict[str, Grant]:
    """:data:`TRAFFIC` with its per-robot keys (``recompose/*/...``) narrowed to robot id ``robot``
    (None: any robot), for a router that serves one robot only."""
    if robot is None:
        return TRAFFIC
    any_robot, one_robot = f"{keys.ROOT}/{ANY}/", f"{keys.ROOT}/{keys.check_name(robot, 'robot')}/"

    def narrow(key_exprs: tuple[str, ...]) -> tuple[str, ...]:
        return tuple(one_robot + k[len(any_robot):] if k.startswith(any_robot) else k for k in key_exprs)
    return {role: Grant(**{f.name: narrow(getattr(grant, f.name)) for f in dataclasses.fields(Grant)})
            for role, grant in TRAFFIC.items()}

ROUTER_ROLE = "router"
"""The router's own certificate role: it serves TLS, it is not granted any traffic."""
ROLES = (*TRAFFIC, ROUTER_ROLE)
"""Every role a certificate can be issued for."""

_MESSAGES: dict[str, dict[str, tuple[str, ...]]] = {
    "publishes": {"ingress": ("put",), "egress": ("declare_subscriber",)},
    "subscribes": {"ingress": ("declare_subscriber",), "egress": ("put",)},
    "queries": {"ingress": ("query",), "egress": ("reply", "declare_queryable")},
    "serves": {"ingress": ("declare_queryable", "reply"), "egress": ("query",)},
    "tokens": {"ingress": ("liveliness_token",)},
    "watches": {"ingress": ("declare_liveliness_subscriber", "liveliness_query"),
                "egress": ("liveliness_token", "reply")},
}
"""The zenoh messages, per flow, that each kind of grant allows (see the module docstring)."""

ALL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                "liveliness_token", "declare_liveliness_subscriber", "liveliness_query")
"""Every message kind zenoh's access control knows."""


def check_role(role: str) -> str:
    if role not in ROLES:
        raise ValueError(f"role: expected one of {', '.join(ROLES)}, got {role!r}")
    return role


def readers_of(grant: Grant, traffic: dict[str, Grant] = TRAFFIC) -> list[str]:
    """The subscriptions of every role that may cover what ``grant`` publishes, beyond its own keys.

    A publisher sends only where it knows a subscriber, and the router tells it of a subscription
    only when the subscription's key lies within the rule's keys. The recorder subscribes to one
    wildcard, ``recompose/*/**`` (a single subscriber keeps the order of every topic); without it
    in the publishers' egress rule, a topic nobody else reads (the recomposition, the scan's end)
    would never leave its publisher. Learning that a subscription exists grants no data: a put is
    still checked against ``publishes`` on its way in.
    """
    published = [zenoh.KeyExpr(k) for k in grant.publishes]
    wide = {k for other in traffic.values() for k in other.subscribes
            if k not in grant.publishes and any(zenoh.KeyExpr(k).intersects(p) for p in published)}
    return sorted(wide)


def rules_of(role: str, traffic: dict[str, Grant] = TRAFFIC) -> list[dict[str, Any]]:
    """The zenoh ACL rules of one role (ids ``<role> <kind> <flow>``)."""
    grant = traffic[role]
    rules = []
    for kind, flows in _MESSAGES.items():
        key_exprs = list(getattr(grant, kind))
        if not key_exprs:
            continue
        for flow, messages in flows.items():
            keys_here = key_exprs + readers_of(grant, traffic) if (kind, flow) == ("publishes", "egress") else key_exprs
            rules.append({"id": f"{role} {kind} {flow}", "permission": "allow", "flows": [flow],
                          "messages": list(messages), "key_exprs": keys_here})
    return rules


def access_control(certificates: list[Issued], robot: str | None = None) -> dict[str, Any]:
    """The router's ``access_control`` section for the live certificates among ``certificates``,
    for robot id ``robot`` only, or any robot when None.

    Revoked common names get an explicit deny of everything, so a hand-added allow rule cannot
    let them back in.
    """
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for role in TRAFFIC:
        names = sorted(c.common_name for c in certificates if c.role == role and not c.revoked)
        if not names:
            continue
        role_rules = rules_of(role, for_robot(robot))
        rules += role_rules
        subjects.append({"id": role, "cert_common_names": names})
        policies.append({"id": role, "rules": [r["id"] for r in role_rules], "subjects": [role]})
    revoked = sorted(c.common_name for c in certificates if c.revoked)
    if revoked:
        rules.append({"id": "revoked", "permission": "deny", "flows": ["ingress", "egress"],
                      "messages": list(ALL_MESSAGES), "key_exprs": ["**"]})
        subjects.append({"id": "revoked", "cert_common_names": revoked})
        policies.append({"id": "revoked", "rules": ["revoked"], "subjects": ["revoked"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def _tls(root_ca: Path, certificate: Path, private_key: Path, side: str) -> dict[str, Any]:
    """Mutual TLS; a link closes when the certificate on either end expires, and a client checks
    the router's name against the address it dials."""
    tls = {"root_ca_certificate": str(root_ca), f"{side}_certificate": str(certificate),
           f"{side}_private_key": str(private_key), "enable_mtls": True, "close_link_on_expiration": True}
    if side == "connect":
        tls["verify_name_on_connect"] = True
    return tls


def router_config(certificates: list[Issued], router: Issued, listen: list[str], tls_dir: Path,
                  robot: str | None = None) -> dict[str, Any]:
    """The robot router's zenoh config: TLS only, on ``listen`` only, with the generated ACL
    (per-robot keys of robot id ``robot`` only, unless None).

    ``tls_dir`` is where the router's ``ca.pem``, ``router.pem`` and ``router-key.pem`` will be
    on the machine that runs it.
    """
    if not listen:
        raise ValueError("listen: the router needs at least one endpoint, e.g. tls/10.0.0.2:7447")
    for endpoint in listen:
        if not endpoint.startswith("tls/"):
            raise ValueError(f"listen: expected tls/<address>:<port> endpoints only, got {endpoint!r}")
    return {
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tls": _tls(tls_dir / "ca.pem", tls_dir / f"{router.role}.pem",
                                           tls_dir / f"{router.role}-key.pem", "listen")}},
        "access_control": access_control(certificates, robot),
    }


def client_config(role: str, connect: list[str], tls_dir: Path) -> dict[str, Any]:
    """The zenoh config of one service process: a TLS client of the router with its own certificate."""
    if not connect:
        raise ValueError("connect: expected the router's endpoint, e.g. tls/robot.local:7447")
    return {
        "mode": "client",
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tls": _tls(tls_dir / "ca.pem", tls_dir / f"{role}.pem",
                                           tls_dir / f"{role}-key.pem", "connect")}},
    }


def write_config(path: Path, config: dict[str, Any], what: str) -> Path:
    """Write a zenoh config as JSON5 (plain JSON with a comment line)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f"// {what}. Generated by `recompose certs`; do not edit by hand.\n"
                    + json.dumps(config, indent=2) + "\n")
    return path


def write_router_config(directory: Path, host: str, listen: list[str], tls_dir: Path,
                        robot: str | None = None) -> Path:
    """Write ``<dir>/<host>/router.json5`` from the CA's index, with the newest live router
    certificate of ``host``, and remember these settings so issue and revoke regenerate it."""
    directory = Path(directory)
    everything = certs.issued(directory)
    routers = [c for c in everything if c.role == ROUTER_ROLE and c.host == host and not c.revoked]
    if not routers:
        raise ValueError(f"no live router certificate for {host!r}: run `recompose certs issue router --host {host} "
                         "--ip <its address>` first")
    config = router_config(everything, max(routers, key=lambda c: c.serial), listen, Path(tls_dir), robot)
    certs.set_router(directory, {"host": host, "listen": list(listen), "tls_dir": str(tls_dir), "robot": robot})
    return write_config(directory / host / "router.json5", config,
                        f"Router of {host}: mutual TLS on {', '.join(listen)} only, least-privilege ACL")


def refresh_router_config(directory: Path) -> Path | None:
    """Regenerate the router config after an issue or a revocation, if one was generated before."""
    settings = certs.load_index(directory).get("router")
    if not settings:
        return None
    return write_router_config(directory, settings["host"], settings["listen"], Path(settings["tls_dir"]),
                               settings.get("robot"))


def traffic_table() -> str:
    """:data:`TRAFFIC` as a markdown table (docs/deployment.md holds it; a test keeps it in step)."""
    kinds = [f.name for f in dataclasses.fields(Grant)]
    lines = ["| role | " + " | ".join(kinds) + " |", "|---|" + "---|" * len(kinds)]
    for role, grant in TRAFFIC.items():
        cells = ["<br>".join(f"`{k}`" for k in getattr(grant, kind)) or "—" for kind in kinds]
        lines.append(f"| {role} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
