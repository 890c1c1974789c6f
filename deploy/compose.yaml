# Deployment config of the docker-compose stack. docker-compose.yml's environment sets the
# transport, the robot id and the scan id (RECOMPOSE_SCAN_FILE, written by the prepare step).
robot: robot0
transport:
  mode: client
  connect: [tcp/router:7447]
services:
  capture:
    sim: {scene: /out/scene_spec.json}
  recorder:
    out_dir: /out
