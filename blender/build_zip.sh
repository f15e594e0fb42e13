#!/usr/bin/env bash
# Makes the installable add-on zip (Blender: Edit > Preferences > Add-ons > Install...).
# Usage: bash blender/build_zip.sh [OUT.zip]   (default: fmgpu_fingers.zip here)
set -euo pipefail
out="${1:-fmgpu_fingers.zip}"
src="$(cd "$(dirname "$0")" && pwd)/fmgpu_fingers.py"
python3 - "$src" "$out" <<'PY'
import sys, zipfile
src, out = sys.argv[1], sys.argv[2]
with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
    z.write(src, "fmgpu_fingers.py")
PY
echo "wrote $out"
