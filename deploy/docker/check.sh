#!/usr/bin/env bash
# The compose stack, proven: build the image, run `docker-compose up` for one full scan with two
# perception and two retrieval workers, check the outputs and score the recomposition, tear down.
#
#   deploy/docker/check.sh               # builds with `make image` (BASE, VARIANT as there)
#   SKIP_BUILD=1 deploy/docker/check.sh  # reuse recompose:latest
#   RECOMPOSE_SEED=3 deploy/docker/check.sh
#   SECURE=1 deploy/docker/check.sh     # the same over mutual TLS + ACL (deploy/docker/secure.yml)
#
# Everything stays on this machine: the stack's own bridge network, the router published on
# 127.0.0.1. Outputs and the report land in $CHECK_OUT (default: a fresh temporary folder).
set -euo pipefail
cd "$(dirname "$0")/../.."
COMPOSE=${COMPOSE:-docker-compose}
[ -z "${SECURE:-}" ] || COMPOSE="$COMPOSE -f docker-compose.yml -f deploy/docker/secure.yml"
TIMEOUT_S=${TIMEOUT_S:-1200}
export RECOMPOSE_OUT=${CHECK_OUT:-$(mktemp -d /tmp/recompose-compose.XXXXXX)}
export COMPOSE_PROJECT_NAME=recompose-check
mkdir -p "$RECOMPOSE_OUT"

build_start=$(date +%s)
[ -n "${SKIP_BUILD:-}" ] || make image
build_s=$(( $(date +%s) - build_start ))

teardown() {
  $COMPOSE logs --no-color > "$RECOMPOSE_OUT/compose.log" 2>&1 || true
  $COMPOSE down -v --remove-orphans > /dev/null 2>&1 || true
}
trap teardown EXIT

scan_start=$(date +%s)
$COMPOSE up -d --scale perception=2 --scale retrieval=2
echo "scanning; outputs in $RECOMPOSE_OUT"
while [ ! -s "$RECOMPOSE_OUT/recomposition.json" ]; do
  elapsed=$(( $(date +%s) - scan_start ))
  if [ "$elapsed" -gt "$TIMEOUT_S" ]; then
    echo "FAIL: no recomposition.json after ${TIMEOUT_S} s" >&2
    $COMPOSE ps >&2
    exit 1
  fi
  if $COMPOSE ps | grep -q "Exit [1-9]"; then
    echo "FAIL: a container exited with an error" >&2
    $COMPOSE ps >&2
    exit 1
  fi
  sleep 5
done
scan_s=$(( $(date +%s) - scan_start ))

for output in scene.glb topdown.png recording.mcap recompositions.jsonl scene_spec.json; do
  [ -s "$RECOMPOSE_OUT/$output" ] || { echo "FAIL: $output missing" >&2; exit 1; }
done
workers=$($COMPOSE ps -q perception retrieval | wc -l)
[ "$workers" -eq 4 ] || { echo "FAIL: expected 4 expert containers, found $workers" >&2; exit 1; }
$COMPOSE run --rm --no-deps -T prepare recompose score /out/recomposition.json /out/scene_spec.json --json \
  > "$RECOMPOSE_OUT/report.json"
python3 - "$RECOMPOSE_OUT/report.json" "$build_s" "$scan_s" "${SECURE:-}" <<'PY'
import json, sys
report, build_s, scan_s = json.load(open(sys.argv[1])), int(sys.argv[2]), int(sys.argv[3])
figures = {k: report[k] for k in ("CA", "PA", "PE", "GE", "n_gt", "n_pred")}
print(f"image build {build_s} s, scan {scan_s} s under compose{' over mTLS + ACL' if sys.argv[4] else ''}: {figures}")
# A sanity bound, not a benchmark: the default learned masks average CA 0.58 on the test split
# (README, Results), single rooms far less (room 0: 0.31 at 01d3f16), and the stack scores what
# `recompose demo` scores in one process; a stack that loses messages writes nothing or no scene.
if not report["n_pred"] or report["CA"] is None or report["CA"] < 0.2:
    sys.exit("FAIL: the recomposition does not resemble the room")
print("PASS")
PY
