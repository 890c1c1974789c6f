"""A ROS 2 robot through Zenoh: its base (cmd_vel, odom) and its RealSense (images, tf) (docs/ros2.md).

The robot runs zenoh-bridge-ros2dds, which routes each ROS 2 topic ``/ns/name`` to the Zenoh key
``ns/name`` with the message's CDR bytes as payload; :mod:`.messages` encodes and decodes those,
:mod:`.pursuit` follows a path, :mod:`.base` and :mod:`.camera` are the capture rig's ``Base`` and
``Camera`` over a Zenoh session.
"""
