"""The chaos suite's harness: a real distributed scan, a fault injected at a chosen point of it,
and the checks every case shares (issue 20, item 6).

A case runs ``recompose demo``'s stack (:func:`services.app.scan.run_demo`: the embedded router,
every service its own process, the launcher's supervision) over a small generated room with the
raycast renderer and the tiny catalog. A :class:`ScanWatch` listens on the demo's router from
the moment it is up and fires one :class:`Fault` when its trigger comes (a goal, the first frame
of a view, a recomposition); the fault's action runs on a thread of its own (never on Zenoh's),
with the :class:`Scene` it acts on: the router, the output directory, the services' pids.

Each case then checks what the issue asks: the scan ended normally (report.json, a planner's own
reason), its objects lie within the spread of three undisturbed scans of the same room (one-to-one
by category and centre, within PA's translation threshold of one of them), and the report counts
what recovered it. The fault table (fault, what recovered it, extra wall time against the
undisturbed median) is written to ``$CHAOS_TABLE`` (JSON, and markdown beside it) or into the
session's temporary directory.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import statistics
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import psutil
import zenoh
from scipy.optimize import linear_sum_assignment

from common import keys
from common.codec import MessageError, decode
from common.config import TransportConfig
from common.messages import NavGoal, Recomposition, ViewDone
from common.transport import open_session
from services.app.launcher import EmbeddedRouter
from services.app.scan import DemoConfig, run_demo

ROBOT = "robot0"
SEED, MAX_VIEWS, FAULT_AT_VIEW = 5, 4, 2
"""The room, the view budget, and the view at (or in) which a fault strikes."""
LAST_VIEW = MAX_VIEWS - 1
"""The iteration of the scan's last view (goal 0 is a view too)."""
PA_TRANSLATION_M = 0.2
"""PA's translation threshold (docs/metrics.md): objects of two scans must lie this close."""
NORMAL_ENDS = ("view budget spent", "no frontier left", "every remaining frontier was looked at",
               "no reachable candidate view")
BASELINES = 3
"""Undisturbed scans of the room measured first: the spread a disturbed scan must fall within."""


def free_endpoint() -> str:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{probe.getsockname()[1]}"


def service_pid(name: str) -> int | None:
    """The pid of this test's ``recompose run <name>`` child, if it runs (one process per name:
    the demo runs one worker per expert pool)."""
    for child in psutil.Process().children(recursive=True):
        try:
            command = child.cmdline()
            if child.status() == psutil.STATUS_ZOMBIE:
                continue
        except psutil.Error:
            continue
        if "run" in command and command[command.index("run") + 1:command.index("run") + 2] == [name]:
            return child.pid
    return None


def wait_for_pid(name: str, other_than: int | None = None, timeout_s: float = 60.0) -> int:
    """The pid of ``name`` once one (other than ``other_than``: its restart) runs."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        pid = service_pid(name)
        if pid is not None and pid != other_than:
            return pid
        time.sleep(0.05)
    raise AssertionError(f"{name} did not come back within {timeout_s:.0f} s")


@dataclass
class Scene:
    """What a fault acts on."""

    router: EmbeddedRouter
    out: Path
    endpoint: str
    session: zenoh.Session
    """The watch's own client session on the demo's router (for a fault that publishes)."""
    scan: str
    """The scan id the loop's messages carry."""
    seen: Callable[[str, int, float], bool]
    """``seen(kind, iteration, timeout_s)``: wait until the loop's ``kind`` message of ``iteration``
    has come (see ScanWatch.TOPICS); whether it came within ``timeout_s``."""


@dataclass
class Fault:
    """One fault: ``action(scene)`` once ``trigger(event, value)`` first says yes."""

    name: str
    """The fault table's first column."""
    trigger: Callable[[str, int], bool]
    """Called with ("goal", k), ("frame", seq), ("view", k) and ("recomposition", k) as they come."""
    action: Callable[[Scene], Any]
    """Runs on a thread of its own; what it returns is kept as :attr:`detail`."""
    immediate: Callable[[], Any] | None = None
    """Run on Zenoh's thread at the trigger, before ``action`` (a signal that cannot wait for a
    thread to start: a kill in the middle of a view); no Zenoh call."""
    fired_at: float | None = None
    """time.monotonic() of the trigger."""
    finished: threading.Event = field(default_factory=threading.Event)
    detail: Any = None
    error: BaseException | None = None


def mid_view(view: int) -> Callable[[str, int], bool]:
    """The first frame after NavGoal ``view`` and before ViewDone ``view``."""
    seen = {"goal": False, "view": False}

    def trigger(kind: str, value: int) -> bool:
        if kind in seen and value == view:
            seen[kind] = True
        return kind == "frame" and seen["goal"] and not seen["view"]

    return trigger


def on(kind: str, iteration: int) -> Callable[[str, int], bool]:
    """The first ``kind`` message ("goal", "view", "recomposition") of ``iteration``."""
    return lambda event, value: event == kind and value == iteration


def signal_service(name: str, signum: signal.Signals) -> Callable[[], int]:
    """An ``immediate`` that sends ``signum`` to service ``name``; returns its pid."""

    def send() -> int:
        pid = service_pid(name)
        if pid is None:
            raise AssertionError(f"{name} does not run")
        os.kill(pid, signum)
        return pid

    return send


def kill(name: str, service: str, trigger: Callable[[str, int], bool],
         while_down: Callable[[Scene], Any] | None = None) -> Fault:
    """SIGKILL ``service`` at ``trigger``; the action runs ``while_down(scene)`` (before the
    launcher's restart, half a second later: e.g. corrupt what the service restores from), then
    waits for the restart. Its detail: the seconds from the kill to the new process."""
    send = signal_service(service, signal.SIGKILL)
    killed: dict[str, int] = {}

    def immediate() -> int:
        killed["pid"] = send()
        return killed["pid"]

    def await_restart(scene: Scene) -> float:
        started = time.monotonic()
        if while_down is not None:
            while_down(scene)
        wait_for_pid(service, other_than=killed["pid"])
        return time.monotonic() - started

    return Fault(name, trigger, await_restart, immediate=immediate)


def pause(name: str, service: str, trigger: Callable[[str, int], bool], pause_s: float = 30.0) -> Fault:
    """SIGSTOP ``service`` at ``trigger`` and SIGCONT it ``pause_s`` later (a hung process: it
    answers nothing, and once Zenoh's lease runs out its sessions and liveliness tokens drop, with
    what was sent to it meanwhile). Its detail: the pid paused."""
    stopped: dict[str, int] = {}

    def immediate() -> int:
        stopped["pid"] = signal_service(service, signal.SIGSTOP)()
        return stopped["pid"]

    def resume(scene: Scene) -> int:
        time.sleep(pause_s)
        os.kill(stopped["pid"], signal.SIGCONT)
        return stopped["pid"]

    return Fault(name, trigger, resume, immediate=immediate)


def restart_router(name: str, trigger: Callable[[str, int], bool], down_s: float = 2.0) -> Fault:
    """Close the demo's router at ``trigger`` and open it again ``down_s`` later on its endpoint."""

    def restart(scene: Scene) -> float:
        started = time.monotonic()
        scene.router.restart(down_s)
        return time.monotonic() - started

    return Fault(name, trigger, restart)


class ScanWatch:
    """Listens on the demo's router for the loop's messages and fires its fault once."""

    TOPICS = {keys.NAV_GOAL: ("goal", NavGoal), keys.VIEW: ("view", ViewDone),
              keys.RECOMPOSITION: ("recomposition", Recomposition)}

    def __init__(self, fault: Fault, out: Path, endpoint: str):
        self.fault, self.out, self.endpoint = fault, out, endpoint
        self._lock = threading.Lock()
        self._session: zenoh.Session | None = None
        self._subscribers: list = []
        self._thread: threading.Thread | None = None
        self._router: EmbeddedRouter | None = None
        self.scan = ""
        self._seen: set[tuple[str, int]] = set()
        self._came = threading.Condition()

    def attach(self, router: EmbeddedRouter) -> None:
        """Open the listening session on the router, just up."""
        self._router = router
        self._session = open_session(TransportConfig(connect=[self.endpoint]))
        for topic, (kind, msg_type) in self.TOPICS.items():
            self._subscribers.append(self._session.declare_subscriber(
                keys.topic(ROBOT, topic), lambda sample, k=kind, t=msg_type: self._on_message(k, t, sample)))
        self._subscribers.append(self._session.declare_subscriber(
            keys.topic(ROBOT, keys.RGBD), lambda sample: self._event("frame", 0)))

    def _on_message(self, kind: str, msg_type: type, sample: zenoh.Sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), msg_type)
        except MessageError:
            return  # a case's own bad payloads
        self.scan = msg.header.scan
        with self._came:
            self._seen.add((kind, msg.iteration))
            self._came.notify_all()
        self._event(kind, msg.iteration)

    def _event(self, kind: str, value: int) -> None:  # on Zenoh's thread: no Zenoh call, no wait
        with self._lock:
            if self.fault.fired_at is not None or not self.fault.trigger(kind, value):
                return
            self.fault.fired_at = time.monotonic()
            try:
                immediate = self.fault.immediate() if self.fault.immediate else None
            except BaseException as exc:  # reported by the case, not lost on Zenoh's thread
                self.fault.error = exc
                self.fault.finished.set()
                return
        scene = Scene(self._router, self.out, self.endpoint, self._session, self.scan, self.seen)
        self._thread = threading.Thread(target=self._act, args=(scene, immediate), daemon=True, name="chaos-fault")
        self._thread.start()

    def seen(self, kind: str, iteration: int, timeout_s: float) -> bool:
        """Wait until the ``kind`` message of ``iteration`` has come; whether it did in time."""
        with self._came:
            return self._came.wait_for(lambda: (kind, iteration) in self._seen, timeout=timeout_s)

    def _act(self, scene: Scene, immediate: Any) -> None:
        try:
            detail = self.fault.action(scene)
            self.fault.detail = immediate if detail is None else detail
        except BaseException as exc:
            self.fault.error = exc
        finally:
            self.fault.finished.set()

    def close(self) -> None:
        if self._thread is not None:
            self._thread.join(timeout=120)
        for subscriber in self._subscribers:
            try:
                subscriber.undeclare()
            except zenoh.ZError:
                pass
        if self._session is not None:
            self._session.close()


@dataclass
class ScanResult:
    report: dict[str, Any]
    out: Path

    @property
    def objects(self) -> list[dict]:
        return json.loads((self.out / "recomposition.json").read_text())["objects"]


def run_scan(catalog, out: Path, fault: Fault | None = None, *, services: dict | None = None,
             before: Callable[[Path], None] | None = None) -> ScanResult:
    """One demo scan of the room into ``out``, ``fault`` injected when its trigger comes;
    ``services``: per-service config merged over the demo's; ``before(out)`` prepares ``out``
    (e.g. mounts a small filesystem there) before the scan starts."""
    out.mkdir(parents=True, exist_ok=True)
    if before is not None:
        before(out)
    endpoint = free_endpoint()
    config = DemoConfig(out=out, seed=SEED, max_views=MAX_VIEWS, renderer="raycast", catalog=catalog.root,
                        timeout_s=600, listen=endpoint, services=services or {})
    watch = ScanWatch(fault, out, endpoint) if fault is not None else None
    try:
        report = run_demo(config, on_router=watch.attach if watch else None)
    finally:
        if watch is not None:
            watch.close()
    if fault is not None:
        assert fault.fired_at is not None, f"the fault {fault.name!r} never struck"
        assert fault.finished.wait(120), f"the fault {fault.name!r} did not finish"
        if fault.error is not None:
            raise fault.error
    return ScanResult(report, out)


def match_objects(disturbed: list[dict], undisturbed: list[dict], *, subset: bool = False) -> list[str]:
    """Why ``disturbed`` are not the same objects as ``undisturbed`` ([] when they are): one-to-one
    by centre distance, each pair of one category and within PA's translation threshold; with
    ``subset``, only that every disturbed object is one of the undisturbed."""
    if len(disturbed) > len(undisturbed) or (not subset and len(disturbed) != len(undisturbed)):
        return [f"{len(disturbed)} objects, not {len(undisturbed)}"]
    if not disturbed:
        return []
    a = np.array([o["translation"] for o in disturbed])
    b = np.array([o["translation"] for o in undisturbed])
    distance = np.linalg.norm(a[:, None] - b[None], axis=-1)
    rows, cols = linear_sum_assignment(distance)
    problems = []
    for i, j in zip(rows, cols, strict=True):
        if disturbed[i]["category"] != undisturbed[j]["category"]:
            problems.append(f"{disturbed[i]['category']} at {a[i].round(2)} is a {undisturbed[j]['category']}")
        elif distance[i, j] > PA_TRANSLATION_M:
            problems.append(f"{disturbed[i]['category']} {distance[i, j]:.2f} m from its place")
    return problems


def assert_same_objects(disturbed: list[dict], undisturbed: list[dict]) -> None:
    problems = match_objects(disturbed, undisturbed)
    assert not problems, "; ".join(problems)


@dataclass
class Baselines:
    """The undisturbed scans of the room."""

    scans: list[ScanResult]

    @property
    def wall_s(self) -> float:
        """The median wall time of the undisturbed scans, seconds."""
        return statistics.median(scan.report["wall_s"] for scan in self.scans)

    def assert_within_spread(self, result: ScanResult, *, subset: bool = False) -> None:
        """The disturbed scan found the objects one of the undisturbed scans found (the spread of
        the undisturbed ones: any of them is a possible outcome of the room), with as many views;
        ``subset``: see :func:`match_objects`."""
        views = {scan.report["views"] for scan in self.scans}
        assert result.report["views"] in views, (result.report["views"], views)
        problems = [match_objects(result.objects, scan.objects, subset=subset) for scan in self.scans]
        assert any(not p for p in problems), "not within the undisturbed spread: " + " | ".join(
            "; ".join(p) for p in problems)


def assert_scan_completed(result: ScanResult) -> None:
    assert (result.out / "report.json").exists()
    assert result.report["done_reason"] in NORMAL_ENDS, result.report["done_reason"]


def recovered(report: dict[str, Any], service: str, counter: str) -> int:
    """How often ``service`` (any instance) counted ``counter`` in the report's ``recovered``."""
    return sum(counts.get(counter, 0) for label, counts in report.get("recovered", {}).items()
               if label.split("/")[0] == service)


class FaultTable:
    """The fault table, one row per case, written as it grows (JSON and markdown)."""

    def __init__(self, path: Path):
        self.path = path
        self.rows: list[dict[str, Any]] = json.loads(path.read_text()) if path.exists() else []

    def add(self, case: str, fault: str, recovered_by: str, result: ScanResult, baselines: Baselines,
            **figures: Any) -> None:
        report = result.report
        row = {"case": case, "fault": fault, "recovered_by": recovered_by,
               "extra_wall_s": round(report["wall_s"] - baselines.wall_s, 1),
               "wall_s": round(report["wall_s"], 1), "undisturbed_median_wall_s": round(baselines.wall_s, 1),
               "restarts": report.get("restarts", {}), "scan_end_by_query": report.get("scan_end_by_query"),
               "recovered": report.get("recovered", {}), **figures}
        self.rows = [r for r in self.rows if r["case"] != case] + [row]
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.path.write_text(json.dumps(self.rows, indent=1))
        lines = ["| fault | what recovered it | extra wall time (s) |", "|---|---|---|"]
        lines += [f"| {r['fault']} | {r['recovered_by']} | {r['extra_wall_s']:+.1f} |" for r in self.rows]
        self.path.with_suffix(".md").write_text("\n".join(lines) + "\n")


def counted(report: dict[str, Any]) -> str:
    """What the report counted as retried or recovered, in one line."""
    parts = [f"{label} restarted ×{n}" for label, n in sorted(report.get("restarts", {}).items())]
    if report.get("scan_end_by_query"):
        parts.append("scan end by query")
    for label, counts in sorted(report.get("recovered", {}).items()):
        parts += [f"{label.split('/')[0]} {name} {n}" for name, n in sorted(counts.items())]
    return ", ".join(parts) or "nothing counted"
