# Robot half: capture and fusion, next to the robot's router. Every process joins with its own
# certificate over TLS, loopback included: run each with
# RECOMPOSE_ZENOH_CONFIG=/etc/recompose/tls/<service>.json5 (written by `recompose certs issue`;
# see docs/deployment.md).
robot: robot0
scan: scan0
transport:
  mode: client
  connect: []   # the router's endpoint comes from the process's zenoh config
