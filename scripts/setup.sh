# Sourced by the scripts: checks for a Rust toolchain, and makes sure a Vulkan loader and
# Mesa's lavapipe are installed, so the compute shaders have an adapter even on a machine
# without a GPU.
if ! command -v cargo >/dev/null; then
  echo "fmgpu: no Rust toolchain (cargo) found; install Rust 1.89 or newer from https://rustup.rs" \
    "(curl --proto '=https' --tlsv1.2 -sSf https://sh.rustup.rs | sh), then run this again" >&2
  exit 1
fi
have_lavapipe() {
  ldconfig -p 2>/dev/null | grep -q 'libvulkan\.so\.1' &&
    ls /usr/share/vulkan/icd.d/lvp_icd*.json >/dev/null 2>&1
}
if [ "${FMGPU_SKIP_GPU_TESTS:-0}" != "1" ] && ! have_lavapipe; then
  echo "fmgpu: installing the Vulkan loader and Mesa's lavapipe (mesa-vulkan-drivers)..." >&2
  SUDO=""
  if [ "$(id -u)" != "0" ]; then
    if command -v sudo >/dev/null; then SUDO="sudo"; else
      echo "fmgpu: need root (or sudo) to apt-get install libvulkan1 mesa-vulkan-drivers;" \
        "install them, or set FMGPU_SKIP_GPU_TESTS=1 to skip the GPU tests" >&2
      exit 1
    fi
  fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libvulkan1 mesa-vulkan-drivers >/dev/null
fi
# The synthesis tests also read fmgpu's output with an independent BVH reader (bvhio) when
# Python has it; installing it is best effort (the tests say when they skip that check).
if command -v python3 >/dev/null && ! python3 -c "import bvhio" 2>/dev/null; then
  python3 -m pip install --quiet bvhio >/dev/null 2>&1 \
    || echo "fmgpu: could not pip install bvhio; the independent-reader check will be skipped" >&2
fi
