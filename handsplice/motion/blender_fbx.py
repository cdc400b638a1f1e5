"""The Blender side of FBX I/O: run as `python -m handsplice.motion.blender_fbx JOBS.json` in a
process of its own (handsplice.motion.fbx starts it), never imported by the API or the core.

Each job in the JSON list is {"op": "read", "fbx": path, "take": stack name | null,
"scale": float, "out": npz} or {"op": "write", "npz": motion arrays, "fbx": path, "take": name}.
One process runs many jobs, so Blender's start-up (about half a second) is paid once per batch.
Reads return raw armature data (rest heads and orientations, per-frame pose channels); the
numpy side turns them into the BVH-like model. Writes build an armature whose bones all rest
along +Y (identity rest orientation), so each FBX node's local rotation and translation are
the motion's joint rotation and translation as they are, with no rest-frame conjugation."""

from __future__ import annotations

import json
import sys
import traceback

import numpy as np

from handsplice.motion import fbx_curves

PROP = "handsplice"  # custom property carrying channel layouts and end sites through the FBX


def _reset():
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)


def _channelbag(action, slot):
    from bpy_extras import anim_utils

    return anim_utils.action_get_channelbag_for_slot(action, slot)


def _key_frames(bag, frames: np.ndarray) -> np.ndarray:
    """The keys' own frames when a curve is keyed on every frame of the take (baked mocap):
    frames computed from the rate can miss them by float32 rounding of Blender's fps_base,
    and a fast joint then reads a blend of two keys."""
    for fc in bag.fcurves if bag is not None else []:
        if len(fc.keyframe_points) >= len(frames):
            keys = np.empty(2 * len(fc.keyframe_points))
            fc.keyframe_points.foreach_get("co", keys)
            x = keys[0::2]
            start = int(np.argmin(np.abs(x - frames[0])))
            if start + len(frames) <= len(x) and np.abs(x[start:start + len(frames)] - frames).max() < 0.01:
                return x[start:start + len(frames)]
    return frames


def _armature(armatures: list, name: str | None, roots: list[str]):
    """The armature the scan chose (formats.choose_armature): by the name Blender gave it, else
    as the one holding its top bones; a file with one needs no name."""
    if name is None and len(armatures) == 1:
        return armatures[0]
    for found in ([o for o in armatures if o.name == name],
                  [o for o in armatures if roots and all(r in o.data.bones for r in roots)]):
        if len(found) == 1:
            return found[0]
    raise ValueError(f"Blender's import has no single armature {name!r} (it has "
                     f"{', '.join(repr(o.name) for o in armatures)})")


def read_job(job: dict) -> dict:
    import bpy

    _reset()
    result = bpy.ops.import_scene.fbx(filepath=job["fbx"], anim_offset=0.0, global_scale=job.get("scale", 1.0),
                                      use_custom_props=True, ignore_leaf_bones=False,
                                      automatic_bone_orientation=False)
    if "FINISHED" not in result:
        raise ValueError("Blender's FBX importer refused the file")
    armatures = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    if not armatures:
        raise ValueError("the FBX has no skeleton (no bones)")
    arm = _armature(armatures, job.get("armature"), job.get("roots") or [])
    take = job.get("take")
    actions = [a for a in bpy.data.actions if a.name.startswith(arm.name + "|")] or list(bpy.data.actions)
    action = None
    if take is not None:
        action = next((a for a in actions if a.name == f"{arm.name}|{take}" or a.name.endswith("|" + take)), None)
        if action is None:
            raise ValueError(f"Blender found no animation for take {take!r}")
    elif len(actions) == 1:
        action = actions[0]
    bones = list(arm.data.bones)
    names = [b.name for b in bones]
    index = {n: k for k, n in enumerate(names)}
    parents = [index[b.parent.name] if b.parent else -1 for b in bones]
    heads = np.array([b.head_local[:] for b in bones], dtype=np.float64)
    rest = np.array([[r[:] for r in b.matrix_local.to_3x3()] for b in bones], dtype=np.float64)
    modes = [arm.pose.bones[n].rotation_mode for n in names]
    # the importer keys FBX time t at Blender frame t * round(rate): sample the file's own frames there
    frames = np.asarray(job["times"], dtype=np.float64) * bpy.context.scene.render.fps
    loc = np.zeros((len(frames), len(bones), 3))
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (len(frames), len(bones), 1))
    euler = np.zeros((len(frames), len(bones), 3))
    bag = None
    if action is not None:
        slot = action.slots[0] if len(action.slots) else None
        bag = _channelbag(action, slot) if slot is not None else None
    frames = _key_frames(bag, frames)
    if bag is not None:
        for fc in bag.fcurves:
            path = fc.data_path
            if not path.startswith('pose.bones["'):
                continue
            bone, _, prop = path[len('pose.bones["'):].partition('"].')
            k = index.get(bone.replace('\\"', '"'))
            if k is None:
                continue
            target = {"location": loc, "rotation_quaternion": quat, "rotation_euler": euler}.get(prop)
            if target is None:
                continue
            target[:, k, fc.array_index] = [fc.evaluate(f) for f in frames]
    custom = arm.get(PROP)
    custom = custom if isinstance(custom, str) else None
    arrays = {"heads": heads, "rest": rest, "loc": loc, "quat": quat, "euler": euler,
              "object": np.array([r[:] for r in arm.matrix_world], dtype=np.float64)}
    layouts = json.loads(custom).get("channels") if custom and job.get("curves", True) else None
    if isinstance(layouts, list) and len(layouts) == len(names):
        exact = fbx_curves.read_exact(job["fbx"], names, [fbx_curves.fbx_order(c) for c in layouts],
                                      np.asarray(job["times"], dtype=np.float64))
        arrays.update({f"exact_{k}": v for k, v in (exact or {}).items()})
    return {
        "names": names, "parents": parents, "modes": modes, "custom": custom, "arrays": arrays,
        "action": action.name if action is not None else None,
    }


def write_job(job: dict) -> dict:
    import bpy
    from mathutils import Matrix

    _reset()
    with np.load(job["npz"], allow_pickle=False) as z:
        heads, rot, loc = z["heads"], z["quat"], z["loc"]
        offsets, trans, euler = z["offsets"], z["trans"], z["euler"]
    meta = job["meta"]
    names, parents = meta["names"], meta["parents"]
    scene = bpy.context.scene
    rate = float(meta["fps"])
    scene.render.fps = max(1, int(round(rate)))
    scene.render.fps_base = scene.render.fps / rate
    n_frames = rot.shape[0]
    first = int(meta.get("start_frame", 0))  # the take's start (a timecode), in frames
    scene.frame_start, scene.frame_end = first, first + max(n_frames - 1, 0)
    scene.name = job.get("take") or meta["name"]  # the exporter names the take after the scene

    data = bpy.data.armatures.new(meta["name"])
    arm = bpy.data.objects.new(meta["name"], data)
    scene.collection.objects.link(arm)
    bpy.context.view_layer.objects.active = arm
    # The motion is Y-up; Blender's world is Z-up and the exporter turns it back into Y-up.
    # (exactly: Matrix.Rotation's float32 cos(90°) would tilt the whole take by 4e-6°)
    arm.matrix_world = Matrix(((1, 0, 0, 0), (0, 0, -1, 0), (0, 1, 0, 0), (0, 0, 0, 1)))
    arm[PROP] = meta["custom"]
    bpy.ops.object.mode_set(mode="EDIT")
    length = max(float(np.ptp(heads, axis=0).max()) / 50.0, 1e-3) if len(heads) else 1.0
    edit = []
    for k, name in enumerate(names):
        b = data.edit_bones.new(name)
        b.head = heads[k]
        b.tail = heads[k] + np.array([0.0, length, 0.0])
        b.roll = 0.0
        if parents[k] >= 0:
            b.parent = edit[parents[k]]
        edit.append(b)
    real_names = [b.name for b in edit]  # Blender may shorten names (63 bytes)
    bpy.ops.object.mode_set(mode="OBJECT")

    action = bpy.data.actions.new(job.get("take") or meta["name"])
    arm.animation_data_create()
    arm.animation_data.action = action
    # Frame -1 holds the rest pose and is the current frame at export: FBX nodes' default
    # transforms are the current pose, and a reader without a bind pose takes them for the rest.
    # The take covers the n frames after it only.
    frames = first + np.arange(-1, n_frames, dtype=np.float64)
    rot = np.concatenate([np.tile([1.0, 0.0, 0.0, 0.0], (1, rot.shape[1], 1)), rot])
    loc = np.concatenate([np.zeros((1,) + loc.shape[1:]), loc])
    n_keys = n_frames + 1
    for k, name in enumerate(real_names):
        pb = arm.pose.bones[name]
        pb.rotation_mode = "QUATERNION"
        for prop, values, width in (("rotation_quaternion", rot[:, k], 4), ("location", loc[:, k], 3)):
            path = f'pose.bones["{name}"].{prop}'
            for i in range(width):
                fc = action.fcurve_ensure_for_datablock(arm, path, index=i)
                fc.keyframe_points.add(n_keys)
                fc.keyframe_points.foreach_set("co", np.column_stack([frames, values[:, i]]).ravel().tolist())
                fc.keyframe_points.foreach_set("interpolation", [1] * n_keys)  # LINEAR
                fc.update()
    scene.frame_set(first - 1)
    result = bpy.ops.export_scene.fbx(
        filepath=job["fbx"], object_types={"ARMATURE"}, use_custom_props=True, add_leaf_bones=False,
        global_scale=0.01, apply_unit_scale=True, apply_scale_options="FBX_SCALE_NONE",
        primary_bone_axis="Y", secondary_bone_axis="X", armature_nodetype="NULL",
        bake_anim=True, bake_anim_use_all_bones=True, bake_anim_use_nla_strips=False,
        bake_anim_use_all_actions=False, bake_anim_force_startend_keying=True, bake_anim_step=1.0,
        bake_anim_simplify_factor=0.0)
    if "FINISHED" not in result:
        raise ValueError("Blender's FBX exporter failed")
    fbx_curves.write_exact(job["fbx"], real_names, offsets, trans, euler, meta["orders"])
    return {"names": real_names}


def main(argv: list[str]) -> int:
    jobs = json.loads(open(argv[0]).read())
    results = []
    for job in jobs:
        try:
            out = read_job(job) if job["op"] == "read" else write_job(job)
            arrays = out.pop("arrays", None)
            if arrays is not None:
                np.savez(job["out"], **arrays)
            results.append({"ok": True, **out})
        except Exception as e:  # reported per job: one bad file does not sink the batch
            results.append({"ok": False, "error": f"{type(e).__name__}: {e}", "trace": traceback.format_exc()[-2000:]})
    with open(argv[1], "w") as f:
        json.dump(results, f)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
