"""A recomposition and the localisation correction as ROS 2 messages, for RViz on the robot (docs/ros2.md).

Pure encoders, no transport: :func:`recomposition_markers` makes the visualization_msgs/MarkerArray
CDR of a :class:`~common.messages.Recomposition` (paper §4: the placed objects' boxes, the room
layout of §4.1), :func:`correction_tf` the tf2_msgs/TFMessage of the ``map -> odom`` correction
fusion estimates (``T_map_odom``), so RViz and tf2 on the robot see the map the scan is in. The
bytes are what zenoh-bridge-ros2dds routes to ROS 2 (services.capture.ros2.messages: CDR with its
4-byte header; Humble's layouts, the same on the wire in Jazzy); :mod:`.results` publishes them
from the capture service.
"""

from __future__ import annotations

import math
import zlib

import numpy as np

from common.geometry import is_rigid
from common.messages import Recomposition
from services.capture.ros2.messages import MARKER_ARRAY, TYPESTORE, StampedTransform, encode_tf

CUBE, LINE_STRIP, LINE_LIST, TEXT_VIEW_FACING = 1, 4, 5, 9
"""visualization_msgs/Marker types."""
ADD, DELETEALL = 0, 3
"""visualization_msgs/Marker actions."""
LAYOUT_NAMESPACE = "layout"
"""Marker namespace of the floor outline (id 0) and the walls (id 1)."""
LABEL_NAMESPACE = "labels"
"""Marker namespace of the objects' category labels (a CUBE's text is not drawn by RViz)."""
LINE_WIDTH_M = 0.03
"""Width of the floor and wall lines, metres."""
LABEL_HEIGHT_M = 0.15
"""Height of a label's capital letters, metres; a label floats this far above its box."""
BOX_ALPHA = 0.5
"""Opacity of the object boxes."""

_T = TYPESTORE.types


def category_color(category: str) -> tuple[float, float, float]:
    """A stable colour (r, g, b in [0, 1]) per category: its hue from the name's CRC-32."""
    hue = (zlib.crc32(category.encode()) % 360) / 60.0
    chroma = 0.8
    x = chroma * (1 - abs(hue % 2 - 1))
    r, g, b = [(chroma, x, 0), (x, chroma, 0), (0, chroma, x), (0, x, chroma), (x, 0, chroma), (chroma, 0, x)][int(hue)]
    return r + 0.2, g + 0.2, b + 0.2


def _marker(header, namespace: str, marker_id: int, marker_type: int, action: int = ADD, *,
            center=(0.0, 0.0, 0.0), rotation_wxyz=(1.0, 0.0, 0.0, 0.0), scale=(1.0, 1.0, 1.0),
            rgba=(1.0, 1.0, 1.0, 1.0), points=(), text: str = ""):
    w, x, y, z = (float(value) for value in rotation_wxyz)
    pose = _T["geometry_msgs/msg/Pose"](position=_T["geometry_msgs/msg/Point"](*(float(c) for c in center)),
                                        orientation=_T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w))
    empty = np.zeros(0, np.uint8)
    return _T["visualization_msgs/msg/Marker"](
        header=header, ns=namespace, id=marker_id, type=marker_type, action=action, pose=pose,
        scale=_T["geometry_msgs/msg/Vector3"](*(float(s) for s in scale)),
        color=_T["std_msgs/msg/ColorRGBA"](*(float(c) for c in rgba)),
        lifetime=_T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0), frame_locked=False,
        points=[_T["geometry_msgs/msg/Point"](*(float(c) for c in point)) for point in points], colors=[],
        texture_resource="", texture=_T["sensor_msgs/msg/CompressedImage"](header=header, format="", data=empty),
        uv_coordinates=[], text=text, mesh_resource="",
        mesh_file=_T["visualization_msgs/msg/MeshFile"](filename="", data=empty), mesh_use_embedded_materials=False)


def _header(stamp_s: float, frame_id: str):
    if not math.isfinite(stamp_s) or stamp_s < 0:
        raise ValueError(f"stamp_s: expected finite seconds >= 0, got {stamp_s}")
    if not frame_id:
        raise ValueError("frame_id: expected a frame name, got ''")
    sec = int(math.floor(stamp_s))
    return _T["std_msgs/msg/Header"](
        stamp=_T["builtin_interfaces/msg/Time"](sec=sec, nanosec=min(int(round((stamp_s - sec) * 1e9)), 999_999_999)),
        frame_id=frame_id)


def wall_segments(recomposition: Recomposition) -> np.ndarray:
    """(4 W, 2, 3) line segments of the walls' outlines, world frame, metres: per wall the floor
    edge p0-p1, the side at p1, the top edge p1-p0 and the side at p0."""
    floor_z = recomposition.layout.floor_z
    segments = []
    for wall in recomposition.layout.walls:
        top_z = floor_z + wall.height
        a0, a1 = [*wall.p0, floor_z], [*wall.p1, floor_z]
        b0, b1 = [*wall.p0, top_z], [*wall.p1, top_z]
        segments += [(a0, a1), (a1, b1), (b1, b0), (b0, a0)]
    return np.asarray(segments, dtype=np.float64).reshape(-1, 2, 3)


def recomposition_markers(recomposition: Recomposition, frame_id: str = "map", *, stamp_s: float) -> bytes:
    """The visualization_msgs/MarkerArray CDR of ``recomposition`` in ``frame_id`` at ``stamp_s`` (s).

    In order: a DELETEALL (objects gone since the last array disappear); per object one CUBE at its
    refined OBB (ns its category, id its fusion id, text its category, its category's colour) and
    one TEXT_VIEW_FACING label above it (ns ``labels``, same id); the floor polygon as a closed
    LINE_STRIP at ``floor_z`` (ns ``layout``, id 0) when it has >= 3 vertices; the walls' outlines
    as one LINE_LIST (ns ``layout``, id 1) when there are walls. Lines are LINE_WIDTH_M wide.
    """
    header = _header(stamp_s, frame_id)
    markers = [_marker(header, "", 0, CUBE, DELETEALL)]
    for placed in recomposition.objects:
        box, category = placed.obb, placed.category or "object"
        rgb = category_color(category)
        markers.append(_marker(header, category, placed.id, CUBE, center=box.center, rotation_wxyz=box.rotation,
                               scale=box.extents, rgba=(*rgb, BOX_ALPHA), text=category))
        top = box.center + np.abs(box.matrix) @ box.extents / 2  # the box's bounding height, any rotation
        markers.append(_marker(header, LABEL_NAMESPACE, placed.id, TEXT_VIEW_FACING,
                               center=(box.center[0], box.center[1], top[2] + LABEL_HEIGHT_M),
                               scale=(1.0, 1.0, LABEL_HEIGHT_M), rgba=(*rgb, 1.0), text=f"{category} {placed.id}"))
    floor = np.asarray(recomposition.layout.floor, dtype=np.float64).reshape(-1, 2)
    if len(floor) >= 3:
        ring = np.vstack([floor, floor[:1]])
        points = np.column_stack([ring, np.full(len(ring), recomposition.layout.floor_z)])
        markers.append(_marker(header, LAYOUT_NAMESPACE, 0, LINE_STRIP, scale=(LINE_WIDTH_M, 0, 0),
                               rgba=(0.9, 0.9, 0.9, 1.0), points=points))
    segments = wall_segments(recomposition)
    if len(segments):
        markers.append(_marker(header, LAYOUT_NAMESPACE, 1, LINE_LIST, scale=(LINE_WIDTH_M, 0, 0),
                               rgba=(0.6, 0.6, 0.6, 1.0), points=segments.reshape(-1, 3)))
    message = _T[MARKER_ARRAY](markers=markers)
    return bytes(TYPESTORE.serialize_cdr(message, MARKER_ARRAY))


def correction_tf(T_map_odom: np.ndarray, stamp_s: float, parent: str = "map", child: str = "odom") -> bytes:
    """The tf2_msgs/TFMessage CDR of the localisation correction: ``child`` (the odometry frame) in
    ``parent`` (the map) is ``T_map_odom`` (4, 4) rigid, map pose = T_map_odom @ odometry pose.
    For ``/tf`` (it changes as fusion re-registers): tf2 then completes ``map -> odom -> base_link``."""
    T = np.asarray(T_map_odom, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"T_map_odom: expected (4, 4), got {T.shape}")
    if not is_rigid(T):
        raise ValueError(f"T_map_odom: expected a finite rigid transform, got\n{T}")
    if not parent or not child or parent == child:
        raise ValueError(f"correction_tf: expected two distinct frame ids, got {parent!r} -> {child!r}")
    _header(stamp_s, parent)
    return encode_tf([StampedTransform(parent=parent, child=child, T_parent_child=T, stamp_s=stamp_s)])
