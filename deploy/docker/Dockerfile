# One image for every service of the stack (`recompose run SERVICE` picks the role), installed
# from the lock: requirements/all.txt, exact versions with hashes.
#
#   make image                       # here: a local Debian base and the local wheels, no registry
#   docker build -f deploy/docker/Dockerfile -t recompose:latest .    # anywhere with PyPI
#   docker build -f deploy/docker/Dockerfile --build-arg VARIANT=cuda -t recompose:cuda .
#
# Build arguments:
#   BASE_IMAGE        any Debian/Ubuntu image whose python3 is 3.11 (python:3.11-slim-bookworm, or a
#                     `debootstrap --variant=minbase bookworm` root imported with `docker import`)
#   VARIANT           cpu: the lock's torch (2.13.0+cpu); cuda: torch's CUDA build of TORCH_VERSION
#                     from PyPI (with its nvidia-* libraries), for the compose `gpu` profile
#   TORCH_VERSION     the torch of the cuda variant
#   TORCH_FIND_LINKS  where pip finds the CPU torch wheel: a URL, or /inputs/wheels for the wheels
#                     placed in deploy/docker/inputs/wheels (offline builds)
# deploy/docker/inputs/ may also hold ca-bundle.crt, the CA bundle pip trusts during the build.
# The build inputs stay in the build stage: the final image holds the base, the system libraries,
# the virtual environment and the deployment configs.
ARG BASE_IMAGE=python:3.11-slim-bookworm

FROM ${BASE_IMAGE} AS runtime
ENV DEBIAN_FRONTEND=noninteractive
RUN apt-get update \
 && apt-get install -y --no-install-recommends libusb-1.0-0 libgl1 libegl1 libgomp1 ca-certificates \
    $(command -v python3 >/dev/null || echo python3 python3-venv) \
 && rm -rf /var/lib/apt/lists/*

FROM runtime AS build
ARG VARIANT=cpu
ARG TORCH_VERSION=2.13.0
ARG TORCH_FIND_LINKS=https://download.pytorch.org/whl/cpu/torch/
WORKDIR /src
COPY deploy/docker/inputs /inputs
COPY requirements/all.txt requirements/all.txt
# cpu installs the lock as it is; cuda all of it but torch, then torch's CUDA build from the index
# (never the local CPU wheel: the build fails unless the installed torch is a CUDA build).
RUN set -e; \
    if [ -f /inputs/ca-bundle.crt ]; then export PIP_CERT=/inputs/ca-bundle.crt; fi; \
    python3 -m venv /opt/venv; \
    if [ "$VARIANT" = cuda ]; then \
      awk '/^torch==/ {skip = 1; next} skip && /^[[:space:]]/ {next} {skip = 0; print}' requirements/all.txt > lock.txt; \
    else cp requirements/all.txt lock.txt; fi; \
    /opt/venv/bin/pip install --no-cache-dir --require-hashes --find-links /inputs/wheels \
      --find-links "$TORCH_FIND_LINKS" -r lock.txt; \
    if [ "$VARIANT" = cuda ]; then \
      /opt/venv/bin/pip install --no-cache-dir "torch==$TORCH_VERSION" && \
      /opt/venv/bin/python -c "import torch, sys; sys.exit(torch.version.cuda is None)"; fi
COPY pyproject.toml README.md ./
COPY common ./common
COPY services ./services
COPY sim ./sim
RUN if [ -f /inputs/ca-bundle.crt ]; then export PIP_CERT=/inputs/ca-bundle.crt; fi; \
    /opt/venv/bin/pip install --no-cache-dir --no-deps --find-links /inputs/wheels .

FROM runtime
COPY --from=build /opt/venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH RECOMPOSE_CACHE=/cache
WORKDIR /app
COPY deploy/compose.yaml deploy/compose.yaml
COPY deploy/zenoh deploy/zenoh
COPY deploy/robot deploy/robot
COPY deploy/workstation deploy/workstation
VOLUME ["/cache", "/out"]
CMD ["recompose", "--help"]
