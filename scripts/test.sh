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

# The Python package (python/, README "Python"): clippy and rustfmt on its crate, then a
# fresh virtual environment, `pip install ./python` (maturin, the package's build backend,
# comes from PyPI; the shared target/ reuses fmgpu's build), and its pytest tests, which
# compare its figures with the CLI's (target/release/fmgpu, which `cargo test` built above).
cargo fmt --manifest-path python/Cargo.toml -- --check
CARGO_TARGET_DIR="$PWD/target" cargo clippy --release --manifest-path python/Cargo.toml --all-targets -- -D warnings
if ! command -v python3 >/dev/null || ! python3 -c "import ensurepip, venv" 2>/dev/null; then
  echo "fmgpu: installing python3 and python3-venv for the Python package's tests..." >&2
  SUDO=""
  if [ "$(id -u)" != "0" ]; then SUDO="sudo"; fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq python3 python3-venv >/dev/null
fi
rm -rf target/pyenv
python3 -m venv target/pyenv
target/pyenv/bin/python -m pip install --quiet --upgrade "pip>=23"
# Ray for fmgpu.ray's tests (python/tests/test_ray.py; the package itself does not need it).
target/pyenv/bin/python -m pip install --quiet "pytest==9.2.0" "ray==2.60.0"
CARGO_TARGET_DIR="$PWD/target" target/pyenv/bin/python -m pip install --quiet ./python
target/pyenv/bin/python -m pytest -q python/tests
bash blender/test.sh
