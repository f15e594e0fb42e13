#!/usr/bin/env python3
"""Reads a BVH file written by fmgpu's synthesis with bvhio (pip install bvhio), an
independent reader, and checks it against what fmgpu says it wrote: the joint names in
order, the frame count and frame time, and the world positions of the listed joints at the
listed frames (tolerance 0.001 file units: both sides compose in 32-bit floats).

Usage: python3 bvhio_check.py FILE.bvh EXPECT.json      (exit status 0 when all agree)
Run by tests/synth_write.rs.
"""
import json
import math
import sys

import bvhio

TOLERANCE = 0.001


def main():
    path, expect_path = sys.argv[1], sys.argv[2]
    with open(expect_path) as f:
        expect = json.load(f)
    problems = []
    container = bvhio.readAsBvh(path)
    if container.FrameCount != expect["frames"]:
        problems.append("frames %d, expected %d" % (container.FrameCount, expect["frames"]))
    if not math.isclose(container.FrameTime, expect["frame_time"], rel_tol=1e-6):
        problems.append("frame time %r, expected %r" % (container.FrameTime, expect["frame_time"]))
    root = bvhio.convertBvhToHierarchy(container.Root).loadRestPose(recursive=True)
    names = [j.Name for j, _, _ in root.layout()]
    if names != expect["joints"]:
        problems.append("joints differ: missing %s, extra %s"
                        % (sorted(set(expect["joints"]) - set(names))[:8],
                           sorted(set(names) - set(expect["joints"]))[:8]))
    joints = {j.Name: j for j, _, _ in root.layout()}
    worst = 0.0
    by_frame = {}
    for c in expect["check"]:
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
            if err > TOLERANCE:
                problems.append("%s at frame %d: %.5f from fmgpu's FK" % (c["joint"], frame, err))
    print("bvhio read %s: %d joints, %d frames; %d world positions compared, largest "
          "difference %.6f (tolerance %.3f)" % (path, len(names), container.FrameCount,
                                                  len(expect["check"]), worst, TOLERANCE))
    for p in problems[:10]:
        print("FAIL: " + p)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
