#!/usr/bin/env bash
# Runs every check and test of fmgpu, installing what a fresh Debian/Ubuntu machine lacks.
# GPU tests run on whatever Vulkan adapter is present (Mesa's lavapipe on a CPU-only machine)
# and fail when none is found, unless FMGPU_SKIP_GPU_TESTS=1 says to skip them.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/setup.sh
# Without a desktop session Mesa's device-select layer only prints Wayland errors (the CLI
# turns it off the same way; see quiet_headless_vulkan in src/cli/mod.rs).
if [ ! -d "${XDG_RUNTIME_DIR:-/nonexistent}" ]; then
  export NODEVICE_SELECT="${NODEVICE_SELECT:-1}"
fi

cargo fmt --all -- --check
cargo clippy --release --all-targets -- -D warnings
RUSTDOCFLAGS="-D warnings" cargo doc --no-deps
cargo test --release --all-targets "$@"
cargo test --release --doc
