"""The recorder service over real Zenoh: records a scan's topics, writes the outputs on ScanDone."""

from __future__ import annotations

import io
import json
import time

import numpy as np
import trimesh
from mcap.reader import make_reader
from planner_rooms import room_grid, room_layout, scene_state

from common import keys
from common.codec import decode, encode
from common.config import DeploymentConfig, TransportConfig
from common.geometry import yaw_to_quat
from common.messages import (
    NavGoal,
    PlacedObject,
    Recomposition,
    RGBDFrame,
    RobotPose,
    ScanDone,
    ViewDone,
)
from common.obb import OBB
from common.transport import Bus, Publisher, alive_now, open_session
from services.app.launcher import ServiceSpec, Stack
from services.recorder.recording import recorded_messages, segment_paths
from services.recorder.replay import recording_info
from services.recorder.service import RecorderService


def _placed(catalog, object_id, x):
    model = catalog.of_category("sofa")[0]
    box = OBB.from_yaw([x, 1.0, model.extents[2] / 2], 0.3, model.extents)
    return PlacedObject(id=object_id, category="sofa", cad_id=model.id, translation=box.center,
                        rotation=yaw_to_quat(0.3), obb=box, score=0.7)


def test_recorder_records_and_exports(tiny_catalog, tmp_path, foxglove_channels):
    out = tmp_path / "out"
    deployment = DeploymentConfig(robot="r1", scan="s1", services={
        "recorder": {"out_dir": str(out), "catalog": str(tiny_catalog.root), "flush_period_s": 0.2}})
    with Stack(deployment, [ServiceSpec("recorder")], restart=False) as stack:
        session = open_session(TransportConfig(connect=[stack.router.endpoint]))

        def publisher(topic, scan="s1"):
            return Publisher(session, keys.topic("r1", topic), "r1", scan, large=True)

        goals, views, states = publisher(keys.NAV_GOAL), publisher(keys.VIEW), publisher(keys.FUSION_STATE)
        recompositions, frames, done = publisher(keys.RECOMPOSITION), publisher(keys.RGBD), publisher(keys.SCAN_DONE)
        stale = publisher(keys.NAV_GOAL, scan="old-scan")
        time.sleep(1.0)  # let the subscription propagate
        goals.put(NavGoal(iteration=0, path=np.zeros((0, 2))))
        frames.put(RGBDFrame(width=64, height=48, color=np.zeros((48, 64, 3), np.uint8),
                              depth=np.full((48, 64), 1500, np.uint16)))
        views.put(ViewDone(iteration=0, pose=RobotPose(0.5, 0.5, 0.0)))
        grid = room_grid(4.0, 3.0, known=lambda xy: xy[:, 0] < 2.0)
        states.put(scene_state(0, grid, room_layout(4.0, 3.0), [], RobotPose(0.5, 0.5, 0.0)))
        recompositions.put(Recomposition(iteration=0, layout=room_layout(4.0, 3.0),
                                         objects=[_placed(tiny_catalog, 1, 1.0)]))
        stale.put(NavGoal(iteration=9))
        session.put(keys.topic("r1", keys.NAV_GOAL), b"\x93garbage")
        goals.put(NavGoal(iteration=1, target=RobotPose(2.0, 1.0, 0.0), path=np.array([[0.5, 0.5], [2.0, 1.0]])))
        views.put(ViewDone(iteration=1, pose=RobotPose(2.0, 1.0, 0.0)))
        recompositions.put(Recomposition(iteration=1, layout=room_layout(4.0, 3.0),
                                         objects=[_placed(tiny_catalog, 1, 1.1), _placed(tiny_catalog, 2, 3.0)]))
        done.put(ScanDone(iterations=2, reason="no frontier left"))
        deadline = time.monotonic() + 30
        while not (out / "recomposition.json").exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        goals.put(NavGoal(iteration=2))  # after ScanDone: not recorded
        time.sleep(0.3)
        session.close()
        assert stack.processes["recorder"].poll() is None
    final = json.loads((out / "recomposition.json").read_text())
    assert [o["id"] for o in final["objects"]] == [1, 2] and final["objects"][0]["translation"][0] == 1.1
    lines = [json.loads(line) for line in (out / "recompositions.jsonl").read_text().splitlines()]
    assert [line["iteration"] for line in lines] == [0, 1] and len(lines[1]["objects"]) == 2
    scene = trimesh.load(io.BytesIO((out / "scene.glb").read_bytes()), file_type="glb")
    assert sorted(n for n in scene.graph.nodes_geometry if n.startswith("object_")) == ["object_1", "object_2"]
    assert (out / "topdown.png").read_bytes()[:4] == b"\x89PNG"
    messages = list(recorded_messages(out / "recording.mcap"))
    counts: dict[str, int] = {}
    for message in messages:
        counts[message.topic.removeprefix("recompose/r1/")] = counts.get(message.topic.removeprefix("recompose/r1/"), 0) + 1
    assert counts == {"nav/goal": 2, "sensor/rgbd": 1, "sensor/view": 2, "fusion/state": 1, "recomposition": 2,
                      "scan/done": 1}
    frame = next(m for m in messages if m.type_name == "RGBDFrame")
    assert decode(frame.payload, RGBDFrame).depth[0, 0] == 1500
    channels = foxglove_channels(out / "recording.mcap")
    assert sorted(topic.removeprefix("/foxglove/r1/") for topic in channels) == [
        "camera/calibration", "camera/color", "camera/depth", "map/occupancy", "objects/cloud", "recomposition",
        "tf", "views"]
    assert [e.id for e in channels["/foxglove/r1/recomposition"][-1].entities] == ["layout", "object/1", "object/2"]
    assert [e.id for u in channels["/foxglove/r1/views"] for e in u.entities] == ["goal/0", "view/0", "goal/1",
                                                                                  "view/1"]
    assert np.frombuffer(channels["/foxglove/r1/camera/depth"][0].data, "<u2")[0] == 1500
    with open(out / "recording.mcap", "rb") as stream:
        reader = make_reader(stream)
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = {a.name: a for a in reader.iter_attachments()}
    identity = metadata["recompose"]
    assert (identity["robot"], identity["scan"]) == ("r1", "s1")
    assert json.loads(identity["message_versions"])["RGBDFrame"] == RGBDFrame.VERSION
    assert metadata["recompose.scan_done"] == {"iterations": "2", "reason": "no frontier left", "objects": "2",
                                               "raw_messages": "9", "foxglove_messages": "12"}
    assert json.loads(attachments["deployment.json"].data)["services"]["recorder"]["flush_period_s"] == 0.2
    assert attachments["recomposition.json"].data == (out / "recomposition.json").read_bytes()
    assert attachments["topdown.png"].data == (out / "topdown.png").read_bytes()


def _wait(condition, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.1)


def test_a_recorder_killed_mid_scan_writes_the_next_segment_and_readers_see_every_message_once(tiny_catalog,
                                                                                               tmp_path):
    out = tmp_path / "out"
    deployment = DeploymentConfig(robot="r1", scan="s1", services={
        "recorder": {"out_dir": str(out), "catalog": str(tiny_catalog.root), "flush_period_s": 0.2,
                     "final_recomposition_wait_s": 1.0}})  # no planner to ask for recomposition 3
    first = out / "recording.mcap"

    def goals_recorded() -> list[int]:
        return [decode(m.payload, NavGoal).iteration for m in recorded_messages(first) if m.type_name == "NavGoal"]

    with Stack(deployment, [ServiceSpec("recorder")], restart=True) as stack:
        session = open_session(TransportConfig(connect=[stack.router.endpoint]))
        goals = Publisher(session, keys.topic("r1", keys.NAV_GOAL), "r1", "s1")
        recompositions = Publisher(session, keys.topic("r1", keys.RECOMPOSITION), "r1", "s1", large=True)
        done = Publisher(session, keys.topic("r1", keys.SCAN_DONE), "r1", "s1")
        time.sleep(1.0)  # let the subscription propagate
        for iteration in (0, 1):
            goals.put(NavGoal(iteration=iteration))
        recompositions.put(Recomposition(iteration=1, objects=[_placed(tiny_catalog, 1, 1.0)]))
        _wait(lambda: goals_recorded() == [0, 1], 20, "the first goals on disk")
        stack.processes["recorder"].kill()  # SIGKILL: no summary, no footer
        _wait(lambda: stack.restarts.get("recorder") == 1 and stack.processes["recorder"].poll() is None
              and alive_now(session, keys.robot_alive("r1", "recorder"), timeout_s=0.5), 30, "the restart")
        time.sleep(1.0)  # its subscription propagates
        for iteration in (2, 3):
            goals.put(NavGoal(iteration=iteration))
        done.put(ScanDone(iterations=4, reason="view budget spent"))
        _wait(lambda: (out / "recomposition.json").exists(), 30, "the outputs")
        session.close()
    assert segment_paths(out) == [first, out / "recording.1.mcap"]
    assert goals_recorded() == [0, 1, 2, 3], "every goal once, in order, across both segments"
    assert [m.type_name for m in recorded_messages(out)][-1] == "ScanDone"
    info = recording_info(first)
    assert (info.complete, info.segments, info.identity["scan"]) == (False, 2, "s1")
    final = json.loads((out / "recomposition.json").read_text())
    assert [o["id"] for o in final["objects"]] == [1], "the recomposition from before the kill (recompositions.jsonl)"


def _recorder(out, router, catalog, **config) -> RecorderService:
    """A recorder in this process on its own session to ``router``."""
    recorder = RecorderService(DeploymentConfig(robot="r1", scan="s1", services={"recorder": {
        "out_dir": str(out), "catalog": str(catalog.root), "flush_period_s": 0.2, **config}}))
    recorder.start(Bus(open_session(TransportConfig(connect=[router.endpoint])), "r1", "s1"))
    return recorder


def _run_until_finished(recorder: RecorderService, timeout_s: float) -> float:
    """Step ``recorder`` until it wrote the scan's outputs; the seconds it took."""
    started = time.monotonic()
    while not recorder.finished:
        assert time.monotonic() - started < timeout_s, "the recorder did not write the outputs"
        recorder.step(0.05)
    return time.monotonic() - started


def _scan_without_its_final_recomposition(client, catalog) -> None:
    """Recompositions 0 and 1, then ScanDone(iterations=3): recomposition 2 was lost on the way."""
    recompositions = Publisher(client, keys.topic("r1", keys.RECOMPOSITION), "r1", "s1", large=True)
    done = Publisher(client, keys.topic("r1", keys.SCAN_DONE), "r1", "s1")
    time.sleep(1.0)  # let the recorder's subscription propagate
    for iteration in (0, 1):
        recompositions.put(Recomposition(iteration=iteration, objects=[_placed(catalog, 1, 1.0)]))
    time.sleep(0.3)
    done.put(ScanDone(iterations=3, reason="view budget spent"))


def test_a_lost_final_recomposition_is_asked_for_before_the_outputs_are_written(tiny_catalog, tmp_path, router,
                                                                                   client):
    """The planner serves its latest Recomposition: on a ScanDone of 3 iterations with only
    recompositions 0 and 1 in, the recorder asks for it and writes the outputs of iteration 2."""
    out = tmp_path / "out"
    final = Recomposition(iteration=2, objects=[_placed(tiny_catalog, 1, 1.2), _placed(tiny_catalog, 2, 3.0)])
    final.stamped("r1", "s1", 2)
    asked = []
    key = keys.topic("r1", keys.RECOMPOSITION)

    def serve(query) -> None:
        asked.append(time.monotonic())
        query.reply(key, encode(final))

    planner = client.declare_queryable(key, serve)
    recorder = _recorder(out, router, tiny_catalog)
    try:
        _scan_without_its_final_recomposition(client, tiny_catalog)
        _run_until_finished(recorder, 20)
    finally:
        recorder.close()
        planner.undeclare()
    assert recorder.counters["final_recomposition_queried"] == 1 and len(asked) >= 1
    assert recorder.counters["final_recomposition_missing"] == 0
    written = json.loads((out / "recomposition.json").read_text())
    assert [o["id"] for o in written["objects"]] == [1, 2] and written["objects"][0]["translation"][0] == 1.2
    lines = [json.loads(line) for line in (out / "recompositions.jsonl").read_text().splitlines()]
    assert [line["iteration"] for line in lines] == [0, 1, 2]
    recorded = [decode(m.payload, Recomposition).iteration for m in recorded_messages(out / "recording.mcap")
                if m.type_name == "Recomposition"]
    assert recorded == [0, 1, 2]  # the answer recorded as the lost message would have been
    with open(out / "recording.mcap", "rb") as stream:
        metadata = {m.name: m.metadata for m in make_reader(stream).iter_metadata()}
    assert metadata["recompose.scan_done"]["objects"] == "2"


def test_the_outputs_wait_for_the_final_recomposition_a_bounded_time(tiny_catalog, tmp_path, router, client):
    """Nobody answers: the outputs are written after ``final_recomposition_wait_s`` with the latest held."""
    out = tmp_path / "out"
    recorder = _recorder(out, router, tiny_catalog, final_recomposition_wait_s=1.5, scan_end_query_timeout_s=0.5)
    try:
        _scan_without_its_final_recomposition(client, tiny_catalog)
        deadline = time.monotonic() + 10
        while recorder.done is None:
            assert time.monotonic() < deadline, "the ScanDone did not come"
            recorder.step(0.05)
        waited_s = _run_until_finished(recorder, 10)
    finally:
        recorder.close()
    assert 1.2 <= waited_s < 3.0
    assert recorder.counters["final_recomposition_missing"] == 1 and recorder.counters["final_recomposition_queried"] == 0
    written = json.loads((out / "recomposition.json").read_text())
    assert [o["id"] for o in written["objects"]] == [1] and written["objects"][0]["translation"][0] == 1.0
