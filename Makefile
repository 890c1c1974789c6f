# recompose — the commands of the README. Every target that runs code depends on `setup`,
# which prepares a fresh machine: system libraries, a virtual environment, and the exact
# versions of requirements/all.txt (the lock, with hashes; torch is the CPU build), then the
# package itself with every extra (`[all,dev]`). `make lock` refreshes the lock.

VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
OUT    ?= out/demo
SEED   ?= 0

.PHONY: setup lock demo test test-all bench lint clean

setup: $(STAMP)

$(STAMP): pyproject.toml requirements/all.txt deploy/system-packages.sh
	./deploy/system-packages.sh
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -qq --require-hashes -r requirements/all.txt
	$(PY) -m pip install -qq --no-deps -e '.[all,dev]'
	touch $(STAMP)

# The lock: every extra's exact versions with hashes (requirements/all.txt) and the two machine
# roles' subsets (robot.txt, workstation.txt, the same versions). Versions already locked stay
# unless UPGRADE=1; requirements/pins.in holds those kept back on purpose (torch's CPU build).
LOCK_SOURCES := --find-links /opt/wheels --extra-index-url file:///opt/pypi-more/simple \
                --extra-index-url file:///opt/pypi/simple
LOCK := $(VENV)/bin/uv pip compile --quiet --generate-hashes --python $(PY) --index-strategy unsafe-best-match \
        --no-emit-find-links --no-emit-index-url $(if $(UPGRADE),--upgrade) $(LOCK_SOURCES)

lock: setup
	$(LOCK) pyproject.toml --extra all --extra dev -c requirements/pins.in -o requirements/all.txt
	$(LOCK) pyproject.toml --extra robot -c requirements/all.txt -o requirements/robot.txt
	$(LOCK) pyproject.toml --extra workstation -c requirements/all.txt -o requirements/workstation.txt
	@! grep -q '^nvidia-' requirements/*.txt || { echo "the lock pulls a CUDA package (nvidia-*)"; exit 1; }
	@echo "locked: $$(grep -c '^[a-z]' requirements/all.txt) packages (robot $$(grep -c '^[a-z]' requirements/robot.txt), workstation $$(grep -c '^[a-z]' requirements/workstation.txt))"

demo: setup
	$(VENV)/bin/recompose demo --seed $(SEED) --out $(OUT)

# Fast tests plus the representative slow ones marked `ci`.
test: setup
	$(PY) -m pytest -q -m "not slow or ci"

test-all: setup
	$(PY) -m pytest -q

bench: setup
	@for b in transport sim fusion perception retrieval planner; do $(VENV)/bin/recompose bench $$b --json; done

# ruff's linter only: the code keeps its own line breaks (ruff format would rewrap it).
lint: setup
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache
