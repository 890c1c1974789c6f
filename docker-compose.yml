# The simulated stack, one container per service, joined through a Zenoh router.
#   docker compose up                      # a full scan of a generated room; outputs in ./out
#   docker compose up --scale perception=2 --scale retrieval=4
#   docker compose --profile gpu up --scale perception=0 --scale retrieval=0   # experts on a GPU
# The image builds from the lock (deploy/docker/Dockerfile); BASE_IMAGE and TORCH_FIND_LINKS pick
# the base and the torch wheel's source (`make image` builds it offline from local inputs).
# Experts are stateless RPC workers: each replica declares its own worker id (<host>-<pid>),
# and callers spread requests over the live ones, so more replicas means more throughput.

x-build: &build
  context: .
  dockerfile: deploy/docker/Dockerfile
  args:
    BASE_IMAGE: ${BASE_IMAGE:-python:3.11-slim-bookworm}
    TORCH_FIND_LINKS: ${TORCH_FIND_LINKS:-https://download.pytorch.org/whl/cpu/torch/}

x-service: &service
  image: recompose:latest
  build: *build
  depends_on: [router]
  restart: on-failure
  environment:
    RECOMPOSE_ZENOH_CONFIG: /app/deploy/zenoh/client.json5
    RECOMPOSE_CONNECT: tcp/router:7447
    RECOMPOSE_ROBOT: robot0
    RECOMPOSE_SCAN: ${RECOMPOSE_SCAN:-scan0}
    OMP_NUM_THREADS: "1"
  volumes:
    - cache:/cache
    - ./out:/out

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
    ports: ["7447:7447"]

  capture:
    <<: *service
    command: ["recompose", "run", "capture", "--config", "/app/deploy/compose.yaml"]

  fusion:
    <<: *service
    command: ["recompose", "run", "fusion", "--config", "/app/deploy/compose.yaml"]

  perception:
    <<: *service
    command: ["recompose", "run", "perception", "--config", "/app/deploy/compose.yaml"]

  retrieval:
    <<: *service
    command: ["recompose", "run", "retrieval", "--config", "/app/deploy/compose.yaml"]

  planner:
    <<: *service
    command: ["recompose", "run", "planner", "--config", "/app/deploy/compose.yaml"]

  recorder:
    <<: *service
    command: ["recompose", "run", "recorder", "--config", "/app/deploy/compose.yaml"]

  # The `gpu` profile: expert workers on the CUDA image, each reserving one NVIDIA GPU; they join
  # the same worker pools as the CPU experts (scale those to 0 to keep every request on the GPU).
  perception-gpu:
    <<: *gpu-expert
    command: ["recompose", "run", "perception", "--config", "/app/deploy/compose.yaml"]

  retrieval-gpu:
    <<: *gpu-expert
    command: ["recompose", "run", "retrieval", "--config", "/app/deploy/compose.yaml"]

volumes:
  cache:
