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
    # The camera and the base, picked independently (docs/recordings.md): camera sim | realsense |
    # file, base sim | none. A real camera on a base also needs the mount calibration, e.g.
    #   camera: realsense
    #   mount: deploy/robot/calibration/camera_mount.yaml
    #   realsense: {serial: "123456789012"}
    camera: sim
    base: sim
