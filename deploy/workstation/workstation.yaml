# Workstation half: segmentation, perception, retrieval (scale them out), planner, recorder. Every process
# joins the robot's router with its own certificate: run each with
# RECOMPOSE_ZENOH_CONFIG=/etc/recompose/tls/<service>.json5 (written by `recompose certs issue`;
# see docs/deployment.md).
robot: robot0
scan: scan0
transport:
  mode: client
  connect: []   # the router's endpoint comes from the process's zenoh config
