"""The live viewer over real Zenoh: a scan's messages on loopback, read back from the .rrd it wrote."""

from __future__ import annotations

import threading
import time

import numpy as np
from planner_rooms import room_grid, room_layout, scene_state
from rrd_rows import latest, rrd_rows

from common import keys
from common.codec import encode
from common.config import TransportConfig
from common.geometry import camera_pose, yaw_to_quat
from common.messages import (
    Interest,
    NavGoal,
    ObjectState,
    PlacedObject,
    Recomposition,
    RGBDFrame,
    RobotPose,
    ScanDone,
    ViewDone,
)
from common.obb import OBB
from common.transport import Delivery, Publisher, open_session
from services.app.launcher import EmbeddedRouter, free_port
from services.app.viewer.entities import LogConfig
from services.app.viewer.live import BackgroundViewer, ScanViewer, ViewerConfig
from services.app.viewer.sinks import Outputs, close_recording, open_recording

ROBOT = "r1"


def _frame(position) -> RGBDFrame:
    return RGBDFrame(K=np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]]), width=64, height=48,
                     T_world_cam=camera_pose(np.asarray(position, dtype=float), 0.5, 0.2),
                     color=np.full((48, 64, 3), 90, np.uint8), depth=np.full((48, 64), 1200, np.uint16))


def _viewer(session, path, **config) -> ScanViewer:
    recording, _ = open_recording(Outputs(save=path), "test")
    return ScanViewer(session, ROBOT, recording, ViewerConfig(**config))


def _delivery(topic: str, payload: bytes, received: float) -> Delivery:
    return Delivery(topic, payload, received, key=keys.topic(ROBOT, topic))


def _stamped(msg, scan="s1"):
    return encode(msg.stamped(ROBOT, scan, 0))


def test_frames_are_rate_limited_and_bad_or_foreign_messages_skipped(client, tmp_path):
    viewer = _viewer(client, tmp_path / "scan.rrd", max_frame_hz=2.0, log=LogConfig(catalog=str(tmp_path)))
    frames = [(0.0, _frame([1.0, 1.0, 1.2])), (0.3, _frame([1.1, 1.0, 1.2])), (0.6, _frame([1.2, 1.0, 1.2]))]
    for received, frame in frames:  # 2 Hz: the one 0.3 s after the first is skipped, undecoded
        viewer.handle(_delivery(keys.RGBD, _stamped(frame), received))
    viewer.handle(_delivery(keys.RECOMPOSITION, b"\x93not a message", 1.0))
    viewer.handle(_delivery(keys.NAV_GOAL, _stamped(NavGoal(iteration=1, path=np.zeros((0, 2))), scan="old"), 1.1))
    viewer.handle(_delivery(keys.SCAN_DONE, _stamped(ScanDone(iterations=1)), 1.2))
    viewer.close()
    close_recording(viewer.logger.recording)
    stats = viewer.stats
    assert viewer.scan == "s1" and viewer.done is not None
    assert stats.logged == {keys.RGBD: 2, keys.SCAN_DONE: 1} and stats.frames_skipped == 1
    assert stats.rejected == {keys.RECOMPOSITION: 1} and stats.other_scan == {"old": 1} and not stats.failed
    camera = [row["Transform3D:translation"] for row in rrd_rows(tmp_path / "scan.rrd")["/world/camera"]
              if row.get("Transform3D:translation")]
    np.testing.assert_allclose(camera, [[[1.0, 1.0, 1.2]], [[1.2, 1.0, 1.2]]])


def test_a_scan_over_zenoh_is_logged(router, client, tiny_catalog, tmp_path):
    path = tmp_path / "scan.rrd"
    viewer = _viewer(open_session(TransportConfig(connect=[router.endpoint])), path, max_frame_hz=100.0,
                     log=LogConfig(catalog=str(tiny_catalog.root), max_cloud_points=500))
    stop = threading.Event()
    running = threading.Thread(target=viewer.run, args=(stop,), kwargs={"until_done": True, "quiet_s": 0.5})
    running.start()
    try:
        def publisher(topic, scan="s1"):
            return Publisher(client, keys.topic(ROBOT, topic), ROBOT, scan, large=True)

        goals, frames, states = publisher(keys.NAV_GOAL), publisher(keys.RGBD), publisher(keys.FUSION_STATE)
        recompositions, interests = publisher(keys.RECOMPOSITION), publisher(keys.INTEREST)
        views, done, stale = publisher(keys.VIEW), publisher(keys.SCAN_DONE), publisher(keys.RECOMPOSITION, scan="old")
        time.sleep(1.0)  # let the subscriptions reach the router
        model = tiny_catalog.of_category("table")[0]
        box = OBB.from_yaw([1.5, 1.0, model.extents[2] / 2], 0.7, model.extents)
        table = PlacedObject(id=4, category="table", cad_id=model.id, translation=box.center, rotation=yaw_to_quat(0.7),
                             obb=box, score=0.9)
        cloud = np.random.default_rng(1).uniform(0.5, 2.0, (1800, 3)).astype(np.float32)
        sent = [(goals, NavGoal(iteration=0, path=np.zeros((0, 2)))), (frames, _frame([0.5, 0.6, 1.25])),
                (views, ViewDone(iteration=0, pose=RobotPose(0.5, 0.6, 0.5),
                                 T_world_cam=camera_pose(np.array([0.5, 0.6, 1.25]), 0.5, 0.2))),
                (states, scene_state(0, room_grid(3.0, 2.0), room_layout(3.0, 2.0),
                                     [ObjectState(id=4, points=cloud, version=1)], RobotPose(0.5, 0.6, 0.5))),
                (stale, Recomposition(iteration=5, objects=[])),
                (recompositions, Recomposition(iteration=0, layout=room_layout(3.0, 2.0), objects=[table])),
                (interests, Interest(iteration=0, heat_voxels=np.ones((3, 3), np.float32),
                                     heat=np.array([1.0, 2.0, 3.0], np.float32))),
                (goals, NavGoal(iteration=1, target=RobotPose(2.0, 1.5, 1.0), path=np.array([[0.5, 0.6], [2.0, 1.5]]))),
                (done, ScanDone(iterations=2, reason="view budget spent"))]
        for publish, msg in sent:
            publish.put(msg)
            time.sleep(0.05)
        client.put(keys.topic(ROBOT, keys.INTEREST), b"\x81\xa4type\xa8Interest")  # a bad payload
        running.join(timeout=30)
        assert not running.is_alive()
    finally:
        stop.set()
        running.join()
        viewer.close()
        close_recording(viewer.logger.recording)
    assert viewer.stats.rejected == {keys.INTEREST: 1} and viewer.stats.other_scan == {"old": 1}
    assert sum(viewer.stats.logged.values()) == 8 and not viewer.stats.failed
    rows = rrd_rows(path)
    np.testing.assert_allclose(latest(rows, "/world/camera", "Transform3D:translation"), [[0.5, 0.6, 1.25]])
    np.testing.assert_allclose(latest(rows, "/world/recomposition/4", "Boxes3D:centers"), [table.translation], atol=1e-6)
    assert latest(rows, "/world/recomposition/4", "Boxes3D:labels") == ["table #4"]
    assert len(latest(rows, "/world/scene/objects/4", "Points3D:positions")) == 500
    assert len(latest(rows, "/world/planner/heat", "Points3D:positions")) == 3
    np.testing.assert_allclose(latest(rows, "/world/goal", "Transform3D:translation"), [[2.0, 1.5, 1.25]], atol=1e-6)
    assert latest(rows, "/world/robot/views", "Points3D:labels") == ["view 0"]


def test_the_background_viewer_waits_for_its_router_and_closes_promptly_without_one(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    recording, _ = open_recording(Outputs(save=tmp_path / "none.rrd"), "test")
    nobody = BackgroundViewer(TransportConfig(connect=[endpoint]), ROBOT, recording, connect_timeout_s=600)
    time.sleep(1.0)
    closing = time.monotonic()
    assert nobody.close() is None and time.monotonic() - closing < 5

    recording, _ = open_recording(Outputs(save=tmp_path / "scan.rrd"), "test")
    waiting = BackgroundViewer(TransportConfig(connect=[endpoint]), ROBOT, recording, connect_timeout_s=600,
                               config=ViewerConfig(log=LogConfig(catalog=str(tmp_path))))
    time.sleep(1.0)  # the viewer is trying to connect before the router is up, as in the demo
    router = EmbeddedRouter(listen=[endpoint])
    try:
        deadline = time.monotonic() + 20
        while waiting.viewer is None:
            assert time.monotonic() < deadline, "the viewer never connected"
            time.sleep(0.1)
        session = open_session(TransportConfig(connect=[router.endpoint]))
        time.sleep(1.0)
        Publisher(session, keys.topic(ROBOT, keys.SCAN_DONE), ROBOT, "s1", large=True).put(ScanDone(iterations=3))
        stats = waiting.close(quiet_s=1.0)
        session.close()
    finally:
        router.close()
    assert stats is not None and stats.logged == {keys.SCAN_DONE: 1}
