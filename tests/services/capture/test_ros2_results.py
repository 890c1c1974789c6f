"""RosResults over a real router on loopback: the scan's recompositions reach ROS 2 as MarkerArrays
and its localisation corrections as map -> odom on tf, decoded back with rosbags' own deserialiser
and checked against hand-computed values; other scans and garbage are counted, never fatal."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
import zenoh
from planner_rooms import room_layout

from common import keys
from common.codec import Message, encode
from common.config import TransportConfig
from common.geometry import make_pose, yaw_matrix, yaw_to_quat
from common.messages import LocalisationCorrection, PlacedObject, Recomposition
from common.obb import OBB
from common.transport import open_session
from services.capture.ros2.markers import CUBE, DELETEALL, LINE_LIST, LINE_STRIP, TEXT_VIEW_FACING
from services.capture.ros2.messages import MARKER_ARRAY, TF_MESSAGE, TYPESTORE
from services.capture.ros2.results import RosResults, RosResultsConfig

ROBOT, SCAN, NAMESPACE = "r1", "s1", "/bot1"
MARKERS_KEY, TF_KEY = "bot1/recompose/markers", "bot1/tf"


class Heard:
    """The payloads that arrive on a key, with their arrival times (time.monotonic())."""

    def __init__(self, session: zenoh.Session, key: str):
        self.payloads: list[tuple[float, bytes]] = []
        self._arrived = threading.Condition()
        self._subscriber = session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        with self._arrived:
            self.payloads.append((time.monotonic(), sample.payload.to_bytes()))
            self._arrived.notify_all()

    def wait(self, count: int, timeout_s: float = 5.0) -> list[bytes]:
        """The first ``count`` payloads; fails the test when fewer came within ``timeout_s``."""
        with self._arrived:
            assert self._arrived.wait_for(lambda: len(self.payloads) >= count, timeout_s), (
                f"{len(self.payloads)} payloads, expected {count}")
            return [payload for _, payload in self.payloads[:count]]


def wait_matching(session: zenoh.Session, key: str, timeout_s: float = 5.0) -> zenoh.Publisher:
    """A publisher on ``key`` once a subscriber on the other side of the router matches it."""
    publisher = session.declare_publisher(key)
    deadline = time.monotonic() + timeout_s
    while not publisher.matching_status.matching:
        assert time.monotonic() < deadline, f"no subscriber matches {key!r}"
        time.sleep(0.01)
    return publisher


@pytest.fixture
def ros_side(router):
    """A second session, where the bridge and the rest of the stack would be."""
    session = open_session(TransportConfig(connect=[router.endpoint]))
    yield session
    session.close()


@pytest.fixture
def heard(ros_side, client):
    """Listeners on the markers and tf keys, known to the router before RosResults publishes."""
    listeners = Heard(ros_side, MARKERS_KEY), Heard(ros_side, TF_KEY)
    for key in (MARKERS_KEY, TF_KEY):
        wait_matching(client, key).undeclare()
    return listeners


@pytest.fixture
def start(client, ros_side, heard):
    """``start(**config)``: a RosResults on ``client`` and the stack's publishers on ``ros_side``."""
    made = []

    def started(**fields):
        results = RosResults(client, ROBOT, SCAN, RosResultsConfig(namespace=NAMESPACE, **fields))
        made.append(results)
        publishers = {kind: wait_matching(ros_side, keys.topic(ROBOT, name)) for kind, name in
                      ((Recomposition, keys.RECOMPOSITION), (LocalisationCorrection, keys.LOCALISATION))}
        return results, publishers

    yield started
    for results in made:
        results.close()


def put(publishers, message: Message, scan: str = SCAN) -> None:
    publishers[type(message)].put(encode(message.stamped(ROBOT, scan, 0)))


def placed(catalog, object_id: int, category: str, xy, yaw: float) -> PlacedObject:
    """The first ``category`` model of the catalog standing on the floor at ``xy`` turned ``yaw``."""
    model = catalog.of_category(category)[0]
    box = OBB.from_yaw([*xy, model.extents[2] / 2], yaw, model.extents)
    return PlacedObject(id=object_id, category=category, cad_id=model.id, translation=box.center,
                        rotation=yaw_to_quat(yaw), obb=box, score=0.8)


def markers_of(payload: bytes) -> list:
    return TYPESTORE.deserialize_cdr(payload, MARKER_ARRAY).markers


def xyz(point) -> list[float]:
    return [point.x, point.y, point.z]


def wxyz(orientation) -> list[float]:
    return [orientation.w, orientation.x, orientation.y, orientation.z]


def stamp_s(header) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def test_each_recomposition_replaces_the_markers_of_the_last(start, heard, tiny_catalog):
    markers_heard, _ = heard
    results, publishers = start(markers_period_s=0.0)
    chair = placed(tiny_catalog, 3, "chair", (1.0, 1.2), 0.5)
    table = placed(tiny_catalog, 7, "table", (2.5, 2.0), 0.0)
    before = time.time()
    put(publishers, Recomposition(iteration=1, layout=room_layout(4.0, 3.0), objects=[chair, table]))
    first = markers_of(markers_heard.wait(1)[0])
    assert [(m.ns, m.id, m.type, m.action) for m in first] == [
        ("", 0, CUBE, DELETEALL), ("chair", 3, CUBE, 0), ("labels", 3, TEXT_VIEW_FACING, 0),
        ("table", 7, CUBE, 0), ("labels", 7, TEXT_VIEW_FACING, 0), ("layout", 0, LINE_STRIP, 0),
        ("layout", 1, LINE_LIST, 0)]
    for marker in first:
        assert marker.header.frame_id == "map"
        assert before - 0.01 <= stamp_s(marker.header) <= time.time() + 0.01
    chair_box, chair_label, table_box = first[1], first[2], first[3]
    chair_extents = tiny_catalog.of_category("chair")[0].extents
    assert xyz(chair_box.pose.position) == pytest.approx([1.0, 1.2, chair_extents[2] / 2])
    assert wxyz(chair_box.pose.orientation) == pytest.approx([math.cos(0.25), 0.0, 0.0, math.sin(0.25)])
    assert xyz(chair_box.scale) == pytest.approx(list(chair_extents))
    # upright on the floor: the label floats 0.15 m above the box's top, at the box's height
    assert xyz(chair_label.pose.position) == pytest.approx([1.0, 1.2, chair_extents[2] + 0.15])
    assert chair_label.text == "chair 3"
    assert wxyz(table_box.pose.orientation) == pytest.approx([1.0, 0.0, 0.0, 0.0])
    floor, walls = first[5], first[6]
    assert [xyz(p) for p in floor.points] == [[0, 0, 0], [4, 0, 0], [4, 3, 0], [0, 3, 0], [0, 0, 0]]
    assert len(walls.points) == 4 * 4 * 2  # four walls, four edges each, two points an edge

    put(publishers, Recomposition(iteration=2, layout=room_layout(4.0, 3.0), objects=[table]))
    second = markers_of(markers_heard.wait(2)[1])
    assert [(m.ns, m.id, m.action) for m in second[:3]] == [("", 0, DELETEALL), ("table", 7, 0), ("labels", 7, 0)]
    assert "chair" not in {m.ns for m in second}  # the DELETEALL took it off RViz
    deadline = time.monotonic() + 2.0  # counted once its put returned, which may be after it was heard
    while results.counters()["markers_published"] < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert results.counters()["markers_published"] == 2


def test_the_correction_goes_out_as_map_to_odom_and_is_republished(start, heard):
    _, tf_heard = heard
    results, publishers = start()
    (identity,) = TYPESTORE.deserialize_cdr(tf_heard.wait(1)[0], TF_MESSAGE).transforms
    assert (identity.header.frame_id, identity.child_frame_id) == ("map", "odom")
    assert xyz(identity.transform.translation) == [0.0, 0.0, 0.0]  # before any correction: map = odom
    assert wxyz(identity.transform.rotation) == [1.0, 0.0, 0.0, 0.0]

    T_map_odom = make_pose(yaw_matrix(0.4), [1.5, -0.5, 0.0])
    put(publishers, LocalisationCorrection(iteration=2, T_map_odom=T_map_odom, accepted=True, fitness=0.9))
    deadline = time.monotonic() + 5.0
    while not np.allclose(results.T_map_odom, T_map_odom):
        assert time.monotonic() < deadline, "the correction was not taken"
        time.sleep(0.01)
    time.sleep(0.35)  # ~3 periods of 0.1 s
    transforms = [TYPESTORE.deserialize_cdr(payload, TF_MESSAGE).transforms[0]
                  for _, payload in list(tf_heard.payloads)]
    corrected = [t for t in transforms if t.transform.translation.x != 0.0]
    assert len(corrected) >= 2
    for transform in corrected:
        assert (transform.header.frame_id, transform.child_frame_id) == ("map", "odom")
        assert xyz(transform.transform.translation) == pytest.approx([1.5, -0.5, 0.0])
        assert wxyz(transform.transform.rotation) == pytest.approx([math.cos(0.2), 0.0, 0.0, math.sin(0.2)])
    stamps = [stamp_s(t.header) for t in transforms]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)  # each with a fresh stamp


def test_other_scans_are_ignored_and_garbage_is_counted_not_fatal(start, heard, tiny_catalog):
    markers_heard, _ = heard
    results, publishers = start(markers_period_s=0.0)
    chair = placed(tiny_catalog, 3, "chair", (1.0, 1.2), 0.5)
    put(publishers, Recomposition(iteration=9, objects=[chair]), scan="s0")
    put(publishers, LocalisationCorrection(iteration=9, T_map_odom=make_pose(np.eye(3), [5.0, 0.0, 0.0])), scan="s0")
    publishers[Recomposition].put(b"\x93garbage")
    publishers[LocalisationCorrection].put(b"")
    put(publishers, Recomposition(iteration=1, objects=[chair]))
    (payload,) = markers_heard.wait(1)
    assert [(m.ns, m.id) for m in markers_of(payload)] == [("", 0), ("chair", 3), ("labels", 3)]
    deadline = time.monotonic() + 5.0
    while results.counters()["rejected"] + results.counters()["ignored"] < 4:
        assert time.monotonic() < deadline, results.counters()
        time.sleep(0.01)
    counters = results.counters()
    assert (counters["received"], counters["rejected"], counters["ignored"]) == (5, 2, 2)
    np.testing.assert_array_equal(results.T_map_odom, np.eye(4))  # the other scan's correction was not taken
    time.sleep(0.2)  # nothing more comes, and the one sent is counted (once its put returned)
    assert len(markers_heard.payloads) == 1 and results.counters()["markers_published"] == 1


def test_markers_are_sent_again_for_a_late_rviz(start, heard):
    markers_heard, _ = heard
    _, publishers = start(markers_period_s=0.1)
    put(publishers, Recomposition(iteration=1, layout=room_layout(4.0, 3.0)))
    arrays = [markers_of(payload) for payload in markers_heard.wait(3, timeout_s=2.0)]
    assert all([m.ns for m in array] == ["", "layout", "layout"] for array in arrays)
    stamps = [stamp_s(array[0].header) for array in arrays]
    assert stamps == sorted(stamps) and len(set(stamps)) == 3


def test_tf_can_be_left_to_a_ros_localiser_and_close_stops_everything(start, heard, client):
    markers_heard, tf_heard = heard
    results, publishers = start(publish_tf=False, markers_period_s=0.0)
    put(publishers, Recomposition(iteration=1, layout=room_layout(4.0, 3.0)))
    markers_heard.wait(1)
    time.sleep(0.3)
    assert tf_heard.payloads == [] and results.counters()["tf_published"] == 0

    with RosResults(client, ROBOT, SCAN, RosResultsConfig(namespace=NAMESPACE)) as publishing:
        tf_heard.wait(1)
    time.sleep(0.15)  # what was in flight arrives
    count = len(tf_heard.payloads)
    time.sleep(0.3)
    assert len(tf_heard.payloads) == count, "tf still published after close"
    assert not publishing._thread.is_alive()


def test_config_and_initial_correction_are_checked(client):
    for bad in ({"tf_period_s": 0.0}, {"markers_period_s": -1.0}, {"odom_frame": "map"}, {"map_frame": ""}):
        with pytest.raises(ValueError, match="ros results"):
            RosResultsConfig(**bad)
    with pytest.raises(ValueError, match="ros topic"):
        RosResultsConfig(markers_topic="recompose/markers*")
    scaled = np.diag([2.0, 1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="rigid"):
        RosResults(client, ROBOT, SCAN, RosResultsConfig(), T_map_odom=scaled)
