#!/usr/bin/env bash
# Headless test of the Blender add-on (blender/fmgpu_fingers.py): installs Debian's blender
# when it is missing, builds the add-on zip, a library from datasets_mini and a body-only
# take, and runs blender/test_addon.py in `blender -b` twice: a body-only armature through
# the fmgpu CLI, and the take with its finger bones through the Python package when it is
# built (target/pyenv, which scripts/test.sh makes), else through the CLI.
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
# The references: what the CLI writes for the same inputs (the test reads them with its own
# parser).
"$fmgpu" --backend cpu synth "$work/body.bvh" --library "$work/gestures.fmlib" -o "$work/cli_body.bvh"
"$fmgpu" --backend cpu synth datasets_mini/freeform/debate_01.bvh --library "$work/gestures.fmlib" \
  -o "$work/cli_take.bvh"
run() {
  blender -b --factory-startup --python-exit-code 1 --python blender/test_addon.py -- \
    --zip "$work/fmgpu_fingers.zip" --library "$work/gestures.fmlib" --cli "$fmgpu" "$@"
}
# A body-only armature (fmgpu adds the finger bones) through the CLI: Blender's Python must
# not see the package for this run.
PYTHONNOUSERSITE=1 run --input "$work/body.bvh" --reference "$work/cli_body.bvh" --expect-via cli \
  ${FMGPU_BLENDER_RENDER:+--render "$FMGPU_BLENDER_RENDER"}
# An armature with finger bones (their motion replaced; their rolls turned, so their rests
# differ from the importer's) through the Python package when it is built, else through the
# CLI again.
site="$(ls -d target/pyenv/lib/python3*/site-packages 2>/dev/null | head -1 || true)"
if [ -n "$site" ] && [ -d "$site/fmgpu" ]; then
  PYTHONPATH="$PWD/$site" run --input datasets_mini/freeform/debate_01.bvh \
    --reference "$work/cli_take.bvh" --roll-fingers 40 --expect-via package
else
  echo "fmgpu: blender/test.sh: the Python package is not built (target/pyenv), so the add-on" \
    "is tested through the CLI only; scripts/test.sh builds it first" >&2
  PYTHONNOUSERSITE=1 run --input datasets_mini/freeform/debate_01.bvh \
    --reference "$work/cli_take.bvh" --roll-fingers 40 --expect-via cli
fi
echo "blender add-on tests passed"
