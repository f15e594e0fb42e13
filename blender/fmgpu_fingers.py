# fmgpu_fingers: a Blender add-on that gives an armature's animation finger motion with fmgpu.
#
# The operator exports the selected armature's action to a temporary BVH (Blender's own BVH
# exporter), runs fmgpu on it (the `fmgpu` Python package when Blender's Python can import
# it, else the `fmgpu` CLI), imports fmgpu's output with Blender's BVH importer and copies its
# finger bones' motion into a NEW action on the same armature: the body's keyframes are
# copied unchanged from the original action, which is kept. A hand without finger bones gets
# the bones fmgpu added to it.
import builtins
import contextlib
import importlib
import json
import os
import shutil
import subprocess
import tempfile
import warnings

import bpy
from bpy.props import EnumProperty, PointerProperty, StringProperty
from mathutils import Quaternion

bl_info = {
    "name": "fmgpu fingers",
    "author": "fmgpu",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "3D View > Sidebar > fmgpu",
    "description": "Estimate finger motion from wrist motion with fmgpu (Mousas et al. 2015)",
    "category": "Animation",
}

ROTATION_PATHS = ("rotation_euler", "rotation_quaternion", "rotation_axis_angle")
# How long fmgpu may run before the operator gives up (a long take on the CPU backend takes
# seconds; this only guards against a hung process).
FMGPU_TIMEOUT_S = 3600


class FmgpuFingersError(Exception):
    """An error shown to the user as it is (no traceback)."""


class FMGPU_Settings(bpy.types.PropertyGroup):
    library: StringProperty(
        name="Library",
        description="The .fmlib motion library built by `fmgpu index`",
        subtype="FILE_PATH",
    )
    cli: StringProperty(
        name="fmgpu CLI",
        description="The fmgpu executable (a name on PATH or a path); used when Blender's "
        "Python cannot import the fmgpu package",
        default="fmgpu",
        subtype="FILE_PATH",
    )
    backend: EnumProperty(
        name="Backend",
        items=(
            ("auto", "Auto", "A hardware GPU if there is one, else the CPU backend"),
            ("gpu", "GPU", "The WGSL compute shaders on a GPU adapter"),
            ("cpu", "CPU", "The CPU mirror of the kernels"),
        ),
        default="auto",
    )
    hand: EnumProperty(
        name="Hand",
        items=(
            ("both", "Both", "Both hands"),
            ("left", "Left", "The left hand only"),
            ("right", "Right", "The right hand only"),
        ),
        default="both",
    )
    transitions: EnumProperty(
        name="Transitions",
        items=(
            ("local", "Local", "Each finger part switches and blends on its own (Eq. 11)"),
            ("global", "Global", "The whole hand blends at one frame (Kovar et al. 2002)"),
            ("none", "None", "Cut at segment boundaries"),
        ),
        default="local",
    )
    last_report: StringProperty(
        name="Last run",
        description="What the last run of Estimate fingers did (one line per hand)",
        options={"SKIP_SAVE"},
    )


# ---------------------------------------------------------------------------------------
# Running fmgpu


def _package():
    """The fmgpu Python package when Blender's Python can import it, else None."""
    try:
        import fmgpu  # noqa: F401  (optional dependency)
    except ImportError:
        return None
    return fmgpu


def _find_cli(cli):
    if not cli.strip():
        raise FmgpuFingersError("fmgpu not found: the fmgpu CLI path is empty")
    path = bpy.path.abspath(cli) if cli.startswith("//") else os.path.expanduser(cli)
    found = shutil.which(path)
    if found is None:
        raise FmgpuFingersError(
            "fmgpu not found: '%s' is not an executable (on PATH or as a path) and Blender's "
            "Python has no fmgpu package; set 'fmgpu CLI' in the fmgpu panel" % cli
        )
    return found


def _run_cli(cli, args):
    try:
        done = subprocess.run(
            [cli] + args, capture_output=True, text=True, timeout=FMGPU_TIMEOUT_S
        )
    except OSError as e:
        raise FmgpuFingersError("could not run %s: %s" % (cli, e))
    except subprocess.TimeoutExpired:
        raise FmgpuFingersError("fmgpu did not finish in %d s" % FMGPU_TIMEOUT_S)
    if done.returncode != 0:
        raise FmgpuFingersError(
            "fmgpu failed (exit status %d): %s"
            % (done.returncode, done.stderr.strip() or done.stdout.strip())
        )
    return done


def _notes(text):
    """fmgpu's notes (a hand left as it is, the backend chosen) from its stderr."""
    return [line.strip() for line in text.splitlines() if line.strip().startswith("note:")]


def synth_cli(cli, settings, library, bvh_in, bvh_out, tmp):
    """Runs `fmgpu synth`; returns the hands' reports, the finger joints per hand and notes."""
    report_path = os.path.join(tmp, "report.json")
    done = _run_cli(
        cli,
        ["--backend", settings.backend, "synth", bvh_in, "--library", library, "-o", bvh_out,
         "--report", report_path, "--hand", settings.hand,
         "--transitions", settings.transitions],
    )
    with open(report_path, encoding="utf8") as f:
        report = json.load(f)
    inspect = json.loads(_run_cli(cli, ["inspect", bvh_out, "--json"]).stdout)
    # The joints fmgpu gives motion: those of each hand's finger parts.
    fingers = {}
    for side, h in (inspect.get("hands") or {}).items():
        fingers[side] = [j["name"] for part in h["parts"].values() for j in part]
    hands = []
    for h in report["hands"]:
        hands.append({
            "hand": h["hand"],
            "method": h.get("method", "?"),
            "fingers_added": h["fingers_added"],
            "segments": h["segments"],
            "confidence": h.get("confidence"),
            "joints": fingers.get(h["hand"], []),
        })
    return hands, _notes(done.stderr), "the fmgpu CLI (%s)" % cli


def synth_package(fmgpu, settings, library, bvh_in, bvh_out):
    """The same through the Python package: `Library.synth`, and `Library.estimate` for the
    per-segment report."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            lib = fmgpu.Library.load(library, backend=settings.backend)
            out = lib.synth(bvh_in, transitions=settings.transitions, hand=settings.hand)
            out.write_bvh(bvh_out)
            estimates = {e["hand"]: e for e in lib.estimate(bvh_in, hand=settings.hand)}
        except fmgpu.FmgpuError as e:
            raise FmgpuFingersError("fmgpu failed: %s" % e)
    hands = []
    confidence = out.confidence
    for side in out.hands:
        est = estimates.get(side, {})
        c = confidence.get(side)
        hands.append({
            "hand": side,
            "method": est.get("method", "?"),
            "fingers_added": side in out.fingers_added,
            "segments": est.get("segments", []),
            # As `fmgpu synth --report` summarises it.
            "confidence": None if c is None or len(c) == 0 else {
                "mean": float(c.mean()), "low_share": float((c < 1).mean())},
            "joints": [n for n, h in zip(out.joint_names, out.joint_hands) if h == side],
        })
    notes = ["note: %s" % w.message for w in caught]
    return hands, notes, "the fmgpu Python package"


# ---------------------------------------------------------------------------------------
# Blender side


def ensure_bvh_addon():
    """Blender's BVH import/export add-on (on by default) is what the operator uses."""
    import addon_utils

    if not addon_utils.check("io_anim_bvh")[1]:
        if addon_utils.enable("io_anim_bvh", default_set=True) is None:
            raise FmgpuFingersError(
                "Blender's BVH add-on (io_anim_bvh) is missing; it is needed to export and "
                "import the animation")


@contextlib.contextmanager
def bvh_import_fix():
    """Blender 3.4's BVH importer opens files with mode 'rU', which Python 3.11 removed, and
    Debian's blender 3.4 runs on the system's Python 3.11: there every BVH import fails with
    "ValueError: invalid mode: 'rU'". For the duration of an import, that module's `open`
    drops the 'U' (text mode reads any newline anyway); a fixed importer is unaffected."""
    module = importlib.import_module("io_anim_bvh.import_bvh")
    namespace = vars(module)
    had, previous = "open" in namespace, namespace.get("open")

    def open_(file, mode="r", *args, **kwargs):
        return builtins.open(file, mode.replace("U", ""), *args, **kwargs)

    module.open = open_
    try:
        yield
    finally:
        if had:
            module.open = previous
        else:
            del module.open


def _bone_rest(bone):
    return bone.matrix_local.to_3x3()


def _basis_rotation(action, pose_bone, frame):
    """A pose bone's rotation (matrix_basis) at `frame` as a quaternion, from `action`."""
    name = pose_bone.name
    mode = pose_bone.rotation_mode
    if mode == "QUATERNION":
        q = [_fcurve_value(action, name, "rotation_quaternion", i, frame, 1.0 if i == 0 else 0.0)
             for i in range(4)]
        return Quaternion(q).normalized()
    if mode == "AXIS_ANGLE":
        a = [_fcurve_value(action, name, "rotation_axis_angle", i, frame, 1.0 if i == 2 else 0.0)
             for i in range(4)]
        return Quaternion(a[1:], a[0])
    from mathutils import Euler
    e = [_fcurve_value(action, name, "rotation_euler", i, frame, 0.0) for i in range(3)]
    return Euler(e, mode).to_quaternion()


def _fcurve_value(action, bone, prop, index, frame, default):
    fc = action.fcurves.find('pose.bones["%s"].%s' % (bone, prop), index=index)
    return fc.evaluate(frame) if fc is not None else default


def _add_bones(arm_obj, src_obj, names, src_to_arm):
    """Adds the bones `names` of `src_obj` (fmgpu's imported output) to `arm_obj` with the same
    rest, parents first; `src_to_arm` maps `src_obj`'s armature space to `arm_obj`'s."""
    src = src_obj.data.bones
    order = [b.name for b in src if b.name in names]  # armature order lists parents first
    view_layer = bpy.context.view_layer
    previous_active = view_layer.objects.active
    previous_mode = arm_obj.mode
    view_layer.objects.active = arm_obj
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        edit = arm_obj.data.edit_bones
        for name in order:
            b = src[name]
            eb = edit.new(name)
            eb.head = src_to_arm @ b.head_local
            eb.tail = src_to_arm @ b.tail_local
            eb.matrix = src_to_arm @ b.matrix_local  # the roll too: the rest is fmgpu's
            if b.parent is not None:
                eb.parent = edit[b.parent.name]
            eb.use_connect = False
    finally:
        bpy.ops.object.mode_set(mode=previous_mode if previous_mode != "EDIT" else "OBJECT")
        view_layer.objects.active = previous_active
    for name in order:
        arm_obj.pose.bones[name].rotation_mode = src_obj.pose.bones[name].rotation_mode


def _write_rotation_curves(action, pose_bone, frames, quats):
    """Keys `quats` (one per frame) on the pose bone's rotation channels in its own mode,
    keeping Eulers continuous and quaternions on one hemisphere."""
    name = pose_bone.name
    mode = pose_bone.rotation_mode
    values = []
    prev = None
    for q in quats:
        if mode == "QUATERNION":
            if prev is not None and prev.dot(q) < 0.0:
                q = -q
            prev = q
            values.append(tuple(q))
        elif mode == "AXIS_ANGLE":
            axis, angle = q.to_axis_angle()
            values.append((angle, axis[0], axis[1], axis[2]))
        else:
            e = q.to_euler(mode, prev) if prev is not None else q.to_euler(mode)
            prev = e
            values.append(tuple(e))
    prop = {"QUATERNION": "rotation_quaternion", "AXIS_ANGLE": "rotation_axis_angle"}.get(
        mode, "rotation_euler")
    data_path = 'pose.bones["%s"].%s' % (name, prop)
    for i in range(len(values[0])):
        fc = action.fcurves.new(data_path, index=i, action_group=name)
        fc.keyframe_points.add(len(frames))
        flat = []
        for f, v in zip(frames, values):
            flat += [float(f), v[i]]
        fc.keyframe_points.foreach_set("co", flat)
        for k in fc.keyframe_points:
            k.interpolation = "LINEAR"
        fc.update()


def _remove_rotation_curves(action, names):
    for fc in list(action.fcurves):
        for name in names:
            if fc.data_path in ('pose.bones["%s"].%s' % (name, p) for p in ROTATION_PATHS):
                action.fcurves.remove(fc)
                break


def transfer_fingers(arm_obj, action, src_obj, finger_names, frame_start, frame_end, src_start):
    """A new action on `arm_obj`: `action`'s keyframes, with the finger bones' rotation keys
    replaced by the motion of the same bones in `src_obj` (fmgpu's imported output, whose
    first frame is `src_start`). Returns the new action and the finger bones added to the
    armature."""
    # The output was imported with the importer's axes, which undo the export's (see
    # export_bvh): its armature space is `arm_obj`'s turned by the object's rotation.
    src_to_arm = _world_rotation(arm_obj).inverted()
    src_action = src_obj.animation_data.action
    missing = [n for n in finger_names if n not in src_obj.data.bones]
    if missing:
        raise FmgpuFingersError(
            "fmgpu's output lost finger joints on import: %s" % ", ".join(missing))
    added = [n for n in finger_names if n not in arm_obj.data.bones]
    if added:
        absent_parents = [
            src_obj.data.bones[n].parent.name for n in added
            if src_obj.data.bones[n].parent is not None
            and src_obj.data.bones[n].parent.name not in arm_obj.data.bones
            and src_obj.data.bones[n].parent.name not in added
        ]
        if absent_parents:
            raise FmgpuFingersError(
                "the armature has no bone %s for fmgpu's new finger bones" % absent_parents[0])
        _add_bones(arm_obj, src_obj, set(added), src_to_arm)

    new = action.copy()
    new.name = action.name + "_fingers"
    _remove_rotation_curves(new, finger_names)
    frames = list(range(frame_start, frame_end + 1))
    for name in finger_names:
        # BVH rotations are world-aligned: a pose bone's basis is rest⁻¹ · R · rest, so the
        # BVH rotation R of fmgpu's output maps onto this armature's own bone rest.
        rest_src = src_to_arm.to_3x3() @ _bone_rest(src_obj.data.bones[name])
        rest_dst = _bone_rest(arm_obj.data.bones[name])
        to_dst = rest_dst.inverted() @ rest_src
        from_src = rest_src.inverted() @ rest_dst
        quats = []
        for f in frames:
            src_frame = f - frame_start + src_start
            basis = _basis_rotation(src_action, src_obj.pose.bones[name], src_frame).to_matrix()
            quats.append((to_dst @ basis @ from_src).to_quaternion())
        _write_rotation_curves(new, arm_obj.pose.bones[name], frames, quats)
    return new, added


def _world_rotation(obj):
    return obj.matrix_world.to_quaternion().to_matrix().to_4x4()


def export_bvh(context, arm_obj, path, frame_start, frame_end):
    """Blender's BVH exporter writes the armature's own space, which in Blender is Z-up, while
    BVH (and fmgpu, whose wrist features are taken relative to a Y-up body) is Y-up. So a
    temporary copy of the armature, turned from the world into BVH axes (the inverse of the
    importer's default, -Z forward and Y up) with the turn applied to its bones, is exported:
    a BVH imported with the defaults goes back out with its own axes."""
    from bpy_extras.io_utils import axis_conversion

    to_bvh = axis_conversion(from_forward="-Z", from_up="Y").to_4x4().inverted()
    view_layer = context.view_layer
    selected, active = list(context.selected_objects), view_layer.objects.active
    copy = arm_obj.copy()
    copy.data = arm_obj.data.copy()
    context.scene.collection.objects.link(copy)
    try:
        copy.matrix_world = to_bvh @ _world_rotation(arm_obj)
        for o in context.view_layer.objects:
            o.select_set(o == copy)
        context.view_layer.objects.active = copy
        # Bone rests turn; the action's values are bone-relative, so the motion turns too.
        bpy.ops.object.transform_apply(location=False, rotation=True, scale=False)
        with context.temp_override(active_object=copy, object=copy):
            bpy.ops.export_anim.bvh(
                filepath=path, frame_start=frame_start, frame_end=frame_end,
                rotate_mode="NATIVE", root_transform_only=True)
    finally:
        _remove_object(copy)
        for o in view_layer.objects:
            o.select_set(o in selected)
        view_layer.objects.active = active


def _remove_object(obj):
    data = obj.data
    action = obj.animation_data.action if obj.animation_data else None
    bpy.data.objects.remove(obj, do_unlink=True)
    if data is not None and data.users == 0:
        bpy.data.armatures.remove(data)
    if action is not None and action.users == 0:
        bpy.data.actions.remove(action)


def _hand_summary(h, added_bones):
    segs = h["segments"]
    active = sum(1 for s in segs if s.get("phase") == "active")
    gestures = sorted({s["gesture"] for s in segs if s.get("gesture")})
    text = "%s hand: %d segments (%d active%s), method %s" % (
        h["hand"], len(segs), active,
        ": " + ", ".join(gestures) if gestures else "", h["method"])
    c = h.get("confidence")
    if c:
        text += ", confidence %.2f (%.0f%% of frames drawn toward the median pose)" % (
            c["mean"], 100.0 * c["low_share"])
    text += ", %d finger bones keyed" % len(h["joints"])
    if added_bones:
        text += " (%d added to the armature)" % added_bones
    return text


def estimate_fingers(context, arm_obj, settings):
    """The whole flow; returns the new action and the lines to report."""
    action = arm_obj.animation_data.action if arm_obj.animation_data else None
    if action is None:
        raise FmgpuFingersError("'%s' has no action to give fingers" % arm_obj.name)
    if not settings.library.strip():
        raise FmgpuFingersError("no library set: choose a .fmlib file in the fmgpu panel")
    library = bpy.path.abspath(settings.library)
    if not os.path.isfile(library):
        raise FmgpuFingersError("library not found: %s" % library)
    ensure_bvh_addon()
    package = _package()
    cli = None if package is not None else _find_cli(settings.cli)
    frame_start, frame_end = (int(round(f)) for f in action.frame_range)
    if frame_end - frame_start < 1:
        raise FmgpuFingersError("action '%s' has a single frame" % action.name)

    tmp = tempfile.mkdtemp(prefix="fmgpu_blender_")
    scene = context.scene
    frame = scene.frame_current
    view_layer = context.view_layer
    selected = [o for o in context.selected_objects]
    imported = None
    try:
        bvh_in = os.path.join(tmp, "input.bvh")
        bvh_out = os.path.join(tmp, "output.bvh")
        export_bvh(context, arm_obj, bvh_in, frame_start, frame_end)
        if package is not None:
            hands, notes, via = synth_package(package, settings, library, bvh_in, bvh_out)
        else:
            hands, notes, via = synth_cli(cli, settings, library, bvh_in, bvh_out, tmp)
        names_before = set(bpy.data.objects.keys())
        # The importer's default axes (undoing export_bvh's); it starts at frame 1 at the
        # earliest.
        src_start = max(1, frame_start)
        with bvh_import_fix():
            bpy.ops.import_anim.bvh(
                filepath=bvh_out, target="ARMATURE", rotate_mode="NATIVE",
                axis_forward="-Z", axis_up="Y", global_scale=1.0, frame_start=src_start,
                use_fps_scale=False, update_scene_fps=False, update_scene_duration=False)
        new_objects = [bpy.data.objects[n] for n in bpy.data.objects.keys()
                       if n not in names_before]
        if len(new_objects) != 1 or new_objects[0].type != "ARMATURE":
            raise FmgpuFingersError("importing fmgpu's output BVH gave no armature")
        imported = new_objects[0]
        fingers = [n for h in hands for n in h["joints"]]
        if not fingers:
            raise FmgpuFingersError("fmgpu gave no hand finger joints: %s" % (
                "; ".join(notes) or "no hand was synthesised"))
        new_action, added = transfer_fingers(
            arm_obj, action, imported, fingers, frame_start, frame_end, src_start)
    finally:
        if imported is not None:
            _remove_object(imported)
        shutil.rmtree(tmp, ignore_errors=True)
        scene.frame_set(frame)
        for o in context.view_layer.objects:
            o.select_set(o in selected)
        view_layer.objects.active = arm_obj

    # The original stays in the file even with no user left.
    action.use_fake_user = True
    arm_obj.animation_data.action = new_action
    lines = ["new action '%s' (original '%s' kept), via %s" % (new_action.name, action.name, via)]
    for h in hands:
        lines.append(_hand_summary(h, sum(1 for n in h["joints"] if n in added)))
    done = {h["hand"] for h in hands}
    wanted = {"both": ("left", "right")}.get(settings.hand, (settings.hand,))
    for side in wanted:
        if side not in done:
            why = [n for n in notes if side in n] or ["fmgpu gave it no fingers"]
            lines.append("%s hand skipped: %s" % (side, "; ".join(why)))
    return new_action, lines


class FMGPU_OT_estimate_fingers(bpy.types.Operator):
    """Give the selected armature's action finger motion estimated by fmgpu (a new action)"""

    bl_idname = "fmgpu.estimate_fingers"
    bl_label = "Estimate fingers"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == "ARMATURE"

    def execute(self, context):
        obj = context.active_object
        if context.mode != "OBJECT":
            bpy.ops.object.mode_set(mode="OBJECT")
        settings = context.scene.fmgpu_fingers
        try:
            _, lines = estimate_fingers(context, obj, settings)
        except FmgpuFingersError as e:
            settings.last_report = "failed: %s" % e
            self.report({"ERROR"}, "fmgpu: %s" % e)
            return {"CANCELLED"}
        except Exception as e:  # anything unforeseen still reaches the user as one line
            settings.last_report = "failed: %s: %s" % (type(e).__name__, e)
            self.report({"ERROR"}, "fmgpu: unexpected error: %s: %s" % (type(e).__name__, e))
            return {"CANCELLED"}
        settings.last_report = "\n".join(lines)
        for line in lines:
            self.report({"INFO"}, "fmgpu: " + line)
        return {"FINISHED"}


class FMGPU_PT_panel(bpy.types.Panel):
    bl_label = "fmgpu fingers"
    bl_idname = "FMGPU_PT_panel"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "fmgpu"

    def draw(self, context):
        layout = self.layout
        s = context.scene.fmgpu_fingers
        layout.prop(s, "library")
        layout.prop(s, "cli")
        layout.prop(s, "backend")
        layout.prop(s, "hand")
        layout.prop(s, "transitions")
        obj = context.active_object
        action = obj.animation_data.action if obj and obj.animation_data else None
        layout.label(text="Action: %s" % (action.name if action else "none"))
        layout.operator(FMGPU_OT_estimate_fingers.bl_idname)
        if s.last_report:
            box = layout.box()
            for line in s.last_report.splitlines():
                box.label(text=line)


CLASSES = (FMGPU_Settings, FMGPU_OT_estimate_fingers, FMGPU_PT_panel)


def register():
    for c in CLASSES:
        bpy.utils.register_class(c)
    bpy.types.Scene.fmgpu_fingers = PointerProperty(type=FMGPU_Settings)


def unregister():
    del bpy.types.Scene.fmgpu_fingers
    for c in reversed(CLASSES):
        bpy.utils.unregister_class(c)
