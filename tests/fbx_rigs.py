"""FBX files with several armatures, made by Blender from FBX written here (one subprocess):
each input's armature renamed, the custom property dropped (so the file reads as foreign), and
the animation kept or cleared (a static prop rig)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = r'''
import json, sys
import bpy
for spec in json.loads(sys.argv[1]):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    for src, name, animated in spec["inputs"]:
        before = set(bpy.data.objects)
        bpy.ops.import_scene.fbx(filepath=src, ignore_leaf_bones=False, automatic_bone_orientation=False,
                                 anim_offset=0.0)
        for o in set(bpy.data.objects) - before:
            if o.type == "ARMATURE":
                o.name = name
                if "handsplice" in o:
                    del o["handsplice"]
                if not animated:
                    o.animation_data_clear()
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 0, spec["frames"] - 1
    bpy.ops.export_scene.fbx(filepath=spec["out"], object_types={"ARMATURE"}, add_leaf_bones=False,
                             bake_anim_use_all_bones=False, bake_anim_use_nla_strips=False,
                             bake_anim_use_all_actions=False, armature_nodetype="NULL")
'''


def combine(specs: list[dict]) -> None:
    """specs: {"inputs": [(fbx path, armature name, animated)], "out": path, "frames": n}."""
    jobs = [{**s, "inputs": [[str(p), n, a] for p, n, a in s["inputs"]], "out": str(Path(s["out"]))} for s in specs]
    done = subprocess.run([sys.executable, "-c", SCRIPT, json.dumps(jobs)], capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
