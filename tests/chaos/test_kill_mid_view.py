"""Chaos: a service SIGKILLed in the middle of a view of a real distributed scan (issue 20).

``recompose demo``'s stack scans a small generated room (raycast renderer, the tiny catalog);
the test listens on the demo's router and, once NavGoal k has gone out and the first frame of
view k has come, SIGKILLs one service before its ViewDone k. The launcher restarts it; the scan
must still end normally (report.json written, the view budget spent or a planner's own reason),
with the restart counted in the report and the same objects as an undisturbed scan of the same
room (one-to-one by category and centre, translations within the PA threshold).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import threading
from pathlib import Path

import numpy as np
import psutil
import pytest
import zenoh
from scipy.optimize import linear_sum_assignment

from common import keys
from common.codec import decode
from common.config import TransportConfig
from common.messages import NavGoal, ViewDone
from common.transport import open_session
from services.app.scan import DemoConfig, run_demo

SEED, MAX_VIEWS, KILL_AT_VIEW = 5, 4, 2
"""The room, the view budget, and the view in whose middle the service dies."""
PA_TRANSLATION_M = 0.2
"""PA's translation threshold (docs/metrics.md): objects of the two scans must lie this close."""
NORMAL_ENDS = ("view budget spent", "no frontier left", "every remaining frontier was looked at",
               "no reachable candidate view")


def _free_endpoint() -> str:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{probe.getsockname()[1]}"


def _service_pid(name: str) -> int | None:
    """The pid of this test's ``recompose run <name>`` child, if it runs."""
    for child in psutil.Process().children(recursive=True):
        try:
            command = child.cmdline()
        except psutil.Error:
            continue
        if "run" in command and command[command.index("run") + 1:command.index("run") + 2] == [name]:
            return child.pid
    return None


class MidViewKiller:
    """Listens on the demo's router; SIGKILLs ``service`` on the first frame of view ``view``
    (after its NavGoal, before its ViewDone), once."""

    def __init__(self, service: str, view: int):
        self.service, self.view = service, view
        self.goal_seen = self.view_done = False
        self.killed: int | None = None
        self.frames_before_kill = 0
        self._lock = threading.Lock()
        self._session: zenoh.Session | None = None
        self._subscribers: list = []

    def attach(self, endpoint: str) -> None:
        """Open the listening session (the router is up once the demo reports progress)."""
        if self._session is not None:
            return
        self._session = open_session(TransportConfig(connect=[endpoint]))
        for topic, callback in ((keys.NAV_GOAL, self._on_goal), (keys.VIEW, self._on_view),
                                (keys.RGBD, self._on_frame)):
            self._subscribers.append(self._session.declare_subscriber(keys.topic("robot0", topic), callback))

    def _on_goal(self, sample) -> None:
        if decode(sample.payload.to_bytes(), NavGoal).iteration == self.view:
            self.goal_seen = True

    def _on_view(self, sample) -> None:
        if decode(sample.payload.to_bytes(), ViewDone).iteration == self.view:
            self.view_done = True

    def _on_frame(self, sample) -> None:  # on Zenoh's thread: a signal, no Zenoh call
        with self._lock:
            if not self.goal_seen or self.view_done or self.killed is not None:
                return
            pid = _service_pid(self.service)
            if pid is None:
                return
            os.kill(pid, signal.SIGKILL)
            self.killed = pid

    def close(self) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()
        if self._session is not None:
            self._session.close()


def _demo(catalog, out: Path, killer: MidViewKiller | None = None) -> dict:
    endpoint = _free_endpoint()
    config = DemoConfig(out=out, seed=SEED, max_views=MAX_VIEWS, renderer="raycast", catalog=catalog.root,
                        timeout_s=600, listen=endpoint)
    if killer is None:
        return run_demo(config)
    try:
        return run_demo(config, on_progress=lambda _progress: killer.attach(endpoint))
    finally:
        killer.close()


def _objects(out: Path) -> list[dict]:
    return json.loads((out / "recomposition.json").read_text())["objects"]


def assert_same_objects(disturbed: list[dict], undisturbed: list[dict], *, subset: bool = False) -> None:
    """One-to-one by centre distance, each pair of one category and within PA's translation
    threshold; every undisturbed object found too, unless ``subset`` (then only no object of the
    disturbed scan is one the undisturbed scan did not find)."""
    if subset:
        assert len(disturbed) <= len(undisturbed), (len(disturbed), len(undisturbed))
    else:
        assert len(disturbed) == len(undisturbed), (len(disturbed), len(undisturbed))
    if not disturbed:
        return
    a = np.array([o["translation"] for o in disturbed])
    b = np.array([o["translation"] for o in undisturbed])
    distance = np.linalg.norm(a[:, None] - b[None], axis=-1)
    rows, cols = linear_sum_assignment(distance)
    assert len(rows) == len(disturbed)
    for i, j in zip(rows, cols, strict=True):
        assert disturbed[i]["category"] == undisturbed[j]["category"], (disturbed[i], undisturbed[j])
        assert distance[i, j] <= PA_TRANSLATION_M, (disturbed[i], undisturbed[j])


def _kill_mid_view(catalog, tmp_path: Path, service: str, label: str | None = None, *,
                   subset: bool = False) -> None:
    """``label``: the launcher's name of the process (an expert worker's carries its instance);
    ``subset``: see :func:`assert_same_objects`."""
    baseline = _demo(catalog, tmp_path / "undisturbed")
    killer = MidViewKiller(service, KILL_AT_VIEW)
    report = _demo(catalog, tmp_path / "killed", killer)
    assert killer.killed is not None, f"{service} was never killed mid-view"
    assert (tmp_path / "killed" / "report.json").exists()
    assert report["views"] == baseline["views"] and report["done_reason"] in NORMAL_ENDS, report["done_reason"]
    assert report["restarts"] == {label or service: 1}
    assert_same_objects(_objects(tmp_path / "killed"), _objects(tmp_path / "undisturbed"), subset=subset)


@pytest.mark.slow
@pytest.mark.ci  # CI's representative chaos case: two short scans, ~60 s on 2 busy cores
@pytest.mark.timeout(600)
def test_fusion_killed_mid_view(tiny_catalog, tmp_path):
    """The issue's stall: the restarted fusion announces its restored state, the planner sends the
    view's goal again at once and capture sends the same frames again, so the scan is unchanged."""
    _kill_mid_view(tiny_catalog, tmp_path, "fusion")


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_an_expert_worker_killed_mid_view(tiny_catalog, tmp_path):
    """Stateless: restarted, the pool finds it again (or the planner's calls go to it once back)."""
    _kill_mid_view(tiny_catalog, tmp_path, "perception", "perception-w0")


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_the_planner_killed_mid_view(tiny_catalog, tmp_path):
    """The restarted planner resumes from fusion's latest state and the scan ends normally. Its
    loop's history (the points and look-arounds earlier goals covered, failed targets) and the
    recomposer's caches are not checkpointed, so the next-best views after the restart may differ
    (seed 5: one view, and the desk it found, differed): only what it finds is checked against the
    undisturbed scan, not that it finds everything."""
    _kill_mid_view(tiny_catalog, tmp_path, "planner", subset=True)
