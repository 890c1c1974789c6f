"""The recomposition as a ROS 2 MarkerArray and the map -> odom correction as a TFMessage, decoded
back with rosbags' own deserialiser and checked against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.geometry import make_pose, yaw_matrix
from common.messages import Layout, PlacedObject, Recomposition, Wall
from common.obb import OBB
from services.capture.ros2.markers import (
    CUBE,
    DELETEALL,
    LINE_LIST,
    LINE_STRIP,
    TEXT_VIEW_FACING,
    category_color,
    correction_tf,
    recomposition_markers,
)
from services.capture.ros2.messages import MARKER_ARRAY, TF_MESSAGE, TYPESTORE, decode_tf


def small_recomposition() -> Recomposition:
    """A 4 x 3 m room (floor at z 0.1), two walls, a chair turned 0.5 rad and an upright table."""
    layout = Layout(floor=np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]]), floor_z=0.1,
                    walls=[Wall(p0=np.array([0.0, 0.0]), p1=np.array([4.0, 0.0]), height=2.5),
                           Wall(p0=np.array([4.0, 0.0]), p1=np.array([4.0, 3.0]), height=2.0)])
    chair = PlacedObject(id=3, category="chair", obb=OBB.from_yaw([1.0, 1.0, 0.55], 0.5, [0.5, 0.6, 0.9]))
    table = PlacedObject(id=7, category="table", obb=OBB.from_yaw([2.5, 2.0, 0.45], 0.0, [1.2, 0.8, 0.7]))
    return Recomposition(iteration=4, layout=layout, objects=[chair, table])


def decoded_markers(recomposition: Recomposition, **kwargs) -> list:
    return TYPESTORE.deserialize_cdr(recomposition_markers(recomposition, **kwargs), MARKER_ARRAY).markers


def xyz(point) -> list[float]:
    return [point.x, point.y, point.z]


def test_markers_are_a_deleteall_then_a_box_and_a_label_per_object_then_the_layout():
    markers = decoded_markers(small_recomposition(), stamp_s=12.25)
    assert [(m.ns, m.id, m.type) for m in markers] == [
        ("", 0, CUBE), ("chair", 3, CUBE), ("labels", 3, TEXT_VIEW_FACING), ("table", 7, CUBE),
        ("labels", 7, TEXT_VIEW_FACING), ("layout", 0, LINE_STRIP), ("layout", 1, LINE_LIST)]
    assert markers[0].action == DELETEALL and all(m.action == 0 for m in markers[1:])
    for marker in markers:
        assert marker.header.frame_id == "map"
        assert (marker.header.stamp.sec, marker.header.stamp.nanosec) == (12, 250_000_000)
        assert (marker.lifetime.sec, marker.lifetime.nanosec) == (0, 0)


def test_each_box_sits_at_its_obb_with_its_category():
    chair, _, table, _ = decoded_markers(small_recomposition(), stamp_s=1.0)[1:5]
    assert xyz(chair.pose.position) == [1.0, 1.0, 0.55]
    orientation = chair.pose.orientation
    np.testing.assert_allclose([orientation.w, orientation.x, orientation.y, orientation.z],
                               [math.cos(0.25), 0.0, 0.0, math.sin(0.25)], atol=1e-12)
    assert xyz(chair.scale) == [0.5, 0.6, 0.9]
    assert chair.text == "chair"
    assert xyz(table.pose.position) == [2.5, 2.0, 0.45] and xyz(table.scale) == [1.2, 0.8, 0.7]
    assert table.pose.orientation.w == 1.0
    r, g, b = category_color("chair")
    assert [chair.color.r, chair.color.g, chair.color.b] == pytest.approx([r, g, b])
    assert chair.color.a == pytest.approx(0.5)
    assert category_color("table") != category_color("chair")


def test_labels_float_above_their_boxes():
    markers = decoded_markers(small_recomposition(), stamp_s=1.0)
    chair_label, table_label = markers[2], markers[4]
    assert xyz(chair_label.pose.position) == pytest.approx([1.0, 1.0, 0.55 + 0.45 + 0.15])
    assert xyz(table_label.pose.position) == pytest.approx([2.5, 2.0, 0.45 + 0.35 + 0.15])
    assert chair_label.text == "chair 3" and chair_label.scale.z == pytest.approx(0.15)


def test_floor_is_a_closed_strip_and_walls_are_their_outlines():
    floor, walls = decoded_markers(small_recomposition(), stamp_s=1.0)[5:]
    assert [xyz(p) for p in floor.points] == [[0, 0, 0.1], [4, 0, 0.1], [4, 3, 0.1], [0, 3, 0.1], [0, 0, 0.1]]
    assert floor.scale.x == pytest.approx(0.03)
    expected = [[0, 0, 0.1], [4, 0, 0.1], [4, 0, 0.1], [4, 0, 2.6], [4, 0, 2.6], [0, 0, 2.6], [0, 0, 2.6], [0, 0, 0.1],
                [4, 0, 0.1], [4, 3, 0.1], [4, 3, 0.1], [4, 3, 2.1], [4, 3, 2.1], [4, 0, 2.1], [4, 0, 2.1], [4, 0, 0.1]]
    np.testing.assert_allclose([xyz(p) for p in walls.points], expected, atol=1e-12)


def test_an_empty_recomposition_is_only_the_deleteall_and_bad_stamps_are_refused():
    markers = decoded_markers(Recomposition(), frame_id="world", stamp_s=0.0)
    assert [(m.type, m.action, m.header.frame_id) for m in markers] == [(CUBE, DELETEALL, "world")]
    for stamp in (-1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="stamp_s"):
            recomposition_markers(Recomposition(), stamp_s=stamp)
    with pytest.raises(ValueError, match="frame_id"):
        recomposition_markers(Recomposition(), frame_id="", stamp_s=0.0)


def test_correction_tf_round_trips_map_to_odom():
    T_map_odom = make_pose(yaw_matrix(0.3), [1.5, -0.25, 0.0])
    payload = correction_tf(T_map_odom, 7.5)
    raw = TYPESTORE.deserialize_cdr(payload, TF_MESSAGE).transforms
    assert len(raw) == 1 and raw[0].header.frame_id == "map" and raw[0].child_frame_id == "odom"
    assert (raw[0].header.stamp.sec, raw[0].header.stamp.nanosec) == (7, 500_000_000)
    assert xyz(raw[0].transform.translation) == [1.5, -0.25, 0.0]
    rotation = raw[0].transform.rotation
    np.testing.assert_allclose([rotation.w, rotation.z], [math.cos(0.15), math.sin(0.15)], atol=1e-12)
    (transform,) = decode_tf(payload)
    np.testing.assert_allclose(transform.T_parent_child, T_map_odom, atol=1e-12)


def test_correction_tf_refuses_what_is_not_a_rigid_transform():
    with pytest.raises(ValueError, match=r"expected \(4, 4\), got \(3, 3\)"):
        correction_tf(np.eye(3), 0.0)
    scaled = np.eye(4)
    scaled[0, 0] = 2.0
    for bad in (scaled, np.full((4, 4), np.nan)):
        with pytest.raises(ValueError, match="rigid"):
            correction_tf(bad, 0.0)
    with pytest.raises(ValueError, match="distinct"):
        correction_tf(np.eye(4), 0.0, parent="odom")
    with pytest.raises(ValueError, match="stamp_s"):
        correction_tf(np.eye(4), -2.0)
