"""A RealSense rosbag1 ``.bag`` (what the RealSense Viewer and SDKs before 2.59 wrote), for tests.

pyrealsense2 2.59's recorder writes rosbag2 only, so the ``.bag`` reading of
services.capture.realsense is tested on files written here with the ``rosbags`` library, in
librealsense's rosbag layout, file format version 3 (src/media/ros/ros_file_format.h,
ros_reader.cpp): ``/file_version``; device and sensor infos as ``diagnostic_msgs/KeyValue``;
per stream a ``realsense_msgs/StreamInfo`` (``.../Depth_0/info``), its ``sensor_msgs/CameraInfo``
(``.../info/camera_info``) and its extrinsics to the group's reference as a
``geometry_msgs/Transform`` (``.../tf/0``); the depth units as a ``std_msgs/Float32`` option; then
each frame as a ``sensor_msgs/Image`` (``.../image/data``, header.seq the frame number and
header.stamp its timestamp) with ``.../image/metadata`` key-values. Static messages sit at
ROS's TIME_MIN (1 ns), frames after it.

Colour goes to sensor 1 ("RGB Camera"), depth to sensor 0 ("Stereo Module") as on a D435i, and
depth may have its own intrinsics (another resolution), so playback has to align it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rosbags.rosbag1 import Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

STREAM_INFO = """# This message defines meta information for a stream
# The stream type is expressed in the topic name

uint32 fps        # The nominal streaming rate, defined in Hz
string encoding   # Stream's data format
bool is_recommended # Is this stream recommended by RealSense SDK
"""
"""librealsense's realsense_msgs/StreamInfo, verbatim: its MD5 must be the reader's."""
STREAM_INFO_MD5 = "311d7e24eac31bb87271d041bf70ff7d"
"""The MD5 librealsense's reader expects of a StreamInfo connection."""
STATIC_NS = 1
"""ROS TIME_MIN: where librealsense reads a file's static description."""


def _typestore():
    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(get_types_from_msg(STREAM_INFO, "realsense_msgs/msg/StreamInfo"))
    return store


def write_realsense_bag(path: Path | str, frames: list, fps: int = 30, depth_K: np.ndarray | None = None,
                        depth_size: tuple[int, int] | None = None, depth_frames: list[np.ndarray] | None = None) -> None:
    """Write ``frames`` (color, depth, depth_scale, K, timestamp_s) as a RealSense ``.bag``.

    ``depth_size`` (width, height) and ``depth_K`` put depth on its own grid (default: the colour
    grid and K); ``depth_frames`` then give the depth images of that grid.
    """
    store = _typestore()
    msgs = store.types
    height, width = frames[0].color.shape[:2]
    depth_width, depth_height = depth_size or (width, height)
    depth_K = frames[0].K if depth_K is None else depth_K
    streams = (  # sensor index, name, topic stream, encoding, K, size, images
        (0, "Stereo Module", "Depth_0", "mono16", depth_K, (depth_width, depth_height),
         depth_frames or [f.depth for f in frames]),
        (1, "RGB Camera", "Color_0", "rgb8", frames[0].K, (width, height), [f.color for f in frames]))
    Path(path).unlink(missing_ok=True)
    with Writer(Path(path)) as bag:
        connections: dict[str, object] = {}

        def write(topic: str, msgtype: str, message, time_ns: int = STATIC_NS) -> None:
            if topic not in connections:
                extra = {"msgdef": STREAM_INFO, "md5sum": STREAM_INFO_MD5} if "StreamInfo" in msgtype else {}
                connections[topic] = bag.add_connection(topic, msgtype, typestore=store, **extra)
            bag.write(connections[topic], time_ns, store.serialize_ros1(message, msgtype))

        def key_value(key: str, value: str):
            return msgs["diagnostic_msgs/msg/KeyValue"](key=key, value=value)

        def stamp(seconds: float):
            whole = int(np.floor(seconds))
            return msgs["builtin_interfaces/msg/Time"](sec=whole, nanosec=int(round((seconds - whole) * 1e9)))

        write("/file_version", "std_msgs/msg/UInt32", msgs["std_msgs/msg/UInt32"](data=3))
        for key, value in (("Name", "Intel RealSense D435I"), ("Serial Number", "000000000000")):
            write("/device_0/info", "diagnostic_msgs/msg/KeyValue", key_value(key, value))
        for sensor, name, stream, encoding, K, (w, h), _ in streams:
            prefix = f"/device_0/sensor_{sensor}"
            write(f"{prefix}/info", "diagnostic_msgs/msg/KeyValue", key_value("Name", name))
            write(f"{prefix}/{stream}/info", "realsense_msgs/msg/StreamInfo",
                  msgs["realsense_msgs/msg/StreamInfo"](fps=fps, encoding=encoding, is_recommended=True))
            camera_info = msgs["sensor_msgs/msg/CameraInfo"](
                header=msgs["std_msgs/msg/Header"](seq=0, stamp=stamp(0.0), frame_id=""), height=h, width=w,
                distortion_model="Brown Conrady", D=np.zeros(5), K=np.asarray(K, dtype=np.float64).ravel(),
                R=np.eye(3).ravel(), P=np.zeros(12), binning_x=0, binning_y=0,
                roi=msgs["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                             do_rectify=False))
            write(f"{prefix}/{stream}/info/camera_info", "sensor_msgs/msg/CameraInfo", camera_info)
            identity = msgs["geometry_msgs/msg/Transform"](
                translation=msgs["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                rotation=msgs["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))
            write(f"{prefix}/{stream}/tf/0", "geometry_msgs/msg/Transform", identity)
        write("/device_0/sensor_0/option/Depth_Units/value", "std_msgs/msg/Float32",
              msgs["std_msgs/msg/Float32"](data=float(frames[0].depth_scale)))
        write("/device_0/sensor_0/option/Depth_Units/description", "std_msgs/msg/String",
              msgs["std_msgs/msg/String"](data="Number of meters represented by a single depth unit"))
        for index, frame in enumerate(frames):
            time_ns = STATIC_NS + 1 + int(round((frame.timestamp_s - frames[0].timestamp_s) * 1e9))
            for sensor, _, stream, encoding, _, (w, h), images in streams:
                pixels = np.ascontiguousarray(images[index])
                image = msgs["sensor_msgs/msg/Image"](
                    header=msgs["std_msgs/msg/Header"](seq=index, stamp=stamp(frame.timestamp_s), frame_id=""),
                    height=h, width=w, encoding=encoding, is_bigendian=0, step=pixels.strides[0],
                    data=pixels.view(np.uint8).ravel())
                topic = f"/device_0/sensor_{sensor}/{stream}/image"
                write(f"{topic}/data", "sensor_msgs/msg/Image", image, time_ns)
                write(f"{topic}/metadata", "diagnostic_msgs/msg/KeyValue",
                      key_value("timestamp_domain", "Global Time"), time_ns)
