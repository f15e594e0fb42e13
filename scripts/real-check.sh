#!/usr/bin/env bash
# The real-capture check: evaluates fmgpu on the two real development takes named in the
# real-captures issue, read from DIR at run time (their licences forbid redistribution, so
# they are never in the repository). Says so and exits 0 when they are not there.
#
#   bash scripts/real-check.sh [DIR]        (DIR defaults to $FMGPU_REAL_DIR, else /work/real)
#
# Where to get them (see the issue): the ZEGGS speech take 067_Speech_2_x_1_0.bvh
# (github:YoungSeng/UnifiedGesture, retargeting/datasets/Mixamo_new_2/ZEGGS/) and the BEAT
# take 2_scott_0_1_1.bvh (github:JeremyCJM/DiffSHEG, inside assets/data.tar.gz at
# data/BEAT/beat_cache/beat_4english_15_141/test/bvh_rot_vis/).
#
# Each take is one long labelled-as-itself performance, so it is held out block by block
# (--cv block: 8 s blocks, a 1 s guard on both sides) against the rest of the same take.
# Extra arguments go to every `fmgpu eval` (e.g. --json, --hand right, --method options).
set -euo pipefail
cd "$(dirname "$0")/.."
dir=${1:-${FMGPU_REAL_DIR:-/work/real}}
shift || true
zeggs="$dir/067_Speech_2_x_1_0.bvh"
beat="$dir/2_scott_0_1_1.bvh"
if [ ! -f "$zeggs" ] && [ ! -f "$beat" ]; then
  echo "real-check: neither $zeggs nor $beat is present; nothing to check (see the header of $0)"
  exit 0
fi
cargo build --release --quiet
fmgpu=target/release/fmgpu
if [ -f "$zeggs" ]; then
  echo "== ZEGGS 067_Speech_2_x_1_0 (30 fps, 69 s), leave-one-block-out"
  "$fmgpu" eval "$zeggs" --label-regex '(.*)' --cv block --block-s 8 --guard-s 1 "$@"
else
  echo "real-check: $zeggs is missing; skipped"
fi
if [ -f "$beat" ]; then
  # Its header says 7,669 frames at 120 fps; the file holds 957 frames at 15 fps.
  echo "== BEAT 2_scott_0_1_1 (957 frames, really 15 fps), leave-one-block-out"
  "$fmgpu" --accept-frame-count --fps 15 eval "$beat" --label-regex '(.*)' --cv block \
    --block-s 8 --guard-s 1 "$@"
else
  echo "real-check: $beat is missing; skipped"
fi
