#!/usr/bin/env bash
# Runs every check and test of fmgpu, installing what a fresh Debian/Ubuntu machine lacks.
# GPU tests run on whatever Vulkan adapter is present (Mesa's lavapipe on a CPU-only machine)
# and fail when none is found, unless FMGPU_SKIP_GPU_TESTS=1 says to skip them.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/setup.sh

cargo fmt --all -- --check
cargo clippy --release --all-targets -- -D warnings
cargo test --release --all-targets "$@"
cargo test --release --doc
