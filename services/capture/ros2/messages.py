"""ROS 2 messages as zenoh-bridge-ros2dds carries them: CDR bytes to and from our types (docs/ros2.md).

The bridge (github.com/eclipse-zenoh/zenoh-plugin-ros2dds, read at commit 09d68c0) routes a ROS 2
topic ``/name`` to the Zenoh key expression ``name``: the leading slash dropped, the bridge's
``namespace`` option (default ``/``) prefixed, so ``/tf`` on a bridge with ``namespace: /bot1`` is
``bot1/tf`` (``ros2_name_to_key_expr`` in src/ros2_utils.rs; the prefix applies to absolute names
too). The payload is the DDS sample as serialised: a 4-byte encapsulation header (``00 01 00 00``
little-endian CDR, ``00 00 00 00`` big-endian) then the CDR body, with no Zenoh attachment. Topics
whose writers are TRANSIENT_LOCAL (``/tf_static``) are published with a Zenoh advanced publisher
and a cache, which a late subscriber reads by asking for history.

rmw_zenoh (ROS 2's Zenoh RMW, github.com/ros2/rmw_zenoh, read at commit bfc065f) differs, and is
not what this module targets: a topic's key is ``<domain_id>/<name without its slashes>/<type in
its DDS form, e.g. geometry_msgs::msg::dds_::Twist_>/<type hash RIHS01_...>``; every node,
publisher and subscription also declares a liveliness token under ``@ros2_lv/<domain_id>/...``
(ids, entity kind, namespace and names with ``/`` mangled to ``%``, the type, its hash and QoS),
which is how its graph is discovered; and each sample carries an attachment (sequence number,
source timestamp, source GID). The CDR payload itself is the same.

Decoding uses rosbags' type system (its Humble definitions; the layouts of the types here are
the same in Jazzy), and every decoder does bounded work: a payload larger than its type's limit is
refused before parsing, and sizes, encodings and numbers are checked after. Anything wrong is one
:class:`RosMessageError` saying what.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np
from rosbags.typesys import Stores, get_typestore

from common.geometry import make_pose, matrix_to_quat, matrix_yaw, quat_to_matrix, yaw_to_quat
from common.messages import RobotPose

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
"""The message definitions every encoder and decoder here uses."""

TWIST = "geometry_msgs/msg/Twist"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
BOOL = "std_msgs/msg/Bool"

MAX_SMALL_BYTES = 1 << 16
"""Largest Twist, Odometry or CameraInfo payload accepted, bytes (an Odometry is ~0.7 kB)."""
MAX_BOOL_BYTES = 8
"""Largest Bool payload accepted, bytes (5, padded to the 4-byte alignment at most)."""
MAX_TF_BYTES = 1 << 20
"""Largest TFMessage payload accepted, bytes (~90 bytes per transform)."""
MAX_IMAGE_BYTES = 64 << 20
"""Largest Image payload accepted, bytes (a 1280x720 rgb8 image is 2.8 MB)."""
MAX_IMAGE_SIDE = 8192
"""Largest image width or height accepted, pixels."""
DEPTH_MM = 0.001
"""Metres per unit of a 16UC1 depth image (REP 118: millimetres)."""

_CHANNELS = {"rgb8": 3, "bgr8": 3}
"""Colour encodings read, with their channels (8 bits each)."""
_DEPTH_DTYPES = {"16UC1": np.dtype("<u2"), "32FC1": np.dtype("<f4")}
"""Depth encodings read: millimetres as uint16, or metres as float32 (NaN/inf = no depth)."""


class RosMessageError(ValueError):
    """A payload that is not a valid message of the expected type (bad CDR, sizes, numbers)."""


def ros_key(namespace: str, topic: str) -> str:
    """The Zenoh key expression of ROS topic ``topic`` behind a bridge with ``namespace``.

    ``ros_key("/bot1", "/tf") == "bot1/tf"``, ``ros_key("", "cmd_vel") == "cmd_vel"``; a relative
    topic is taken from the root, as a node without namespace would resolve it.
    """
    parts = [part for part in f"{namespace}/{topic}".split("/") if part]
    if not parts or not topic.strip("/"):
        raise ValueError(f"ros topic: expected a name, got namespace {namespace!r} topic {topic!r}")
    for part in parts:
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", part):
            raise ValueError(f"ros topic {topic!r} in namespace {namespace!r}: {part!r} is not a ROS name token "
                             "(letters, digits and _ , not starting with a digit)")
    return "/".join(parts)


# ---------------------------------------------------------------- shared pieces


def _decode(payload: bytes, typename: str, max_bytes: int) -> object:
    if not isinstance(payload, bytes | bytearray | memoryview):
        raise RosMessageError(f"{typename}: expected bytes, got {type(payload).__name__}")
    if len(payload) > max_bytes:
        raise RosMessageError(f"{typename}: payload of {len(payload)} bytes exceeds the {max_bytes}-byte limit")
    try:
        return TYPESTORE.deserialize_cdr(bytes(payload), typename)
    except Exception as exc:  # rosbags raises SerdeError, struct.error, ValueError... on bad bytes
        raise RosMessageError(f"{typename}: not valid CDR ({len(payload)} bytes): {exc}") from exc


def _encode(message: object, typename: str) -> bytes:
    return bytes(TYPESTORE.serialize_cdr(message, typename))


def _new(typename: str, **fields):
    return TYPESTORE.types[typename](**fields)


def _finite(typename: str, what: str, *values: float) -> None:
    if not all(math.isfinite(value) for value in values):
        raise RosMessageError(f"{typename}: {what} is not finite: {values}")


def _header(stamp_s: float, frame_id: str):
    if not math.isfinite(stamp_s) or stamp_s < 0:
        raise ValueError(f"stamp: expected finite seconds >= 0, got {stamp_s}")
    sec = int(math.floor(stamp_s))
    nanosec = min(int(round((stamp_s - sec) * 1e9)), 999_999_999)
    return _new("std_msgs/msg/Header", stamp=_new("builtin_interfaces/msg/Time", sec=sec, nanosec=nanosec),
                frame_id=frame_id)


def _stamp_s(header) -> float:
    """Seconds of a header's stamp (nanoseconds beyond 1e9 are refused, as ROS would)."""
    if not 0 <= header.stamp.nanosec < 1_000_000_000:
        raise RosMessageError(f"header stamp: nanosec {header.stamp.nanosec} out of range")
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def _quat_wxyz(orientation, typename: str) -> np.ndarray:
    quat = np.array([orientation.w, orientation.x, orientation.y, orientation.z])
    _finite(typename, "orientation", *quat)
    norm = float(np.linalg.norm(quat))
    if not 0.9 < norm < 1.1:  # ROS expects unit quaternions; far from it is a corrupt message
        raise RosMessageError(f"{typename}: orientation quaternion has norm {norm:.3g}, expected 1")
    return quat / norm


def _ros_quat(rotation: np.ndarray):
    w, x, y, z = matrix_to_quat(rotation)
    return _new("geometry_msgs/msg/Quaternion", x=float(x), y=float(y), z=float(z), w=float(w))


def _vector(typename: str, x: float, y: float, z: float):
    return _new(typename, x=float(x), y=float(y), z=float(z))


# ---------------------------------------------------------------- Twist


def encode_twist(linear_mps: float, angular_rps: float) -> bytes:
    """A geometry_msgs/Twist: forward speed (m/s, base +x) and turn rate (rad/s, about +z)."""
    if not (math.isfinite(linear_mps) and math.isfinite(angular_rps)):
        raise ValueError(f"twist: expected finite velocities, got {linear_mps}, {angular_rps}")
    return _encode(_new(TWIST, linear=_vector("geometry_msgs/msg/Vector3", linear_mps, 0, 0),
                        angular=_vector("geometry_msgs/msg/Vector3", 0, 0, angular_rps)), TWIST)


def decode_twist(payload: bytes) -> tuple[float, float]:
    """(linear x m/s, angular z rad/s) of a geometry_msgs/Twist; a planar base ignores the rest."""
    twist = _decode(payload, TWIST, MAX_SMALL_BYTES)
    values = (twist.linear.x, twist.linear.y, twist.linear.z, twist.angular.x, twist.angular.y, twist.angular.z)
    _finite(TWIST, "velocity", *values)
    return float(twist.linear.x), float(twist.angular.z)


# ---------------------------------------------------------------- Bool (an e-stop)


def encode_bool(value: bool) -> bytes:
    """A std_msgs/Bool (an e-stop button's state: True engaged)."""
    return _encode(_new(BOOL, data=bool(value)), BOOL)


def decode_bool(payload: bytes) -> bool:
    """The value of a std_msgs/Bool: 4 header bytes, the value byte (0 or 1), at most 3 of padding."""
    message = _decode(payload, BOOL, MAX_BOOL_BYTES)
    if payload[4] not in (0, 1):  # rosbags reads any non-zero byte as True; a Bool is 0 or 1
        raise RosMessageError(f"{BOOL}: value byte {payload[4]}, expected 0 or 1")
    return bool(message.data)


# ---------------------------------------------------------------- Odometry


@dataclass
class OdometrySample:
    """One nav_msgs/Odometry, planar: where the base is in its odometry frame, and how it moves."""

    pose: RobotPose
    """Base pose in ``frame_id`` (x, y m; yaw rad about +z)."""
    stamp_s: float
    """Header stamp, seconds (the robot's clock)."""
    frame_id: str = "odom"
    """The odometry frame."""
    child_frame_id: str = "base_link"
    """The base frame."""
    linear_mps: float = 0.0
    """Forward speed in the base frame, m/s."""
    angular_rps: float = 0.0
    """Turn rate about +z, rad/s."""


def encode_odometry(sample: OdometrySample) -> bytes:
    """A nav_msgs/Odometry of a planar pose and velocity (covariances zero: unknown)."""
    pose = _new("geometry_msgs/msg/Pose", position=_vector("geometry_msgs/msg/Point", sample.pose.x, sample.pose.y, 0),
                orientation=_ros_quat(quat_to_matrix(yaw_to_quat(sample.pose.yaw))))
    twist = _new(TWIST, linear=_vector("geometry_msgs/msg/Vector3", sample.linear_mps, 0, 0),
                 angular=_vector("geometry_msgs/msg/Vector3", 0, 0, sample.angular_rps))
    message = _new(ODOMETRY, header=_header(sample.stamp_s, sample.frame_id), child_frame_id=sample.child_frame_id,
                   pose=_new("geometry_msgs/msg/PoseWithCovariance", pose=pose, covariance=np.zeros(36)),
                   twist=_new("geometry_msgs/msg/TwistWithCovariance", twist=twist, covariance=np.zeros(36)))
    return _encode(message, ODOMETRY)


def decode_odometry(payload: bytes) -> OdometrySample:
    """The planar pose (yaw of the orientation about +z) and velocity of a nav_msgs/Odometry."""
    message = _decode(payload, ODOMETRY, MAX_SMALL_BYTES)
    position, twist = message.pose.pose.position, message.twist.twist
    _finite(ODOMETRY, "position", position.x, position.y, position.z)
    _finite(ODOMETRY, "twist", twist.linear.x, twist.angular.z)
    rotation = quat_to_matrix(_quat_wxyz(message.pose.pose.orientation, ODOMETRY))
    return OdometrySample(pose=RobotPose(x=float(position.x), y=float(position.y), yaw=float(matrix_yaw(rotation))),
                          stamp_s=_stamp_s(message.header), frame_id=message.header.frame_id,
                          child_frame_id=message.child_frame_id, linear_mps=float(twist.linear.x),
                          angular_rps=float(twist.angular.z))


# ---------------------------------------------------------------- TF


@dataclass
class StampedTransform:
    """One geometry_msgs/TransformStamped: where ``child`` is in ``parent``."""

    parent: str
    """Parent frame id (the header's frame_id)."""
    child: str
    """Child frame id."""
    T_parent_child: np.ndarray
    """(4, 4) rigid transform mapping child-frame points into the parent frame."""
    stamp_s: float
    """Header stamp, seconds (0 for many static transforms)."""


def encode_tf(transforms: list[StampedTransform]) -> bytes:
    """A tf2_msgs/TFMessage of ``transforms``."""
    stamped = []
    for transform in transforms:
        T = np.asarray(transform.T_parent_child, dtype=np.float64)
        stamped.append(_new("geometry_msgs/msg/TransformStamped", header=_header(transform.stamp_s, transform.parent),
                            child_frame_id=transform.child,
                            transform=_new("geometry_msgs/msg/Transform",
                                           translation=_vector("geometry_msgs/msg/Vector3", *T[:3, 3]),
                                           rotation=_ros_quat(T[:3, :3]))))
    return _encode(_new(TF_MESSAGE, transforms=stamped), TF_MESSAGE)


def decode_tf(payload: bytes) -> list[StampedTransform]:
    """The transforms of a tf2_msgs/TFMessage (each with a parent, a child and a unit rotation)."""
    message = _decode(payload, TF_MESSAGE, MAX_TF_BYTES)
    transforms = []
    for stamped in message.transforms:
        parent, child = stamped.header.frame_id.lstrip("/"), stamped.child_frame_id.lstrip("/")
        if not parent or not child or parent == child:
            raise RosMessageError(f"{TF_MESSAGE}: transform {parent!r} -> {child!r} needs two distinct frame ids")
        translation = stamped.transform.translation
        _finite(TF_MESSAGE, f"translation of {child!r}", translation.x, translation.y, translation.z)
        rotation = quat_to_matrix(_quat_wxyz(stamped.transform.rotation, TF_MESSAGE))
        transforms.append(StampedTransform(parent=parent, child=child, stamp_s=_stamp_s(stamped.header),
                                           T_parent_child=make_pose(rotation, [translation.x, translation.y,
                                                                               translation.z])))
    return transforms


# ---------------------------------------------------------------- Image


@dataclass
class ColorImage:
    """A colour sensor_msgs/Image as RGB."""

    rgb: np.ndarray
    """(H, W, 3) uint8, RGB order whatever the wire encoding (rgb8 or bgr8)."""
    stamp_s: float
    """Header stamp, seconds."""
    frame_id: str
    """The optical frame the image is in."""


@dataclass
class DepthImage:
    """A depth sensor_msgs/Image in the units capture publishes."""

    depth: np.ndarray
    """(H, W) uint16 in ``depth_scale`` units, 0 = no depth."""
    depth_scale: float
    """Metres per unit (0.001: a 16UC1 image is millimetres; a 32FC1 one is converted to them)."""
    stamp_s: float
    """Header stamp, seconds."""
    frame_id: str
    """The optical frame the image is in."""


def encode_image(pixels: np.ndarray, encoding: str, stamp_s: float, frame_id: str) -> bytes:
    """A sensor_msgs/Image: ``pixels`` (H, W, 3) uint8 for rgb8/bgr8 (stored as given), (H, W)
    uint16 for 16UC1, (H, W) float32 for 32FC1; little-endian, rows unpadded."""
    pixels = np.ascontiguousarray(pixels)
    if encoding in _CHANNELS:
        expected_dtype, expected_ndim = np.dtype(np.uint8), 3
    elif encoding in _DEPTH_DTYPES:
        expected_dtype, expected_ndim = _DEPTH_DTYPES[encoding], 2
    else:
        raise ValueError(f"image encoding: expected one of {sorted([*_CHANNELS, *_DEPTH_DTYPES])}, got {encoding!r}")
    if pixels.ndim != expected_ndim or pixels.dtype != expected_dtype or (expected_ndim == 3 and pixels.shape[2] != 3):
        raise ValueError(f"image {encoding}: expected {expected_ndim}-d {expected_dtype} pixels, got "
                         f"{pixels.shape} {pixels.dtype}")
    data = pixels.view(np.uint8).reshape(-1)
    height, width = pixels.shape[:2]
    return _encode(_new(IMAGE, header=_header(stamp_s, frame_id), height=height, width=width, encoding=encoding,
                        is_bigendian=0, step=width * (pixels.itemsize * (3 if expected_ndim == 3 else 1)),
                        data=data), IMAGE)


def _image_rows(message, bytes_per_pixel: int) -> np.ndarray:
    """(H, W * bytes_per_pixel) uint8 rows of an Image, padding dropped, after its size checks."""
    height, width, step = int(message.height), int(message.width), int(message.step)
    if not (0 < height <= MAX_IMAGE_SIDE and 0 < width <= MAX_IMAGE_SIDE):
        raise RosMessageError(f"{IMAGE}: size {width}x{height} outside 1..{MAX_IMAGE_SIDE}")
    if step < width * bytes_per_pixel:
        raise RosMessageError(f"{IMAGE} {message.encoding}: step {step} is shorter than a row "
                              f"({width} x {bytes_per_pixel} bytes)")
    if len(message.data) != step * height:
        raise RosMessageError(f"{IMAGE} {message.encoding}: {len(message.data)} data bytes, expected step x height "
                              f"= {step} x {height} = {step * height}")
    if message.is_bigendian not in (0, 1):
        raise RosMessageError(f"{IMAGE}: is_bigendian is {message.is_bigendian}, expected 0 or 1")
    return np.asarray(message.data, dtype=np.uint8).reshape(height, step)[:, :width * bytes_per_pixel]


def decode_color(payload: bytes) -> ColorImage:
    """A colour image (rgb8 or bgr8) as RGB (H, W, 3) uint8."""
    message = _decode(payload, IMAGE, MAX_IMAGE_BYTES)
    if message.encoding not in _CHANNELS:
        raise RosMessageError(f"{IMAGE}: colour encoding {message.encoding!r}, expected one of {sorted(_CHANNELS)}")
    rows = _image_rows(message, _CHANNELS[message.encoding])
    pixels = rows.reshape(int(message.height), int(message.width), 3)
    rgb = pixels[..., ::-1] if message.encoding == "bgr8" else pixels
    return ColorImage(rgb=np.ascontiguousarray(rgb), stamp_s=_stamp_s(message.header),
                      frame_id=message.header.frame_id)


def decode_depth(payload: bytes) -> DepthImage:
    """A depth image: 16UC1 millimetres as they are, 32FC1 metres rounded to millimetres (NaN, inf,
    <= 0 and beyond uint16's 65.535 m become 0, no depth)."""
    message = _decode(payload, IMAGE, MAX_IMAGE_BYTES)
    if message.encoding not in _DEPTH_DTYPES:
        raise RosMessageError(f"{IMAGE}: depth encoding {message.encoding!r}, expected one of {sorted(_DEPTH_DTYPES)}")
    dtype = _DEPTH_DTYPES[message.encoding]
    rows = _image_rows(message, dtype.itemsize)
    values = np.ascontiguousarray(rows).view(dtype.newbyteorder(">" if message.is_bigendian else "<"))
    values = values.reshape(int(message.height), int(message.width))
    if message.encoding == "16UC1":
        depth = values.astype(np.uint16)
    else:
        millimetres = np.where(np.isfinite(values), values.astype(np.float64) / DEPTH_MM, 0.0)
        millimetres = np.rint(millimetres)
        depth = np.where((millimetres > 0) & (millimetres <= np.iinfo(np.uint16).max), millimetres, 0).astype(np.uint16)
    return DepthImage(depth=depth, depth_scale=DEPTH_MM, stamp_s=_stamp_s(message.header),
                      frame_id=message.header.frame_id)


# ---------------------------------------------------------------- CameraInfo


@dataclass
class Intrinsics:
    """A sensor_msgs/CameraInfo's pinhole intrinsics (distortion is carried, not applied)."""

    K: np.ndarray
    """(3, 3) intrinsic matrix of the image grid, pixels."""
    width: int
    """Image width, pixels."""
    height: int
    """Image height, pixels."""
    stamp_s: float = 0.0
    """Header stamp, seconds."""
    frame_id: str = ""
    """The optical frame."""
    distortion_model: str = "plumb_bob"
    """ROS distortion model name."""
    D: np.ndarray = field(default_factory=lambda: np.zeros(5))
    """Distortion coefficients of ``distortion_model``."""


def encode_camera_info(intrinsics: Intrinsics) -> bytes:
    """A sensor_msgs/CameraInfo of ``intrinsics`` (R identity, P = [K | 0], no binning, no ROI)."""
    K = np.asarray(intrinsics.K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K: expected (3, 3), got {K.shape}")
    projection = np.hstack([K, np.zeros((3, 1))])
    roi = _new("sensor_msgs/msg/RegionOfInterest", x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    message = _new(CAMERA_INFO, header=_header(intrinsics.stamp_s, intrinsics.frame_id), height=intrinsics.height,
                   width=intrinsics.width, distortion_model=intrinsics.distortion_model,
                   d=np.asarray(intrinsics.D, dtype=np.float64), k=K.reshape(9), r=np.eye(3).reshape(9),
                   p=projection.reshape(12), binning_x=0, binning_y=0, roi=roi)
    return _encode(message, CAMERA_INFO)


def decode_camera_info(payload: bytes) -> Intrinsics:
    """The intrinsics of a sensor_msgs/CameraInfo, checked: a pinhole K (fx, fy > 0, principal
    point on the image, last row 0 0 1), finite distortion, no binning."""
    message = _decode(payload, CAMERA_INFO, MAX_SMALL_BYTES)
    width, height = int(message.width), int(message.height)
    if not (0 < width <= MAX_IMAGE_SIDE and 0 < height <= MAX_IMAGE_SIDE):
        raise RosMessageError(f"{CAMERA_INFO}: size {width}x{height} outside 1..{MAX_IMAGE_SIDE}")
    K = np.asarray(message.k, dtype=np.float64).reshape(3, 3)
    D = np.asarray(message.d, dtype=np.float64)
    _finite(CAMERA_INFO, "K", *K.reshape(-1))
    _finite(CAMERA_INFO, "D", *D)
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]) or K[1, 0] != 0:
        raise RosMessageError(f"{CAMERA_INFO}: K is not a pinhole matrix (fx, fy > 0, last row 0 0 1):\n{K}")
    if not (0 <= K[0, 2] <= width and 0 <= K[1, 2] <= height):
        raise RosMessageError(f"{CAMERA_INFO}: principal point ({K[0, 2]}, {K[1, 2]}) off the {width}x{height} image")
    if message.binning_x > 1 or message.binning_y > 1:
        raise RosMessageError(f"{CAMERA_INFO}: binning {message.binning_x}x{message.binning_y} is not supported")
    return Intrinsics(K=K, width=width, height=height, stamp_s=_stamp_s(message.header),
                      frame_id=message.header.frame_id, distortion_model=message.distortion_model, D=D)
