"""The planner service over real Zenoh with stand-in capture, fusion and experts (tests/support/planner_stack.py)."""

from __future__ import annotations

import json
import time
from pathlib import Path

from common import keys
from common.codec import decode
from common.config import DeploymentConfig, TransportConfig
from common.messages import Heartbeat, NavGoal, OperatorCommand, Recomposition, ScanDone
from common.transport import Bus, Publisher, open_session
from services.app.launcher import ServiceSpec, Stack

SUPPORT = str(Path(__file__).resolve().parents[2] / "support")
TOPICS = {keys.NAV_GOAL: NavGoal, keys.RECOMPOSITION: Recomposition, keys.SCAN_DONE: ScanDone}


def _deployment(catalog_root: Path) -> DeploymentConfig:
    planner = {"catalog": str(catalog_root), "rpc_attempts": 1, "goal_resend_s": 1.0,
               "recompose": {"pose_timeout_s": 0.5, "relate_timeout_s": 0.5, "retrieve_timeout_s": 5.0}}
    return DeploymentConfig(robot="r1", scan="s1", health_period_s=0.5, services={"planner": planner})


def _specs(pose_delay_s: float, fusion_env: dict[str, str]) -> list[ServiceSpec]:
    return [ServiceSpec("planner_stack:StubCapture"), ServiceSpec("planner_stack:StubFusion", env=fusion_env),
            ServiceSpec("planner_stack:StubPerception", instance="p0", env={"STUB_POSE_DELAY_S": str(pose_delay_s)}),
            ServiceSpec("planner_stack:StubRetrieval", instance="r0"), ServiceSpec("planner")]


def _watch(stack: Stack, go_file: Path, timeout_s: float = 40.0) -> dict[str, list]:
    """Everything the planner publishes until ScanDone (the scan starts once we listen)."""
    bus = Bus(open_session(TransportConfig(connect=[stack.router.endpoint])), "r1", "s1")
    for topic in TOPICS:
        bus.subscribe(keys.topic("r1", topic), topic, capacity=64)
    time.sleep(0.5)  # let the subscriptions reach the router
    go_file.touch()
    seen: dict[str, list] = {topic: [] for topic in TOPICS}
    deadline = time.monotonic() + timeout_s
    try:  # each topic has its own pump thread: after ScanDone, drain what is still on its way
        while time.monotonic() < deadline:
            delivery = bus.inbox.get(timeout=0.5)
            if delivery is not None:
                seen[delivery.route].append(decode(delivery.payload, TOPICS[delivery.route]))
                if delivery.route == keys.SCAN_DONE:
                    deadline = min(deadline, time.monotonic() + 1.5)
    finally:
        bus.close()
    return seen


def _env(catalog, tmp_path):
    return {"PYTHONPATH": SUPPORT, "STUB_CATALOG": str(catalog.root), "STUB_GO_FILE": str(tmp_path / "go")}


def test_the_scan_goes_on_when_the_pose_expert_times_out(tiny_catalog, tmp_path):
    env = _env(tiny_catalog, tmp_path)
    with Stack(_deployment(tiny_catalog.root), _specs(3.0, {}), restart=False, extra_env=env) as stack:
        seen = _watch(stack, tmp_path / "go")
        assert stack.processes["planner"].poll() is None
        log = (stack.log_dir / "planner.log").read_text()
    goals = seen[keys.NAV_GOAL]
    goals.sort(key=lambda g: g.iteration)
    assert [g.iteration for g in goals] == [0, 1] and len(goals[0].path) == 0 and len(goals[1].path) >= 2
    assert sorted(r.iteration for r in seen[keys.RECOMPOSITION]) == [0, 1]
    assert all(r.objects == [] for r in seen[keys.RECOMPOSITION])  # pose never answered in time
    done, = seen[keys.SCAN_DONE]
    assert done.iterations == 2 and done.reason == "no frontier left"
    assert "pose failed" in log


def test_a_restarted_planner_resumes_from_fusions_latest_state(tiny_catalog, tmp_path):
    env = _env(tiny_catalog, tmp_path)
    fusion_env = {"STUB_PRELOAD": "3", "STUB_FULL_FROM": "4"}
    with Stack(_deployment(tiny_catalog.root), _specs(0.0, fusion_env), restart=False, extra_env=env) as stack:
        seen = _watch(stack, tmp_path / "go")
    assert [g.iteration for g in seen[keys.NAV_GOAL]] == [4]  # no goal 0: the scan was under way
    recompositions = sorted(seen[keys.RECOMPOSITION], key=lambda r: r.iteration)
    assert [r.iteration for r in recompositions] == [3, 4]
    assert [o.id for o in recompositions[0].objects] == [1] and recompositions[0].objects[0].cad_id
    assert seen[keys.SCAN_DONE][0].iterations == 5


def test_a_goal_nobody_answered_is_sent_again(tiny_catalog, tmp_path):
    env = {**_env(tiny_catalog, tmp_path), "STUB_LOSE_GOAL_0": "1"}
    with Stack(_deployment(tiny_catalog.root), _specs(0.0, {}), restart=False, extra_env=env) as stack:
        seen = _watch(stack, tmp_path / "go")
        log = (stack.log_dir / "planner.log").read_text()
    assert "sending it again" in log
    assert sorted(g.iteration for g in seen[keys.NAV_GOAL]) == [0, 0, 1]
    assert seen[keys.SCAN_DONE][0].iterations == 2


def test_a_goal_whose_capture_died_on_the_way_is_sent_again(tiny_catalog, tmp_path):
    """A "moving" status is no answer: capture killed on the way says nothing more, and the goal
    is sent again goal_resend_s after it (the scan stalled here before)."""
    env = {**_env(tiny_catalog, tmp_path), "STUB_CAPTURE_DIES_MOVING": "1"}
    with Stack(_deployment(tiny_catalog.root), _specs(0.0, {}), restart=False, extra_env=env) as stack:
        seen = _watch(stack, tmp_path / "go")
        log = (stack.log_dir / "planner.log").read_text()
    assert "no status for goal; sending it again iteration=1" in log
    assert sorted(g.iteration for g in seen[keys.NAV_GOAL]) == [0, 1, 1]
    assert seen[keys.SCAN_DONE][0].iterations == 2


def test_a_step_waits_for_an_expert_pool_with_no_live_worker():
    """A state that comes while a pool's only worker restarts is held, not stepped without it
    (the recomposition would lose its objects), until one is back or expert_wait_s has passed."""
    import logging
    from collections import Counter
    from types import SimpleNamespace

    from common.messages import SceneState
    from services.planner.service import PlannerConfig, PlannerService

    live = {"perception": ["w0"], "retrieval": []}
    pool = lambda name: SimpleNamespace(service=name, workers=lambda: live[name])  # noqa: E731
    planner = SimpleNamespace(perception=pool("perception"), retrieval=pool("retrieval"), held=None,
                              config=PlannerConfig(expert_wait_s=0.3), counters=Counter(),
                              log=logging.getLogger("test"))
    first, second = SceneState(iteration=1), SceneState(iteration=2)
    assert PlannerService.hold_for_experts(planner, first) and planner.held[0] is first
    assert PlannerService.hold_for_experts(planner, second) and planner.held[0] is second  # the newer one
    assert planner.counters["steps_held"] == 1
    live["retrieval"] = ["w0"]  # back
    assert not PlannerService.hold_for_experts(planner, second) and planner.held is None
    live["retrieval"] = []
    assert PlannerService.hold_for_experts(planner, first)
    time.sleep(0.35)  # none came back within expert_wait_s: stepped without it
    assert not PlannerService.hold_for_experts(planner, first) and planner.held is None


def test_an_operators_stop_ends_the_scan_with_no_goal_after_it(tiny_catalog, tmp_path):
    env = _env(tiny_catalog, tmp_path)
    with Stack(_deployment(tiny_catalog.root), _specs(0.0, {}), restart=False, extra_env=env) as stack:
        bus = Bus(open_session(TransportConfig(connect=[stack.router.endpoint])), "r1", "s1")
        for topic in (keys.NAV_GOAL, keys.SCAN_DONE, keys.PLANNER_HEARTBEAT):
            bus.subscribe(keys.topic("r1", topic), topic, capacity=64)
        operator = Publisher(bus.session, keys.topic("r1", keys.OPERATOR_COMMAND), "r1", "", control=True)
        time.sleep(0.5)
        (tmp_path / "go").touch()
        goals, done, beats, stopped_at = [], [], [], None
        deadline = time.monotonic() + 40
        try:
            while time.monotonic() < deadline and not (done and time.monotonic() > stopped_at + 1.5):
                delivery = bus.inbox.get(timeout=0.2)
                if delivery is None:
                    continue
                if delivery.route == keys.PLANNER_HEARTBEAT:
                    beats.append(decode(delivery.payload, Heartbeat))
                elif delivery.route == keys.NAV_GOAL:
                    goals.append((time.monotonic(), decode(delivery.payload, NavGoal)))
                    if stopped_at is None:  # goal 0 is out: stop the scan now
                        operator.put(OperatorCommand(command="stop", reason="test"))
                        stopped_at = time.monotonic()
                else:
                    done.append(decode(delivery.payload, ScanDone))
        finally:
            bus.close()
    assert [g.iteration for _, g in goals][:1] == [0]
    (finished,) = done
    assert finished.reason == "stopped by the operator: test" and finished.iterations <= 1
    assert all(at < stopped_at + 0.5 for at, _ in goals), "a goal came after the stop"
    assert len(beats) >= 10 and all(b.period_s == 0.1 for b in beats)
    assert [b.header.seq for b in beats] == sorted(b.header.seq for b in beats)


def test_a_view_fusion_lost_is_taken_again_and_the_scan_goes_on(tiny_catalog, tmp_path):
    env = _env(tiny_catalog, tmp_path)
    deployment = _deployment(tiny_catalog.root)
    deployment.services["planner"]["state_watchdog_s"] = 1.0
    with Stack(deployment, _specs(0.0, {"STUB_FUSION_DROPS_VIEW": "1"}), restart=False, extra_env=env) as stack:
        seen = _watch(stack, tmp_path / "go")
        log = (stack.log_dir / "planner.log").read_text()
    goals = sorted(g.iteration for g in seen[keys.NAV_GOAL])
    assert goals[:3] == [0, 1, 1], goals  # goal 1 again once its state did not come
    assert "no scene state for the view: sending its goal again" in log
    assert sorted(r.iteration for r in seen[keys.RECOMPOSITION])[:2] == [0, 1]
    (done,) = seen[keys.SCAN_DONE]
    assert done.iterations == 2


def test_no_scan_starts_while_a_peer_speaks_another_schema(tiny_catalog, tmp_path):
    from common import schema

    env = _env(tiny_catalog, tmp_path)
    with Stack(_deployment(tiny_catalog.root), _specs(0.0, {}), restart=False, extra_env=env) as stack:
        peer = open_session(TransportConfig(connect=[stack.router.endpoint]))
        old = {**schema.versions(), "NavGoal": 0}
        key = keys.schema("capture", "r1-7")
        conflicting = peer.declare_queryable(key, lambda query: query.reply(key, json.dumps({"versions": old}).encode()))
        bus = Bus(open_session(TransportConfig(connect=[stack.router.endpoint])), "r1", "s1")
        bus.subscribe(keys.topic("r1", keys.NAV_GOAL), keys.NAV_GOAL, capacity=8)
        time.sleep(0.5)
        (tmp_path / "go").touch()
        try:
            assert bus.inbox.get(timeout=4.0) is None, "a goal went out while a peer's schema differs"
            log = (stack.log_dir / "planner.log").read_text()
            assert "not starting the scan: peers speak another message schema" in log
            assert "recompose/schema/capture/r1-7: NavGoal v0 (ours v1)" in log
            conflicting.undeclare()
            delivery = bus.inbox.get(timeout=10.0)  # the peer is gone: the scan starts
            assert delivery is not None and decode(delivery.payload, NavGoal).iteration == 0
        finally:
            bus.close()
            peer.close()


def test_a_recorder_and_a_runner_that_missed_scan_done_end_by_asking_the_planner(tiny_catalog, tmp_path):
    """The planner serves its ScanDone once sent, and its latest Recomposition: a recorder and a
    runner's monitor that were not listening when they were published (both start after them) still
    end the scan, by query, and the recorder writes the scan's final recomposition."""
    from services.app.monitor import ScanMonitor
    from services.recorder.recording import recorded_messages
    from services.recorder.service import RecorderService

    env = _env(tiny_catalog, tmp_path)
    out = tmp_path / "recording"
    with Stack(_deployment(tiny_catalog.root), _specs(0.0, {}), restart=False, extra_env=env) as stack:
        seen = _watch(stack, tmp_path / "go")
        (published,) = seen[keys.SCAN_DONE]  # published and gone: nobody below heard it
        recorder = RecorderService(DeploymentConfig(robot="r1", scan="s1", services={"recorder": {
            "out_dir": str(out), "catalog": str(tiny_catalog.root), "scan_end_query_period_s": 0.3}}))
        recorder.start(Bus(open_session(TransportConfig(connect=[stack.router.endpoint])), "r1", "s1"))
        monitor = ScanMonitor(stack.router.endpoint, "r1", "s1", scan_end_query_period_s=0.3)
        try:
            deadline = time.monotonic() + 20
            while not (recorder.finished and monitor.poll(0.05)) and time.monotonic() < deadline:
                recorder.step(0.05)
        finally:
            monitor.close()
            recorder.close()
    assert recorder.counters["scan_end_queried"] == 1 and recorder.counters["final_recomposition_queried"] == 1
    final = seen[keys.RECOMPOSITION][-1]
    assert final.iteration == published.iterations - 1
    written = json.loads((out / "recomposition.json").read_text())
    assert [o["id"] for o in written["objects"]] == [o.id for o in final.objects]
    lines = [json.loads(line) for line in (out / "recompositions.jsonl").read_text().splitlines()]
    assert [line["iteration"] for line in lines] == [final.iteration]  # the final one, asked for
    assert monitor.progress.scan_end_by_query and monitor.progress.done.reason == published.reason
    assert (out / "recomposition.json").exists() and (out / "scene.glb").exists()
    (recorded,) = [m for m in recorded_messages(out / "recording.mcap") if m.topic == "recompose/r1/scan/done"]
    assert decode(recorded.payload, ScanDone).iterations == published.iterations
