#!/usr/bin/env bash
# Set up .venv and run the main job on the built-in example: the synthetic paper rig
# records one demonstration of each task, with ground truth and a contact sheet.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
OUT=${OUT:-out/demo}
.venv/bin/tapvla synth --out "$OUT/recordings" --episodes 4 --seed 0 --sheet "$OUT/synth_sheet.png"
echo "demo output in $OUT"
