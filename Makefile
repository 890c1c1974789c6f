# recompose — the commands of the README. Every target that runs code depends on `setup`,
# which prepares a fresh machine: system libraries, a virtual environment, and the exact
# versions of requirements/dev.txt (the lock, with hashes; torch is the CPU build), then the
# package itself with every extra (`[all,dev]`). `make lock` refreshes the lock.

VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
OUT    ?= out/demo
SEED   ?= 0

.PHONY: setup lock demo test test-all bench lint docs check-viewers image base-image clean

setup: $(STAMP)

$(STAMP): pyproject.toml requirements/dev.txt deploy/system-packages.sh
	./deploy/system-packages.sh
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -qq --require-hashes -r requirements/dev.txt
	$(PY) -m pip install -qq --no-deps -e '.[all,dev]'
	touch $(STAMP)

# The lock: every extra plus dev, exact versions with hashes (requirements/dev.txt), and its subsets
# for the image (all.txt: [all]) and the two machine roles (robot.txt, workstation.txt), the same
# versions. Versions already locked stay unless UPGRADE=1; requirements/pins.in holds those kept
# back on purpose (torch's CPU build, the mesh libraries the catalog was built with).
# Where the lock finds wheels besides PyPI (here: the local CPU torch wheel and local indexes);
# elsewhere, e.g. LOCK_SOURCES="--find-links https://download.pytorch.org/whl/cpu/torch/".
LOCK_SOURCES ?= --find-links /opt/wheels --extra-index-url file:///opt/pypi-more/simple \
                --extra-index-url file:///opt/pypi/simple
LOCK := $(VENV)/bin/uv pip compile --quiet --generate-hashes --python $(PY) --index-strategy unsafe-best-match \
        --no-emit-find-links --no-emit-index-url $(if $(UPGRADE),--upgrade) $(LOCK_SOURCES)

lock: setup
	$(LOCK) pyproject.toml --extra all --extra dev -c requirements/pins.in -o requirements/dev.txt
	for role in all robot workstation; do \
	  $(LOCK) pyproject.toml --extra $$role -c requirements/dev.txt -o requirements/$$role.txt || exit 1; done
	@! grep -q '^nvidia-' requirements/*.txt || { echo "the lock pulls a CUDA package (nvidia-*)"; exit 1; }
	@for f in requirements/*.txt; do echo "$$f: $$(grep -c '^[a-z]' $$f) packages"; done

demo: setup
	$(VENV)/bin/recompose demo --seed $(SEED) --out $(OUT)

# Fast tests plus the representative slow ones marked `ci`.
test: setup
	$(PY) -m pytest -q -m "not slow or ci"

test-all: setup
	$(PY) -m pytest -q

bench: setup
	@for b in transport soak sim fusion segmentation perception retrieval planner robot localisation; do $(VENV)/bin/recompose bench $$b --json; done

# ruff's linter only: the code keeps its own line breaks (ruff format would rewrap it).
lint: setup
	$(VENV)/bin/ruff check .

# The generated references: messages (docs/messages.md) and configuration keys (the generated part
# of docs/configuration.md); tests fail when either drifts from the code.
docs: setup
	$(PY) -m common.message_docs > docs/messages.md
	$(PY) -m services.app.config_docs

# The viewers proven in headless Chromium (not CI: minutes of software rendering): rerun's web viewer
# and scene.glb in three.js on a fresh demo, screenshots docs/viewer.png and docs/glb.png
# (deploy/check-viewers.sh). Chromium comes from apt when missing (not in system-packages.sh: CI
# does not need it); three.js, pinned, from the npm registry into deploy/glb_viewer/vendor/ (ignored).
check-viewers: setup
	@command -v chromium > /dev/null || { sudo=$$([ "$$(id -u)" -eq 0 ] || echo sudo); \
	  $$sudo apt-get update && $$sudo apt-get install -y chromium; }
	./deploy/check-viewers.sh

# The docker image, built from the lock without a registry: BASE is any Debian bookworm image (see
# base-image), the wheels PyPI does not serve as wheels come from this machine's pip, and pip in
# the build trusts this machine's CA bundle. VARIANT=cuda builds the GPU experts' image.
BASE    ?= recompose-base:bookworm
VARIANT ?= cpu
TORCH_CUDA ?= 2.13.0
IMAGE_INPUTS := deploy/docker/inputs

image: setup
	mkdir -p $(IMAGE_INPUTS)/wheels
	$(PY) -m pip download -qq --no-deps --only-binary=:all: -d $(IMAGE_INPUTS)/wheels \
	  $$(grep -E '^(torch|pybullet)==' requirements/all.txt | sed 's/ .*//')
	cp -p "$$($(PY) -m pip config get global.cert 2>/dev/null || echo /etc/ssl/certs/ca-certificates.crt)" $(IMAGE_INPUTS)/ca-bundle.crt
	docker build -f deploy/docker/Dockerfile --build-arg BASE_IMAGE=$(BASE) --build-arg VARIANT=$(VARIANT) \
	  --build-arg TORCH_VERSION=$(TORCH_CUDA) --build-arg TORCH_FIND_LINKS=/inputs/wheels \
	  -t recompose:$(if $(filter cuda,$(VARIANT)),cuda,latest) .

# A minimal Debian bookworm base image, made locally (no image registry needed).
base-image:
	rm -rf build/rootfs && mkdir -p build
	debootstrap --variant=minbase bookworm build/rootfs
	tar -C build/rootfs -c . | docker import - $(BASE)
	rm -rf build/rootfs

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache
