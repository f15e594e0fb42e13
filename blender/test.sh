#!/usr/bin/env bash
# Headless test of the Blender add-on (blender/fmgpu_fingers.py): installs Debian's blender
# when it is missing, builds the add-on zip, a library from datasets_mini and a body-only
# take, and runs blender/test_addon.py in `blender -b`, once through the fmgpu CLI and, when
# the Python package is built (target/pyenv, which scripts/test.sh makes), once through it.
# FMGPU_BLENDER_RENDER=PNG also renders the right hand with its new fingers to PNG.
set -euo pipefail
cd "$(dirname "$0")/.."
if ! command -v blender >/dev/null; then
  echo "fmgpu: installing blender (Debian's package) for the add-on test..." >&2
  SUDO=""
  if [ "$(id -u)" != "0" ]; then
    if command -v sudo >/dev/null; then SUDO="sudo"; else
      echo "fmgpu: need root (or sudo) to apt-get install blender" >&2
      exit 1
    fi
  fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq blender >/dev/null
fi
fmgpu="$PWD/target/release/fmgpu"
[ -x "$fmgpu" ] || cargo build --release
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
# The add-on installs into a throwaway user folder, not the user's own Blender settings.
export BLENDER_USER_CONFIG="$work/config" BLENDER_USER_SCRIPTS="$work/scripts"
bash blender/build_zip.sh "$work/fmgpu_fingers.zip"
"$fmgpu" --backend cpu index datasets_mini/gestures --labels datasets_mini/labels.csv \
  -o "$work/gestures.fmlib"
"$fmgpu" strip-fingers datasets_mini/freeform/debate_01.bvh -o "$work/body.bvh"
# The reference: what the CLI writes for the same input (the test reads it with its own parser).
"$fmgpu" --backend cpu synth "$work/body.bvh" --library "$work/gestures.fmlib" -o "$work/cli.bvh"
run() {
  blender -b --factory-startup --python-exit-code 1 --python blender/test_addon.py -- \
    --zip "$work/fmgpu_fingers.zip" --library "$work/gestures.fmlib" --cli "$fmgpu" \
    --input "$work/body.bvh" --reference "$work/cli.bvh" "$@"
}
# Through the CLI: Blender's Python must not see the package for this run.
PYTHONNOUSERSITE=1 run --expect-via cli ${FMGPU_BLENDER_RENDER:+--render "$FMGPU_BLENDER_RENDER"}
site="$(ls -d target/pyenv/lib/python3*/site-packages 2>/dev/null | head -1 || true)"
if [ -n "$site" ] && [ -d "$site/fmgpu" ]; then
  PYTHONPATH="$PWD/$site" run --expect-via package
else
  echo "fmgpu: blender/test.sh: the Python package is not built (target/pyenv), so the add-on" \
    "was tested through the CLI only; scripts/test.sh builds it first" >&2
fi
echo "blender add-on tests passed"
