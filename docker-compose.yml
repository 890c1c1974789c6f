# The simulated stack, one container per service, joined through a Zenoh router.
#   docker compose up                      # a full scan of a generated room; outputs in ./out
#   docker compose up --scale segmentation=2 --scale perception=2 --scale retrieval=4
#   RECOMPOSE_SEED=3 RECOMPOSE_METHOD=frontier docker compose up     # another room, another method
#   docker compose --profile gpu up --scale segmentation=0 --scale perception=0 --scale retrieval=0   # experts on a GPU
# Each `up` starts with `prepare`: it builds the CAD catalog into the cache volume when missing,
# generates the room into ./out/scene_spec.json and writes a fresh scan id that every service
# reads (RECOMPOSE_SCAN_FILE), so a second `up` scans anew instead of resuming the last scan.
# The router is published on 127.0.0.1 only (RECOMPOSE_BIND widens it).
# The image builds from the lock (deploy/docker/Dockerfile); BASE_IMAGE and TORCH_FIND_LINKS pick
# the base and the torch wheel's source (`make image` builds it offline from local inputs).
# deploy/docker/check.sh runs the whole thing as a test.

x-build: &build
  context: .
  dockerfile: deploy/docker/Dockerfile
  args:
    BASE_IMAGE: ${BASE_IMAGE:-python:3.11-slim-bookworm}
    TORCH_FIND_LINKS: ${TORCH_FIND_LINKS:-https://download.pytorch.org/whl/cpu/torch/}

x-environment: &environment
  RECOMPOSE_ZENOH_CONFIG: /app/deploy/zenoh/client.json5
  RECOMPOSE_CONNECT: tcp/router:7447
  RECOMPOSE_ROBOT: robot0
  RECOMPOSE_SCAN_FILE: /cache/scan-id
  RECOMPOSE__HEARTBEAT_FILE: /tmp/recompose-heartbeat
  OMP_NUM_THREADS: "1"

x-service: &service
  image: recompose:latest
  build: *build
  depends_on:
    router: { condition: service_healthy }
    prepare: { condition: service_completed_successfully }
  restart: on-failure
  environment: *environment
  # Healthy while the service's loop keeps touching its heartbeat file (recompose healthcheck).
  healthcheck:
    test: ["CMD", "recompose", "healthcheck"]
    interval: 10s
    timeout: 5s
    start_period: 60s
    retries: 3
  volumes:
    - cache:/cache
    - ${RECOMPOSE_OUT:-./out}:/out

x-gpu-expert: &gpu-expert
  <<: *service
  image: recompose:cuda
  build:
    <<: *build
    args:
      BASE_IMAGE: ${BASE_IMAGE:-python:3.11-slim-bookworm}
      TORCH_FIND_LINKS: ${TORCH_FIND_LINKS:-https://download.pytorch.org/whl/cpu/torch/}
      VARIANT: cuda
  profiles: [gpu]
  deploy:
    resources:
      reservations:
        devices:
          - driver: nvidia
            count: 1
            capabilities: [gpu]

services:
  router:
    image: recompose:latest
    build: *build
    command: ["recompose", "router", "--listen", "tcp/0.0.0.0:7447"]
    ports: ["${RECOMPOSE_BIND:-127.0.0.1}:7447:7447"]
    restart: unless-stopped
    healthcheck:
      test: ["CMD", "python3", "-c", "import socket; socket.create_connection(('127.0.0.1', 7447), 2)"]
      interval: 2s
      timeout: 3s
      retries: 30

  # One-shot: the catalog (when missing), the room, a fresh scan id.
  prepare:
    image: recompose:latest
    build: *build
    command: ["recompose", "prepare", "--seed", "${RECOMPOSE_SEED:-0}", "--scene-out",
              "/out/scene_spec.json", "--scan-file", "/cache/scan-id",
              "--scan-prefix", "${RECOMPOSE_METHOD:-ours}-${RECOMPOSE_SEED:-0}"]
    environment: *environment
    volumes:
      - cache:/cache
      - ${RECOMPOSE_OUT:-./out}:/out

  capture:
    <<: *service
    command: ["recompose", "run", "capture", "--config", "/app/deploy/compose.yaml"]

  fusion:
    <<: *service
    command: ["recompose", "run", "fusion", "--config", "/app/deploy/compose.yaml"]

  segmentation:
    <<: *service
    command: ["recompose", "run", "segmentation", "--config", "/app/deploy/compose.yaml"]

  perception:
    <<: *service
    command: ["recompose", "run", "perception", "--config", "/app/deploy/compose.yaml"]

  retrieval:
    <<: *service
    command: ["recompose", "run", "retrieval", "--config", "/app/deploy/compose.yaml"]

  planner:
    <<: *service
    command: ["recompose", "run", "planner", "--config", "/app/deploy/compose.yaml"]
    environment:
      <<: *environment
      RECOMPOSE__SERVICES__PLANNER__METHOD: ${RECOMPOSE_METHOD:-ours}

  recorder:
    <<: *service
    command: ["recompose", "run", "recorder", "--config", "/app/deploy/compose.yaml"]

  # The `gpu` profile: expert workers on the CUDA image, each reserving one NVIDIA GPU; they join
  # the same worker pools as the CPU experts (scale those to 0 to keep every request on the GPU).
  segmentation-gpu:
    <<: *gpu-expert
    command: ["recompose", "run", "segmentation", "--config", "/app/deploy/compose.yaml"]

  perception-gpu:
    <<: *gpu-expert
    command: ["recompose", "run", "perception", "--config", "/app/deploy/compose.yaml"]

  retrieval-gpu:
    <<: *gpu-expert
    command: ["recompose", "run", "retrieval", "--config", "/app/deploy/compose.yaml"]

volumes:
  cache:
