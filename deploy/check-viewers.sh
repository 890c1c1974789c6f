#!/usr/bin/env bash
# The live viewer, proven in a browser (not part of CI: it needs Chromium and minutes of software
# rendering): a demo scan recorded by `recompose demo --viewer`, rerun's web viewer rendered in
# headless Chromium (WebGL through SwiftShader), a screenshot for the docs, and a check that every
# placed model's category colour shows where its pose projects (deploy/viewer_check.py).
#
#   deploy/check-viewers.sh                  # a fresh demo (seed 1000003, 6 views), docs/viewer.png
#   deploy/check-viewers.sh out/demo         # reuse a demo's outputs that hold a scan.rrd
#   SEED=1000004 MAX_VIEWS=10 PNG=/tmp/viewer.png deploy/check-viewers.sh
#
# Chromium is Debian's `chromium` package (apt-get install chromium). Everything stays on loopback.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-.venv/bin/python}
command -v chromium > /dev/null || { echo "check-viewers: needs chromium (apt-get install chromium)" >&2; exit 2; }
OUT=${1:-$(mktemp -d /tmp/recompose-viewers.XXXXXX)}
if [ ! -f "$OUT/scan.rrd" ]; then
  echo "demo into $OUT ..."
  "$PYTHON" -m services.app.cli demo --seed "${SEED:-1000003}" --max-views "${MAX_VIEWS:-6}" --out "$OUT" \
    --viewer --viewer-show file > "$OUT/demo.json" 2> "$OUT/demo.log"
fi
"$PYTHON" deploy/viewer_check.py "$OUT" --png "${PNG:-docs/viewer.png}"
