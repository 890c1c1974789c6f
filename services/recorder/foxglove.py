"""Our messages as Foxglove's, so Foxglove and other MCAP tools can show a scan's recording (docs/recordings.md).

The recorder keeps every message in our msgpack wire form (services.recorder.recording); beside
those raw channels it writes the channels of this module, in the protobuf schemas of the
maintained ``foxglove_schemas_protobuf`` package: one small function per channel, pure (message
in, protobuf message out), and :func:`foxglove_messages` to pick them per message type. Frames:
``map`` (the world frame of DESIGN §1), ``odom`` (the base's odometry, placed in the map by the
localisation correction) and ``camera`` (OpenCV axes, as Foxglove's image frames are).

What each channel draws, and where it comes from:

- ``camera/color`` CompressedImage: the frame's colour as JPEG; ``camera/depth`` RawImage:
  its depth as ``16UC1`` millimetres; ``camera/calibration`` CameraCalibration: its pinhole K
  (no distortion), which lets the 3D panel draw the camera's frustum and project the image
  (every ``frame_stride``-th frame: these are the recorder's main cost);
- ``tf`` FrameTransform: map -> camera per frame (``T_world_cam``) and map -> odom per
  localisation correction (``T_map_odom``);
- ``objects/cloud`` PointCloud: every fused object cloud of a SceneState (paper §4.1), coloured
  by instance id, decimated to ``max_cloud_points`` so a recording's size stays bounded;
- ``map/occupancy`` Grid: the SceneState's 2D occupancy grid on the floor, with RGBA fields;
- ``recomposition`` SceneUpdate: the layout (floor outline, walls as thin boxes) and every placed
  object as its refined OBB with its category as a text label (paper §4), replacing the last one;
- ``views`` SceneUpdate: every goal (an arrow at the target pose and its path) and every view
  taken (an arrow along the camera's optical axis), accumulating over the scan.
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass

import cv2
import numpy as np
from foxglove_schemas_protobuf.ArrowPrimitive_pb2 import ArrowPrimitive
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.Grid_pb2 import Grid
from foxglove_schemas_protobuf.KeyValuePair_pb2 import KeyValuePair
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.Point3_pb2 import Point3
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.TextPrimitive_pb2 import TextPrimitive
from foxglove_schemas_protobuf.Vector2_pb2 import Vector2
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.message import Message as ProtobufMessage
from google.protobuf.timestamp_pb2 import Timestamp

from common import keys
from common.codec import Message
from common.geometry import camera_heading, is_rigid, matrix_to_quat, yaw_to_quat
from common.messages import (
    FREE,
    OBSTACLE,
    LocalisationCorrection,
    NavGoal,
    Recomposition,
    RGBDFrame,
    SceneState,
    ViewDone,
)
from services.recorder.exports import WALL_THICKNESS_M, category_colour

MAP_FRAME, ODOM_FRAME, CAMERA_FRAME = "map", "odom", "camera"
"""Frame ids of the Foxglove channels: the map (world), the odometry frame, the camera (OpenCV axes)."""
ROOT = "/foxglove"
"""Every Foxglove topic is ``/foxglove/<robot>/<channel>``, apart from the raw ``recompose/<robot>/...`` keys."""
COLOR, DEPTH, CALIBRATION, TF = "camera/color", "camera/depth", "camera/calibration", "tf"
CLOUD, OCCUPANCY, RECOMPOSITION, VIEWS = "objects/cloud", "map/occupancy", "recomposition", "views"
CHANNELS = {COLOR: CompressedImage, DEPTH: RawImage, CALIBRATION: CameraCalibration, TF: FrameTransform,
            CLOUD: PointCloud, OCCUPANCY: Grid, RECOMPOSITION: SceneUpdate, VIEWS: SceneUpdate}
"""Channel name (under ``/foxglove/<robot>/``) -> its Foxglove message type."""

LINE_WIDTH_M = 0.03
"""Width of the floor outline and the goals' paths, metres."""
ARROW_LENGTH_M = 0.4
"""Length of a goal's or view's arrow, metres."""
LABEL_SIZE_PX = 14.0
"""Font size of the object labels, screen pixels (scale invariant)."""
BOX_ALPHA = 0.5
"""Opacity of the object boxes."""
GRID_RGBA = {FREE: (225, 225, 225, 110), OBSTACLE: (40, 40, 40, 230)}
"""Colour of the free and obstacle cells of the occupancy grid; unknown cells are transparent."""
_F32, _U8, _U32 = PackedElementField.FLOAT32, PackedElementField.UINT8, PackedElementField.UINT32
CLOUD_POINT = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
                        ("alpha", "u1"), ("instance", "<u4")])
"""One point of ``objects/cloud``: position (m, map frame), RGBA of its instance, fusion's instance id."""
GRID_CELL = np.dtype([("occupancy", "u1"), ("red", "u1"), ("green", "u1"), ("blue", "u1"), ("alpha", "u1")])
"""One cell of ``map/occupancy``: the OccupancyGrid value (0 unknown, 1 free, 2 obstacle) and its RGBA."""


@dataclass
class FoxgloveConfig:
    """The Foxglove channels the recorder writes beside the raw ones."""

    enabled: bool = True
    """Write the Foxglove channels (off: only the raw msgpack channels, as before)."""
    jpeg_quality: int = 90
    """JPEG quality of ``camera/color``, 1-100."""
    frame_stride: int = 1
    """Draw every n-th RGBDFrame (by its sequence number; 1 = every frame): each costs a JPEG encode and
    a second copy of the depth in the file, so a 30 fps camera may want fewer."""
    max_cloud_points: int = 100_000
    """At most this many points per ``objects/cloud`` message (20 bytes each): a SceneState with more
    keeps every k-th point of each object, the smallest k that fits."""

    def __post_init__(self) -> None:
        if self.frame_stride < 1:
            raise ValueError(f"recorder.foxglove.frame_stride: expected >= 1, got {self.frame_stride!r}")
        if not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"recorder.foxglove.jpeg_quality: expected 1-100, got {self.jpeg_quality!r}")
        if self.max_cloud_points < 1:
            raise ValueError(f"recorder.foxglove.max_cloud_points: expected >= 1, got {self.max_cloud_points!r}")


def topic(robot: str, channel: str) -> str:
    """The Foxglove topic of ``channel`` (a key of :data:`CHANNELS`) for ``robot``."""
    if channel not in CHANNELS:
        raise ValueError(f"channel: expected one of {sorted(CHANNELS)}, got {channel!r}")
    return f"{ROOT}/{keys.check_name(robot, 'robot')}/{channel}"


def timestamp(stamp_s: float) -> Timestamp:
    """A protobuf Timestamp of ``stamp_s`` seconds since the epoch (finite, >= 0)."""
    if not math.isfinite(stamp_s) or stamp_s < 0:
        raise ValueError(f"stamp_s: expected finite seconds >= 0, got {stamp_s}")
    seconds = int(math.floor(stamp_s))
    return Timestamp(seconds=seconds, nanos=min(int(round((stamp_s - seconds) * 1e9)), 999_999_999))


def _quaternion(wxyz: np.ndarray) -> Quaternion:
    w, x, y, z = (float(v) for v in wxyz)
    return Quaternion(x=x, y=y, z=z, w=w)


def _pose(position: np.ndarray, wxyz: np.ndarray = (1.0, 0.0, 0.0, 0.0)) -> Pose:
    x, y, z = (float(v) for v in position)
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=_quaternion(wxyz))


def _color(rgba: tuple[float, ...] | np.ndarray) -> Color:
    """A Color from RGBA in [0, 1]."""
    r, g, b, a = (float(v) for v in rgba)
    return Color(r=r, g=g, b=b, a=a)


def instance_rgb(ids: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 colours of instance ``ids`` (N,): golden-ratio hues, so neighbouring ids differ."""
    hues = (np.asarray(ids, dtype=np.float64).reshape(-1) * 0.618033988749895) % 1.0
    rgb = np.array([colorsys.hsv_to_rgb(hue, 0.75, 0.95) for hue in hues], dtype=np.float64).reshape(-1, 3)
    return np.round(rgb * 255).astype(np.uint8)


def _rigid(T: np.ndarray, name: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if not is_rigid(T):
        raise ValueError(f"{name}: expected a finite (4, 4) rigid transform, got\n{T}")
    return T


def frame_transform(T_parent_child: np.ndarray, parent: str, child: str, stamp_s: float) -> FrameTransform:
    """``child`` placed in ``parent`` by the rigid ``T_parent_child`` (4, 4) (parent point = T @ child point)."""
    T = _rigid(T_parent_child, "T_parent_child")
    if not parent or not child or parent == child:
        raise ValueError(f"frame_transform: expected two distinct frame ids, got {parent!r} -> {child!r}")
    x, y, z = (float(v) for v in T[:3, 3])
    return FrameTransform(timestamp=timestamp(stamp_s), parent_frame_id=parent, child_frame_id=child,
                          translation=Vector3(x=x, y=y, z=z), rotation=_quaternion(matrix_to_quat(T[:3, :3])))


def camera_transform(frame: RGBDFrame) -> FrameTransform:
    """map -> camera at the frame: its ``T_world_cam`` (capture's map-frame estimate)."""
    return frame_transform(frame.T_world_cam, MAP_FRAME, CAMERA_FRAME, frame.header.stamp)


def odom_transform(correction: LocalisationCorrection) -> FrameTransform:
    """map -> odom by a localisation correction (``T_map_odom``)."""
    return frame_transform(correction.T_map_odom, MAP_FRAME, ODOM_FRAME, correction.header.stamp)


def _image_size(frame: RGBDFrame, image: np.ndarray, name: str) -> None:
    if image.shape[:2] != (frame.height, frame.width):
        raise ValueError(f"{name}: expected ({frame.height}, {frame.width}) as the frame says, got {image.shape[:2]}")


def color_image(frame: RGBDFrame, jpeg_quality: int = 90) -> CompressedImage:
    """The frame's colour (H, W, 3) RGB as a JPEG of ``jpeg_quality`` (1-100), in the camera frame."""
    color = np.asarray(frame.color)
    _image_size(frame, color, "color")
    if color.dtype != np.uint8 or color.ndim != 3 or color.shape[2] != 3:
        raise ValueError(f"color: expected (H, W, 3) uint8, got {color.shape} {color.dtype}")
    ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(color, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
    if not ok:
        raise ValueError(f"color: OpenCV could not encode a {color.shape} image as JPEG")
    return CompressedImage(timestamp=timestamp(frame.header.stamp), frame_id=CAMERA_FRAME, data=jpeg.tobytes(),
                           format="jpeg")


def depth_image(frame: RGBDFrame) -> RawImage:
    """The frame's depth as ``16UC1`` millimetres (0 = invalid), whatever its ``depth_scale``: kept as it
    is at 1 mm per unit, else rescaled and clipped to 65.535 m."""
    depth = np.asarray(frame.depth)
    _image_size(frame, depth, "depth")
    if depth.dtype != np.uint16 or depth.ndim != 2:
        raise ValueError(f"depth: expected (H, W) uint16, got {depth.shape} {depth.dtype}")
    if not math.isclose(frame.depth_scale, 0.001, rel_tol=1e-9):
        depth = np.clip(np.round(depth * (frame.depth_scale * 1000.0)), 0, 65535).astype(np.uint16)
    return RawImage(timestamp=timestamp(frame.header.stamp), frame_id=CAMERA_FRAME, width=frame.width,
                    height=frame.height, encoding="16UC1", step=2 * frame.width,
                    data=np.ascontiguousarray(depth, dtype="<u2").tobytes())


def camera_calibration(frame: RGBDFrame) -> CameraCalibration:
    """The frame's pinhole intrinsics K (3, 3), no distortion (``plumb_bob`` with zeros), P = [K | 0]."""
    K = np.asarray(frame.K, dtype=np.float64)
    if K.shape != (3, 3) or not np.isfinite(K).all():
        raise ValueError(f"K: expected finite (3, 3), got {K.shape}")
    P = np.hstack([K, np.zeros((3, 1))])
    return CameraCalibration(timestamp=timestamp(frame.header.stamp), frame_id=CAMERA_FRAME, width=frame.width,
                             height=frame.height, distortion_model="plumb_bob", D=[0.0] * 5,
                             K=K.ravel().tolist(), R=np.eye(3).ravel().tolist(), P=P.ravel().tolist())


def object_cloud(state: SceneState, max_points: int = 100_000) -> PointCloud:
    """Every object cloud of ``state`` as one PointCloud in the map frame, coloured by instance id
    (fields :data:`CLOUD_POINT`); more than ``max_points`` in all keeps every k-th point of each
    object, the smallest k that fits."""
    if max_points < 1:
        raise ValueError(f"max_points: expected >= 1, got {max_points}")
    total = sum(len(o.points) for o in state.objects)
    step = max(1, math.ceil(total / max_points))
    parts = []
    for obj in state.objects:
        points = np.asarray(obj.points, dtype=np.float32).reshape(-1, 3)[::step]
        part = np.zeros(len(points), dtype=CLOUD_POINT)
        part["x"], part["y"], part["z"] = points[:, 0], points[:, 1], points[:, 2]
        red, green, blue = instance_rgb([obj.id])[0]
        part["red"], part["green"], part["blue"], part["alpha"] = red, green, blue, 255
        part["instance"] = obj.id
        parts.append(part)
    cloud = np.concatenate(parts) if parts else np.zeros(0, dtype=CLOUD_POINT)
    field_types = {"x": _F32, "y": _F32, "z": _F32, "red": _U8, "green": _U8, "blue": _U8, "alpha": _U8,
                   "instance": _U32}
    fields = [PackedElementField(name=name, offset=CLOUD_POINT.fields[name][1], type=field_types[name])
              for name in CLOUD_POINT.names]
    return PointCloud(timestamp=timestamp(state.header.stamp), frame_id=MAP_FRAME, pose=_pose((0.0, 0.0, 0.0)),
                      point_stride=CLOUD_POINT.itemsize, fields=fields, data=cloud.tobytes())


def occupancy_grid(state: SceneState) -> Grid:
    """The state's occupancy grid (H rows along y, W columns along x) at the floor height, its corner at
    the grid's origin; fields :data:`GRID_CELL` (the cell value and an RGBA of :data:`GRID_RGBA`)."""
    cells = np.asarray(state.grid.cells)
    if cells.ndim != 2 or cells.dtype != np.uint8:
        raise ValueError(f"grid.cells: expected (H, W) uint8, got {cells.shape} {cells.dtype}")
    grid = np.zeros(cells.shape, dtype=GRID_CELL)
    grid["occupancy"] = cells
    for value, (red, green, blue, alpha) in GRID_RGBA.items():
        where = cells == value
        grid["red"][where], grid["green"][where], grid["blue"][where], grid["alpha"][where] = red, green, blue, alpha
    origin_x, origin_y = (float(v) for v in state.grid.origin)
    fields = [PackedElementField(name=name, offset=GRID_CELL.fields[name][1], type=_U8) for name in GRID_CELL.names]
    resolution = float(state.grid.resolution)
    return Grid(timestamp=timestamp(state.header.stamp), frame_id=MAP_FRAME,
                pose=_pose((origin_x, origin_y, state.layout.floor_z)), column_count=cells.shape[1],
                cell_size=Vector2(x=resolution, y=resolution), row_stride=cells.shape[1] * GRID_CELL.itemsize,
                cell_stride=GRID_CELL.itemsize, fields=fields, data=grid.tobytes())


def layout_entity(recomposition: Recomposition) -> SceneEntity:
    """The room layout: the floor polygon as a closed line at ``floor_z``, each wall as a thin box."""
    layout, stamp = recomposition.layout, timestamp(recomposition.header.stamp)
    floor = np.asarray(layout.floor, dtype=np.float64).reshape(-1, 2)
    lines = []
    if len(floor) >= 3:
        lines.append(LinePrimitive(type=LinePrimitive.LINE_LOOP, pose=_pose((0.0, 0.0, 0.0)), thickness=LINE_WIDTH_M,
                                   points=[Point3(x=float(x), y=float(y), z=float(layout.floor_z)) for x, y in floor],
                                   color=_color((0.9, 0.9, 0.9, 1.0))))
    cubes = []
    for wall in layout.walls:
        along = np.asarray(wall.p1, dtype=np.float64) - np.asarray(wall.p0, dtype=np.float64)
        length = float(np.linalg.norm(along))
        if length < 1e-6:
            continue
        middle = (np.asarray(wall.p0) + np.asarray(wall.p1)) / 2
        centre = (middle[0], middle[1], layout.floor_z + wall.height / 2)
        cubes.append(CubePrimitive(pose=_pose(centre, yaw_to_quat(math.atan2(along[1], along[0]))),
                                   size=Vector3(x=length, y=WALL_THICKNESS_M, z=float(wall.height)),
                                   color=_color((0.85, 0.85, 0.85, 0.3))))
    return SceneEntity(timestamp=stamp, frame_id=MAP_FRAME, id="layout", lines=lines, cubes=cubes)


def object_entity(recomposition: Recomposition, index: int) -> SceneEntity:
    """Object ``index`` of ``recomposition``: its refined OBB in its category's colour, its category
    and id as a label above it; metadata: category, cad_id, score."""
    placed = recomposition.objects[index]
    box, category = placed.obb, placed.category or "object"
    rgba = category_colour(category) / 255.0
    top = box.center[2] + float(np.abs(box.matrix[2]) @ box.extents) / 2  # the box's highest point, any rotation
    ex, ey, ez = (float(v) for v in box.extents)
    return SceneEntity(
        timestamp=timestamp(recomposition.header.stamp), frame_id=MAP_FRAME, id=f"object/{placed.id}",
        cubes=[CubePrimitive(pose=_pose(box.center, box.rotation), size=Vector3(x=ex, y=ey, z=ez),
                             color=_color((*rgba[:3], BOX_ALPHA)))],
        texts=[TextPrimitive(pose=_pose((box.center[0], box.center[1], top + 0.1)), billboard=True,
                             font_size=LABEL_SIZE_PX, scale_invariant=True, color=_color((*rgba[:3], 1.0)),
                             text=f"{category} {placed.id}")],
        metadata=[KeyValuePair(key="category", value=category), KeyValuePair(key="cad_id", value=placed.cad_id),
                  KeyValuePair(key="score", value=f"{placed.score:.4g}")])


def recomposition_scene(recomposition: Recomposition) -> SceneUpdate:
    """The whole recomposition, replacing the last: delete everything, then the layout and every object."""
    stamp = timestamp(recomposition.header.stamp)
    return SceneUpdate(deletions=[SceneEntityDeletion(timestamp=stamp, type=SceneEntityDeletion.ALL)],
                       entities=[layout_entity(recomposition),
                                 *(object_entity(recomposition, i) for i in range(len(recomposition.objects)))])


def _arrow(position: np.ndarray, yaw: float, pitch: float, rgba: tuple[float, ...]) -> ArrowPrimitive:
    """An arrow from ``position`` heading ``yaw`` about +z, tilted down by ``pitch`` (radians)."""
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    rotation = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]]) @ np.array(
        [[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])  # yaw about z after a pitch about y (x toward -z)
    return ArrowPrimitive(pose=_pose(position, matrix_to_quat(rotation)), shaft_length=ARROW_LENGTH_M * 0.7,
                          shaft_diameter=0.03, head_length=ARROW_LENGTH_M * 0.3, head_diameter=0.08,
                          color=_color(rgba))


def goal_scene(goal: NavGoal) -> SceneUpdate:
    """Goal ``iteration`` (entity ``goal/<k>``): an arrow on the floor at the target pose and its path;
    metadata: reason, camera pitch (degrees)."""
    path = np.asarray(goal.path, dtype=np.float64).reshape(-1, 2)
    lines = [LinePrimitive(type=LinePrimitive.LINE_STRIP, pose=_pose((0.0, 0.0, 0.0)), thickness=LINE_WIDTH_M,
                           points=[Point3(x=float(x), y=float(y), z=0.0) for x, y in path],
                           color=_color((0.9, 0.3, 0.2, 1.0)))] if len(path) >= 2 else []
    arrow = _arrow((goal.target.x, goal.target.y, 0.0), goal.target.yaw, 0.0, (0.9, 0.3, 0.2, 1.0))
    entity = SceneEntity(timestamp=timestamp(goal.header.stamp), frame_id=MAP_FRAME, id=f"goal/{goal.iteration}",
                         arrows=[arrow], lines=lines,
                         metadata=[KeyValuePair(key="reason", value=goal.reason),
                                   KeyValuePair(key="camera_pitch_deg", value=f"{math.degrees(goal.camera_pitch):.1f}")])
    return SceneUpdate(entities=[entity])


def view_scene(view: ViewDone) -> SceneUpdate:
    """View ``iteration`` as taken (entity ``view/<k>``): an arrow from the camera along its optical axis."""
    T = _rigid(view.T_world_cam, "T_world_cam")
    yaw, pitch = camera_heading(T)
    arrow = _arrow(T[:3, 3], yaw, pitch, (0.2, 0.5, 0.95, 1.0))
    return SceneUpdate(entities=[SceneEntity(timestamp=timestamp(view.header.stamp), frame_id=MAP_FRAME,
                                             id=f"view/{view.iteration}", arrows=[arrow])])


def foxglove_messages(robot: str, msg: Message, config: FoxgloveConfig) -> list[tuple[str, ProtobufMessage]]:
    """The (topic, Foxglove message) pairs that draw ``msg`` of ``robot``; [] for a type none draws,
    for a frame between strides (``config.frame_stride``), and for all when ``config.enabled`` is off."""
    if not config.enabled:
        return []
    if isinstance(msg, RGBDFrame):
        if msg.header.seq % config.frame_stride:
            return []
        return [(topic(robot, COLOR), color_image(msg, config.jpeg_quality)), (topic(robot, DEPTH), depth_image(msg)),
                (topic(robot, CALIBRATION), camera_calibration(msg)), (topic(robot, TF), camera_transform(msg))]
    if isinstance(msg, SceneState):
        return [(topic(robot, CLOUD), object_cloud(msg, config.max_cloud_points)),
                (topic(robot, OCCUPANCY), occupancy_grid(msg))]
    if isinstance(msg, Recomposition):
        return [(topic(robot, RECOMPOSITION), recomposition_scene(msg))]
    if isinstance(msg, LocalisationCorrection):
        return [(topic(robot, TF), odom_transform(msg))]
    if isinstance(msg, NavGoal):
        return [(topic(robot, VIEWS), goal_scene(msg))]
    if isinstance(msg, ViewDone):
        return [(topic(robot, VIEWS), view_scene(msg))]
    return []
