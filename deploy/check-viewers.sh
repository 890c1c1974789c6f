#!/usr/bin/env bash
# The viewers, proven in a browser (not part of CI: it needs Chromium, npm and minutes of software
# rendering), on a demo scan recorded by `recompose demo --viewer`:
# - the live viewer: rerun's web viewer rendered in headless Chromium (WebGL through SwiftShader), a
#   screenshot for the docs, and a check that every placed model's category colour shows where its
#   pose projects (deploy/viewer_check.py);
# - scene.glb in a real glTF viewer: three.js's GLTFLoader in the same headless Chromium, a
#   screenshot for the docs, and a check that the file stands up: a level floor, upright walls,
#   every object on the floor in its category's material and colour where its pose projects
#   (deploy/glb_check.py); then the same file turned back to z-up, which must fail that check.
#
#   deploy/check-viewers.sh                  # a fresh demo (seed 1000003, 6 views), docs/viewer.png, docs/glb.png
#   deploy/check-viewers.sh out/demo         # reuse a demo's outputs that hold a scan.rrd
#   SEED=1000004 MAX_VIEWS=10 PNG=/tmp/viewer.png GLB_PNG=/tmp/glb.png deploy/check-viewers.sh
#
# Chromium is Debian's `chromium` package (apt-get install chromium; `make check-viewers` installs
# it when missing); three.js comes from the npm registry, pinned, into deploy/glb_viewer/vendor/
# (git-ignored). Everything stays on loopback.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-.venv/bin/python}
command -v chromium > /dev/null || { echo "check-viewers: needs chromium (apt-get install chromium)" >&2; exit 2; }
command -v npm > /dev/null || { echo "check-viewers: needs npm, for three.js (apt-get install npm)" >&2; exit 2; }
OUT=${1:-$(mktemp -d /tmp/recompose-viewers.XXXXXX)}
if [ ! -f "$OUT/scan.rrd" ]; then
  echo "demo into $OUT ..."
  "$PYTHON" -m services.app.cli demo --seed "${SEED:-1000003}" --max-views "${MAX_VIEWS:-6}" --out "$OUT" \
    --viewer --viewer-show file > "$OUT/demo.json" 2> "$OUT/demo.log"
fi
"$PYTHON" deploy/viewer_check.py "$OUT" --png "${PNG:-docs/viewer.png}"
"$PYTHON" deploy/glb_check.py "$OUT/scene.glb" --png "${GLB_PNG:-docs/glb.png}"
if "$PYTHON" deploy/glb_check.py "$OUT/scene.glb" --z-up > "$OUT/glb-z-up.log" 2>&1; then
  echo "check-viewers: glb_check.py passed a z-up copy of scene.glb: it cannot tell a room lying on its side" >&2
  exit 1
fi
echo "and a z-up copy of it fails, as it must: $(tail -n +2 "$OUT/glb-z-up.log" | grep -m1 'does not stand up') (see $OUT/glb-z-up.log)"
