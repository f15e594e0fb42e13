# Headless test of the fmgpu_fingers add-on, run by blender/test.sh:
#
#   blender -b --factory-startup --python-exit-code 1 --python blender/test_addon.py -- \
#       --zip fmgpu_fingers.zip --library LIB.fmlib --cli target/release/fmgpu \
#       --input body.bvh --reference cli_output.bvh [--expect-via cli|package] [--render PNG]
#
# Installs the add-on from the zip, imports --input as a user would (Blender's BVH importer,
# default axes), runs "Estimate fingers" and checks: a new action on the armature, the
# original kept; every finger bone keyed and moving; the fingers' rotations close to
# --reference (what `fmgpu synth` writes for the same input, read here with this file's own
# BVH reader); every other keyframe of the original unchanged. Also the operator's errors.
# Any failure raises, and --python-exit-code makes Blender exit non-zero.
import argparse
import math
import os
import shutil
import subprocess
import sys
import tempfile

import addon_utils
import bpy
from bpy_extras.io_utils import axis_conversion
from mathutils import Euler, Matrix, Quaternion


def parse_args():
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    p = argparse.ArgumentParser()
    p.add_argument("--zip", required=True)
    p.add_argument("--library", required=True)
    p.add_argument("--cli", required=True)
    p.add_argument("--input", required=True)
    p.add_argument("--reference", required=True)
    p.add_argument("--expect-via", choices=("cli", "package"), default="cli")
    p.add_argument("--roll-fingers", type=float, default=0.0,
                   help="turn the finger bones' rolls by this many degrees first (a rig whose "
                   "bone rests differ from the importer's)")
    p.add_argument("--render")
    return p.parse_args(argv)


def check(cond, message):
    if not cond:
        raise AssertionError(message)


# --- an independent BVH reader (not fmgpu's, not Blender's) ------------------------------

def read_bvh(path):
    """Joints (name, parent, channels) and the frames (lists of floats) of a BVH file."""
    tokens = open(path, encoding="utf8").read().split()
    joints, stack, i = [], [], 0
    while tokens[i] != "MOTION":
        t = tokens[i]
        if t in ("ROOT", "JOINT"):
            joints.append({"name": tokens[i + 1], "parent": stack[-1] if stack else None})
            i += 2
        elif t == "End":
            depth = 0
            i += 2  # "End Site"
            while True:
                depth += {"{": 1, "}": -1}.get(tokens[i], 0)
                i += 1
                if depth == 0:
                    break
        elif t == "{":
            stack.append(len(joints) - 1)
            i += 1
        elif t == "}":
            stack.pop()
            i += 1
        elif t == "CHANNELS":
            n = int(tokens[i + 1])
            joints[-1]["channels"] = tokens[i + 2:i + 2 + n]
            i += 2 + n
        else:
            i += 1
    frames = int(tokens[i + 2])
    values = [float(v) for v in tokens[i + 6:]]
    width = sum(len(j["channels"]) for j in joints)
    check(len(values) == frames * width, "%s: %d values, expected %d" % (
        path, len(values), frames * width))
    start = 0
    for j in joints:
        j["first"] = start
        start += len(j["channels"])
    return joints, [values[f * width:(f + 1) * width] for f in range(frames)]


def bvh_rotation(joint, frame):
    """The joint's local rotation: the product of its rotation channels in file order."""
    m = Matrix.Identity(3)
    for k, c in enumerate(joint["channels"]):
        if c.lower().endswith("rotation"):
            m = m @ Matrix.Rotation(math.radians(frame[joint["first"] + k]), 3, c[0].upper())
    return m


def bvh_rotation_f64(joint, frame):
    """bvh_rotation in double precision (mathutils is single precision), as nested lists."""
    m = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    for k, c in enumerate(joint["channels"]):
        if not c.lower().endswith("rotation"):
            continue
        a = math.radians(frame[joint["first"] + k])
        co, si = math.cos(a), math.sin(a)
        i, j = {"X": (1, 2), "Y": (2, 0), "Z": (0, 1)}[c[0].upper()]
        r = [[1.0 if p == q else 0.0 for q in range(3)] for p in range(3)]
        r[i][i], r[i][j], r[j][i], r[j][j] = co, -si, si, co
        m = [[sum(m[p][t] * r[t][q] for t in range(3)) for q in range(3)] for p in range(3)]
    return m


def angle_f64(a, b):
    """The angle in degrees between two rotation matrices, from their Frobenius distance
    (well conditioned near zero, unlike the trace)."""
    d = math.sqrt(sum((a[p][q] - b[p][q]) ** 2 for p in range(3) for q in range(3)))
    return math.degrees(2.0 * math.asin(min(1.0, d / (2.0 * math.sqrt(2.0)))))


def descendants(joints, names):
    out = []
    for j in joints:
        p = j["parent"]
        while p is not None:
            if joints[p]["name"] in names:
                out.append(j["name"])
                break
            p = joints[p]["parent"]
    return out


# --- Blender side ------------------------------------------------------------------------

def keyframes(action):
    return {(fc.data_path, fc.array_index): [tuple(k.co) for k in fc.keyframe_points]
            for fc in action.fcurves}


def angle(a, b):
    """Geodesic angle in degrees between two rotation matrices."""
    return math.degrees((a.transposed() @ b).to_quaternion().angle)


def finger_errors(arm, action, fingers, ref_path, first):
    """Per finger joint and every second frame, the angle between the armature's rotation
    (keyed in `action`, turned back into BVH axes) and the BVH file's; the worst; the joints
    that never turn more than 1° from their first pose."""
    joints, frames = read_bvh(ref_path)
    by_name = {j["name"]: j for j in joints}
    c = axis_conversion(from_forward="-Z", from_up="Y").to_3x3()  # the import's default
    errors, worst, still = [], (-1.0, None), []
    for name in fingers:
        pb = arm.pose.bones[name]
        prop = {"QUATERNION": "rotation_quaternion", "AXIS_ANGLE": "rotation_axis_angle"}.get(
            pb.rotation_mode, "rotation_euler")
        curves = sorted((fc for fc in action.fcurves
                         if fc.data_path == 'pose.bones["%s"].%s' % (name, prop)),
                        key=lambda fc: fc.array_index)
        check(len(curves) >= 3, "%s: %d rotation curves" % (name, len(curves)))
        for fc in curves:
            check(len(fc.keyframe_points) == len(frames), "%s: %d keys, %d frames" % (
                name, len(fc.keyframe_points), len(frames)))
        rest = arm.data.bones[name].matrix_local.to_3x3()
        turn, r0 = 0.0, None
        for f in range(0, len(frames), 2):
            vals = [fc.evaluate(first + f) for fc in curves]
            if prop == "rotation_euler":
                basis = Euler(vals, pb.rotation_mode).to_matrix()
            else:
                basis = Quaternion(vals).to_matrix()
            got = c.inverted() @ rest @ basis @ rest.inverted() @ c  # back in BVH axes
            e = angle(got, bvh_rotation(by_name[name], frames[f]))
            errors.append(e)
            if e > worst[0]:
                worst = (e, (name, f))
            if r0 is None:
                r0 = got
            turn = max(turn, angle(r0, got))
        if turn <= 1.0:
            still.append(name)
    return errors, worst, still


def run_operator_expecting_error(words):
    try:
        bpy.ops.fmgpu.estimate_fingers()
    except RuntimeError as e:
        msg = str(e)
        for w in words:
            check(w in msg, "error %r does not say %r" % (msg, w))
        check("Traceback" not in msg, "a traceback reached the user: %s" % msg)
        print("expected error:", msg.strip())
        return
    raise AssertionError("the operator succeeded where it should fail with %s" % words)


def main():
    args = parse_args()
    # Install and enable from the zip, as a user does in Preferences > Add-ons.
    bpy.ops.preferences.addon_install(filepath=os.path.abspath(args.zip), overwrite=True)
    bpy.ops.preferences.addon_enable(module="fmgpu_fingers")
    mod = sys.modules["fmgpu_fingers"]
    user_addons = bpy.utils.user_resource("SCRIPTS", path="addons")
    check(os.path.dirname(os.path.abspath(mod.__file__)) == os.path.abspath(user_addons),
          "the add-on loaded from %s, not from the installed zip" % mod.__file__)
    check(addon_utils.check("fmgpu_fingers")[1], "the add-on is not enabled")

    # Import the body-only take as a user would (with the add-on's fix of the importer on
    # Python 3.11, see bvh_import_fix).
    with mod.bvh_import_fix():
        bpy.ops.import_anim.bvh(filepath=args.input, update_scene_fps=True,
                                update_scene_duration=True)
    arm = bpy.context.active_object
    check(arm is not None and arm.type == "ARMATURE", "no armature imported")
    rolled = set()
    if args.roll_fingers:
        bpy.ops.object.mode_set(mode="EDIT")
        for eb in arm.data.edit_bones:
            if eb.parent is not None and eb.name.startswith(("LeftHand", "RightHand")) \
                    and eb.name not in ("LeftHand", "RightHand"):
                eb.roll += math.radians(args.roll_fingers)
                rolled.add(eb.name)
        bpy.ops.object.mode_set(mode="OBJECT")
        check(len(rolled) >= 30, "only %d finger bones to roll" % len(rolled))
    original = arm.animation_data.action
    before = keyframes(original)
    bones_before = set(arm.data.bones.keys())
    objects = set(bpy.data.objects.keys())
    settings = bpy.context.scene.fmgpu_fingers

    # The errors a user can make, each one line naming what is wrong.
    settings.cli = args.cli
    settings.backend = "cpu"
    settings.library = ""
    run_operator_expecting_error(["no library set"])
    settings.library = args.input  # a BVH file, not a library: fmgpu's own error is shown
    if args.expect_via == "cli":
        run_operator_expecting_error(["fmgpu failed", os.path.basename(args.input)])
        settings.library = args.library
        settings.cli = "/nonexistent/fmgpu"
        run_operator_expecting_error(["fmgpu not found", "/nonexistent/fmgpu"])
        settings.cli = args.cli
    else:
        run_operator_expecting_error(["fmgpu failed"])
    check(arm.animation_data.action == original, "a failed run changed the action")
    check(set(bpy.data.objects.keys()) == objects, "a failed run left objects: %s"
          % list(bpy.data.objects.keys()))

    # The add-on's own export of this armature, given to the CLI: the exact reference.
    tmp = tempfile.mkdtemp(prefix="fmgpu_test_")
    exported, exported_ref = os.path.join(tmp, "in.bvh"), os.path.join(tmp, "ref.bvh")
    r = original.frame_range
    mod.export_bvh(bpy.context, arm, exported, int(round(r[0])), int(round(r[1])))
    subprocess.run([args.cli, "--backend", "cpu", "synth", exported, "--library", args.library,
                    "-o", exported_ref], check=True, capture_output=True)
    # The round trip keeps joint names, their order and channel orders, and the values.
    (src_joints, src_frames), (out_joints, out_frames) = read_bvh(args.input), read_bvh(exported)
    check([(j["name"], j["channels"]) for j in src_joints]
          == [(j["name"], j["channels"]) for j in out_joints],
          "the export changed joint names or channels")
    check(len(src_frames) == len(out_frames), "the export changed the frame count")
    # Positions to 1e-3 units; rotations as rotations (an Euler triple has other spellings).
    worst_vals = None
    drift, turn, where = 0.0, 0.0, None
    for fa, fb in zip(src_frames, out_frames):
        for j in src_joints:
            for k, c in enumerate(j["channels"]):
                if c.lower().endswith("position"):
                    drift = max(drift, abs(fa[j["first"] + k] - fb[j["first"] + k]))
            if j["name"] in rolled:  # their rest changed, so their motion did (ignored)
                continue
            a = angle_f64(bvh_rotation_f64(j, fa), bvh_rotation_f64(j, fb))
            if a > turn:
                turn, where = a, j["name"]
                worst_vals = (j["channels"], fa[j["first"]:j["first"] + len(j["channels"])], fb[j["first"]:j["first"] + len(j["channels"])])
    print("import/export round trip: %d joints, %d frames, names and channel orders kept, "
          "largest change: position %.2g units, rotation %.2g° (%s)"
          % (len(src_joints), len(src_frames), drift, turn, where))
    print("  worst: channels %s, %s in, %s out" % worst_vals)
    # Blender's Euler conversions are single precision: next to gimbal lock (a middle angle
    # of 89.98° in debate_01's right forearm) a rotation moves by up to 0.3°.
    check(drift < 1e-3 and turn < 0.5, "the export changed the motion")

    settings.library = args.library
    tmp_before = set(os.listdir(tempfile.gettempdir()))
    result = bpy.ops.fmgpu.estimate_fingers()
    check(result == {"FINISHED"}, "the operator returned %s" % result)
    report = settings.last_report
    print("operator report:\n" + report)
    via = {"cli": "via the fmgpu CLI", "package": "via the fmgpu Python package"}[args.expect_via]
    check(via in report, "the report does not say %r" % via)
    for side in ("left", "right"):
        line = [l for l in report.splitlines() if l.startswith("%s hand: " % side)]
        check(len(line) == 1, "no report line for the %s hand" % side)
        check("segments" in line[0] and "method frames" in line[0] and "confidence" in line[0],
              "the %s hand's report line lacks segments, method or confidence" % side)
    check(not any(n.startswith("fmgpu_blender_") for n in
                  set(os.listdir(tempfile.gettempdir())) - tmp_before),
          "temporary files left behind")
    check(set(bpy.data.objects.keys()) == objects, "the imported output was not removed: %s"
          % list(bpy.data.objects.keys()))
    check(len(bpy.data.armatures) == 1, "armatures left: %s" % list(bpy.data.armatures.keys()))

    new = arm.animation_data.action
    check(new is not None and new != original, "the armature has no new action")
    check(original.name in bpy.data.actions and original.use_fake_user,
          "the original action is not kept")
    check(keyframes(original) == before, "the original action was changed")

    ref_joints, ref_frames = read_bvh(args.reference)
    wrists = {"LeftHand", "RightHand"}
    fingers = descendants(ref_joints, wrists)
    check(len(fingers) >= 30, "the reference has only %d finger joints" % len(fingers))
    missing = [n for n in fingers if n not in arm.data.bones]
    check(not missing, "finger bones missing on the armature: %s" % missing)
    check(bones_before <= set(arm.data.bones.keys()), "body bones lost")

    # Body keyframes: every curve of the original but the finger rotations, unchanged.
    after = keyframes(new)
    finger_rotation = {'pose.bones["%s"].%s' % (n, p) for n in fingers
                       for p in ("rotation_euler", "rotation_quaternion", "rotation_axis_angle")}
    body = {k: v for k, v in before.items() if k[0] not in finger_rotation}
    check(len(body) > 0, "no body curves")
    for k, v in body.items():
        check(after.get(k) == v, "body curve %s changed" % (k,))

    # Finger keyframes: one per frame, moving, and what the CLI writes: exactly (to float
    # precision) for the BVH the add-on exports, closely for the original input (the export
    # rounds to 6 decimals, and the per-frame k-NN switches neighbours at a few near ties).
    first = int(round(original.frame_range[0]))
    for label, path, bound in (("the exported input", exported_ref, (0.01, 0.01, 0.05)),
                               ("the original input", args.reference, (0.3, 3.0, 15.0))):
        errors, worst, still = finger_errors(arm, new, fingers, path, first)
        check(not still, "finger bones that do not move: %s" % still)
        mean = sum(errors) / len(errors)
        errors.sort()
        p99 = errors[int(0.99 * (len(errors) - 1))]
        print("finger rotations against the CLI's output for %s: mean %.4f°, median %.4f°, "
              "99th percentile %.4f°, max %.4f° (%s frame %d), %.2f%% over 1°; %d joints × %d "
              "frames" % (label, mean, errors[len(errors) // 2], p99, worst[0], worst[1][0],
                          worst[1][1], 100 * sum(e > 1.0 for e in errors) / len(errors),
                          len(fingers), len(errors) // len(fingers)))
        check(mean < bound[0] and p99 < bound[1] and worst[0] < bound[2],
              "the fingers are not what fmgpu synth writes for %s" % label)

    if args.render:
        render_hand(arm, args.render, set(fingers), first, len(ref_frames))
    shutil.rmtree(tmp)
    print("fmgpu add-on test passed")


def render_hand(arm, path, fingers, first, frames):
    """A Cycles (CPU) render of the right hand with its new fingers, at the frame where the
    right wrist is highest (a gesture): armatures do not render, so every bone gets a skinned
    cone (fingers orange, body grey) and the camera frames the hand from the front."""
    import bmesh
    from mathutils import Vector

    scene = bpy.context.scene
    wrist = arm.pose.bones["RightHand"]
    best = (-1e9, first)
    for f in range(first, first + frames, 4):
        scene.frame_set(f)
        best = max(best, ((arm.matrix_world @ wrist.head).z, f))
    scene.frame_set(best[1])

    bm = bmesh.new()
    mesh = bpy.data.meshes.new("bones")
    obj = bpy.data.objects.new("bones", mesh)
    bpy.context.collection.objects.link(obj)
    verts = {}
    for bone in arm.data.bones:
        r = min(0.1 * bone.length, 1.5)
        made = bmesh.ops.create_cone(
            bm, cap_ends=True, segments=12, radius1=r, radius2=0.7 * r, depth=bone.length,
            matrix=bone.matrix_local @ Matrix.Translation((0, bone.length / 2, 0))
            @ Matrix.Rotation(-math.pi / 2, 4, "X"))
        for face in {f for v in made["verts"] for f in v.link_faces}:
            face.material_index = 1 if bone.name in fingers else 0
        bm.verts.index_update()
        verts[bone.name] = [v.index for v in made["verts"]]
    bm.to_mesh(mesh)
    bm.free()
    for name, indices in verts.items():
        obj.vertex_groups.new(name=name).add(indices, 1.0, "REPLACE")
    obj.parent = arm
    obj.modifiers.new("armature", "ARMATURE").object = arm
    for name, colour in (("body", (0.6, 0.6, 0.62, 1)), ("fingers", (0.95, 0.45, 0.1, 1))):
        mat = bpy.data.materials.new(name)
        mat.use_nodes = True
        mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = colour
        mesh.materials.append(mat)

    hand = []
    for b in arm.data.bones:
        if b.name.startswith("RightHand"):
            pb = arm.pose.bones[b.name]
            hand += [arm.matrix_world @ pb.head, arm.matrix_world @ pb.tail]
    centre = sum(hand, Vector()) / len(hand)
    size = max((p - centre).length for p in hand)
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    cam.data.lens = 50
    bpy.context.collection.objects.link(cam)
    direction = Vector((0.35, -1.0, 0.25)).normalized()  # the character's front, right, above
    cam.location = centre + direction * size * 6.0
    cam.rotation_euler = (-direction).to_track_quat("-Z", "Y").to_euler()
    scene.camera = cam
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    sun.data.energy = 4.0
    sun.rotation_euler = Vector((0.5, -1.0, 1.0)).to_track_quat("Z", "Y").to_euler()
    bpy.context.collection.objects.link(sun)
    scene.world.color = (0.25, 0.27, 0.3)
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 32
    scene.cycles.use_denoising = False  # Debian builds Cycles without OpenImageDenoise
    scene.render.resolution_x, scene.render.resolution_y = 640, 480
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)
    print("rendered %s: frame %d, right hand" % (path, best[1]))

main()
