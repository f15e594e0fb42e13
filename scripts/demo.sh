#!/usr/bin/env bash
# The main job on the bundled dataset: build fmgpu, index the gesture clips into a motion
# library, take a free-form take with its fingers stripped (a body-only capture), give both
# hands finger motion, write the BVH and a report, and score the result against the take's
# real fingers; then cross-validate the method and its baselines. Installs what a fresh
# Debian/Ubuntu machine lacks.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/setup.sh

cargo build --release --quiet
fmgpu=target/release/fmgpu
out=${FMGPU_DEMO_OUT:-out}
mkdir -p "$out"

"$fmgpu" info
echo
"$fmgpu" index datasets_mini/gestures --labels datasets_mini/labels.csv -o "$out/gestures.fmlib"
echo
take=datasets_mini/freeform/conversation_01.bvh
"$fmgpu" strip-fingers "$take" -o "$out/conversation_01_body.bvh"
"$fmgpu" synth "$out/conversation_01_body.bvh" --library "$out/gestures.fmlib" \
  -o "$out/conversation_01_fingers.bvh" --report "$out/conversation_01_report.json" --truth "$take"
echo
"$fmgpu" eval datasets_mini/gestures --labels datasets_mini/labels.csv
echo
echo "fmgpu demo: the body-only take      $out/conversation_01_body.bvh"
echo "            with synthesised fingers $out/conversation_01_fingers.bvh"
echo "            report (segments, transitions, finger error) $out/conversation_01_report.json"
