# Robot half: capture and fusion, next to the robot's router. Every process joins with its own
# certificate over TLS, loopback included: run each with
# RECOMPOSE_ZENOH_CONFIG=/etc/recompose/tls/<service>.json5 (written by `recompose certs issue`;
# see docs/deployment.md).
robot: robot0
scan: scan0
transport:
  mode: client
  connect: []   # the router's endpoint comes from the process's zenoh config
services:
  capture:
    # The camera and the base, picked independently (docs/recordings.md, docs/ros2.md): camera
    # sim | realsense | file | ros2, base sim | none | ros2 | nav2. A real camera on a base also
    # needs the mount calibration (or tf), e.g.
    #   camera: ros2
    #   base: ros2
    #   mount: deploy/robot/calibration/camera_mount.yaml
    #   ros2_base:
    #     namespace: /bot1
    #     geofence: [[-1, -1], [6, -1], [6, 5], [-1, 5]]   # odometry frame, metres
    #     pursuit: {max_linear_mps: 0.3, max_angular_rps: 0.8}   # the speed limit
    # A ros2 or nav2 base holds still until `recompose scan start`, and stops when the planner's
    # heartbeat is silent for 0.3 s (docs/operator.md):
    #   safety: {e_stop_key: bot1/e_stop}
    camera: sim
    base: sim
