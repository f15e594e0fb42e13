#!/usr/bin/env python3
"""Second, independent reader for datasets_mini: loads every BVH listed in labels.json with
the `bvhio` package (pip install bvhio) and checks the joint names and count, the frame count
and frame time, and the world positions of the joints in each file's `check` list against
the values fmgpu's own forward kinematics recorded there.

Usage:  python3 datasets_mini/check_bvhio.py [DIR]      (DIR defaults to this script's folder)
Exit status 0 when every file passes. A dev check, not a dependency of the crate.
"""
import json
import math
import os
import sys

import bvhio

# The 51 HumanIK/MotionBuilder joint names the generator promises (written out here rather
# than read from the files, so a renamed or missing joint is caught).
EXPECTED = ["Hips", "Spine", "Spine1", "Neck", "Head"]
for side in ("Left", "Right"):
    EXPECTED += [side + p for p in ("Shoulder", "Arm", "ForeArm", "Hand")]
    for digit in ("Thumb", "Index", "Middle", "Ring", "Pinky"):
        EXPECTED += ["%sHand%s%d" % (side, digit, k) for k in (1, 2, 3)]
    EXPECTED += [side + p for p in ("UpLeg", "Leg", "Foot", "ToeBase")]
assert len(EXPECTED) == 51

# Both sides compose in 32-bit floats: about 1e-4 cm of rounding at 1.5 m from the origin.
TOLERANCE_CM = 0.001


def check_file(path, labels):
    problems = []
    container = bvhio.readAsBvh(path)
    if container.FrameCount != labels["frames"]:
        problems.append("frames %d, manifest %d" % (container.FrameCount, labels["frames"]))
    if not math.isclose(container.FrameTime, 1.0 / labels["fps"], rel_tol=1e-9):
        problems.append("frame time %r, manifest fps %r" % (container.FrameTime, labels["fps"]))
    root = bvhio.convertBvhToHierarchy(container.Root).loadRestPose(recursive=True)
    joints = {j.Name: j for j, _, _ in root.layout()}
    names = [j.Name for j, _, _ in root.layout()]
    if sorted(names) != sorted(EXPECTED):
        problems.append("joints differ: missing %s, extra %s"
                        % (sorted(set(EXPECTED) - set(names)), sorted(set(names) - set(EXPECTED))))
    worst = 0.0
    by_frame = {}
    for c in labels["check"]:
        by_frame.setdefault(c["frame"], []).append(c)
    for frame, checks in sorted(by_frame.items()):
        root.loadPose(frame, recursive=True)
        for c in checks:
            joint = joints.get(c["joint"])
            if joint is None:
                problems.append("no joint %s" % c["joint"])
                continue
            p = joint.PositionWorld
            err = math.dist((p.x, p.y, p.z), c["position"])
            worst = max(worst, err)
            if err > TOLERANCE_CM:
                problems.append("%s at frame %d: %.4f cm from the manifest" % (c["joint"], frame, err))
    return problems, worst, len(labels["check"])


def main():
    folder = sys.argv[1] if len(sys.argv) > 1 else os.path.dirname(os.path.abspath(__file__))
    with open(os.path.join(folder, "labels.json")) as f:
        manifest = json.load(f)
    failed = 0
    worst = 0.0
    points = 0
    for labels in manifest["files"]:
        problems, err, n = check_file(os.path.join(folder, labels["file"]), labels)
        worst = max(worst, err)
        points += n
        if problems:
            failed += 1
            print("FAIL %s: %s" % (labels["file"], "; ".join(problems[:5])))
    total = len(manifest["files"])
    try:
        from importlib.metadata import version
        reader = "bvhio " + version("bvhio")
    except Exception:
        reader = "bvhio"
    print("%s: %d of %d files passed; %d world positions compared, largest difference "
          "%.5f cm (tolerance %.3f cm)" % (reader, total - failed, total, points, worst, TOLERANCE_CM))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
