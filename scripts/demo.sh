#!/usr/bin/env bash
# The main job on the bundled dataset: build fmgpu, index the gesture clips into a motion
# library, estimate every segment of a free-form take against it, and cross-validate the
# method and its baselines. Installs what a fresh Debian/Ubuntu machine lacks.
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
take=$(ls datasets_mini/freeform/*.bvh | head -n 1)
"$fmgpu" estimate "$take" --library "$out/gestures.fmlib" --hand right
echo
"$fmgpu" eval datasets_mini/gestures --labels datasets_mini/labels.csv
