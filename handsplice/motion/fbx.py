"""FBX reading and writing through Blender's own FBX importer and exporter (`bpy`, the `fbx`
extra), run in a child process (handsplice.motion.blender_fbx) so no process that imports the
core ever loads Blender, and one call can batch many files behind one start-up.

Takes, frame rate, start time and skeleton size come from fbx_scan (pure Python, no Blender).

Reading: each bone's pose (Blender's location + rotation relative to its rest frame B) becomes
a BVH-style joint: rotation B Q B^-1 in the parent's world-aligned frame, translation
rest offset + B loc, mapped by the armature object's transform into the file's Y-up frame.
A file written here whose structure is intact is read from its curves instead (fbx_curves):
they are the channels.
Writing: an armature with identity rest orientations, exported by Blender, then its curves
rewritten as the channels (fbx_curves.write_exact). FBX stores float32 curves: that is the
writer's precision (each channel to half a float32 ulp of its value, 7.6e-6 at 100)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from handsplice.errors import FormatError
from handsplice.motion.fbx_scan import FbxArmature, FbxInfo, FbxTake, scan_fbx
from handsplice.motion.fbx_curves import fbx_order
from handsplice.motion.kinematics import local_rotations, local_translations, rotation_columns
from handsplice.motion.skeleton import POSITION_CHANNELS, Joint, Motion
from handsplice.motion.transforms import motion_from_transforms, rest_positions

TIMEOUT_S = float(os.environ.get("HANDSPLICE_FBX_TIMEOUT_S", "600"))
_Y_UP_TO_Z_UP = Rotation.from_euler("x", 90, degrees=True).as_matrix()


def bpy_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("bpy") is not None


@dataclass
class ReadRequest:
    path: Path
    take: FbxTake | None  # None: the file's only take (or none: the rest pose)
    info: FbxInfo
    curves: bool = True  # a file written here: its curves are the channels (False: Blender's importer reads it)
    armature: FbxArmature | None = None  # formats.choose_armature's pick (None: the file's only one)


def _run_blender(jobs: list[dict], where: str) -> list[dict]:
    if not bpy_available():
        raise FormatError("FBX needs Blender's Python module: install handsplice with the fbx extra "
                          "(pip install -e '.[fbx]')", code="format_unsupported", where=where)
    with tempfile.TemporaryDirectory(prefix="handsplice-fbx-") as tmp:
        jobs_path, results_path = Path(tmp) / "jobs.json", Path(tmp) / "results.json"
        for k, job in enumerate(jobs):
            job.setdefault("out", str(Path(tmp) / f"out{k}.npz"))
        jobs_path.write_text(json.dumps(jobs))
        try:
            proc = subprocess.run([sys.executable, "-m", "handsplice.motion.blender_fbx", str(jobs_path),
                                   str(results_path)], capture_output=True, text=True, timeout=TIMEOUT_S,
                                  cwd=tmp, env={**os.environ, "PYTHONPATH": _import_root()})
        except subprocess.TimeoutExpired:
            raise FormatError(f"Blender took over {TIMEOUT_S:.0f} s on the FBX", where=where) from None
        if proc.returncode != 0 or not results_path.exists():
            tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no output"]
            raise RuntimeError(f"the Blender FBX process failed (exit {proc.returncode}): {tail[0]}")
        results = json.loads(results_path.read_text())
        for job, res in zip(jobs, results):
            if res.get("ok") and job["op"] == "read":
                with np.load(job["out"]) as z:
                    res["arrays"] = {k: z[k] for k in z.files}
        return results


def _import_root() -> str:
    root = str(Path(__file__).resolve().parents[2])
    return os.pathsep.join([root] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])


def frame_times(take: FbxTake | None, fps: float) -> np.ndarray:
    """Seconds of each frame of the take, at the file's rate (the take's start and stop included)."""
    if take is None:
        return np.zeros(1)
    n = int(round((take.stop - take.start) * fps)) + 1
    return take.start + np.arange(max(n, 1)) / fps


def read_fbx_many(requests: list[ReadRequest]) -> list[Motion]:
    """Read several FBX takes in one Blender process."""
    jobs = []
    for r in requests:
        fps = r.info.fps or 30.0
        jobs.append({"op": "read", "fbx": str(r.path), "take": r.take.name if r.take else None,
                     "scale": 100.0 / r.info.unit_scale if r.info.unit_scale > 0 else 1.0,
                     "times": frame_times(r.take, fps).tolist(), "curves": r.curves,
                     "armature": r.armature.name if r.armature and len(r.info.armatures) > 1 else None,
                     "roots": r.armature.roots if r.armature else []})
    results = _run_blender(jobs, ", ".join(str(r.path) for r in requests))
    motions = []
    for r, res in zip(requests, results):
        if not res["ok"]:
            raise FormatError(f"cannot read the FBX: {res['error']}", where=str(r.path))
        motions.append(_motion_from_armature(res, 1.0 / (r.info.fps or 30.0), r.path.stem))
    return motions


def _motion_from_armature(res: dict, frame_time: float, name: str) -> Motion:
    a = res["arrays"]
    parents = res["parents"]
    heads, rest, obj = a["heads"], a["rest"], a["object"]
    n_frames, n = a["loc"].shape[:2]
    q = np.empty((n_frames, n, 4))
    for k, mode in enumerate(res["modes"]):
        if mode == "QUATERNION" or mode == "AXIS_ANGLE":
            wxyz = a["quat"][:, k]
            q[:, k] = Rotation.from_quat(wxyz[:, [1, 2, 3, 0]]).as_quat()
        else:  # Blender 'XYZ' applies X first: scipy's extrinsic 'xyz'
            q[:, k] = Rotation.from_euler(mode.lower(), a["euler"][:, k]).as_quat()
    offsets = heads - np.where(np.array(parents)[:, None] >= 0, heads[np.maximum(parents, 0)], 0.0)
    # armature space -> the file's Y-up frame: P = C^-1 ObjM = s A (+ T on the root)
    m3 = _Y_UP_TO_Z_UP.T @ obj[:3, :3]
    s = float(np.cbrt(abs(np.linalg.det(m3)))) or 1.0
    A = m3 / s
    T = _Y_UP_TO_Z_UP.T @ obj[:3, 3]
    rot_world = rest @ Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(n_frames, n, 3, 3) \
        @ np.swapaxes(rest, -1, -2)
    rot_out = A @ rot_world @ A.T
    trans = offsets + np.einsum("jab,fjb->fja", rest, a["loc"])
    trans_out = s * np.einsum("ab,fjb->fja", A, trans)
    roots = np.array(parents) < 0
    trans_out[:, roots] += T
    offsets_out = s * offsets @ A.T
    offsets_out[roots] += T
    custom = json.loads(res["custom"]) if res.get("custom") else {}
    names = custom.get("names") if custom.get("names") and len(custom["names"]) == n else res["names"]
    layouts = custom.get("channels") if custom.get("channels") and len(custom["channels"]) == n else None
    end_sites = custom.get("end_sites") if layouts is not None else None
    exact = custom.get("frame_time")  # Blender keeps the rate as float32: ours carry the exact one
    if isinstance(exact, float) and abs(exact - frame_time) <= 1e-6 * frame_time:
        frame_time = exact
    if "exact_euler" in a and layouts is not None:
        return _motion_from_curves(names, parents, layouts, end_sites, a, frame_time, name)
    quats = Rotation.from_matrix(rot_out.reshape(-1, 3, 3)).as_quat().reshape(n_frames, n, 4)
    return motion_from_transforms(names, parents, offsets_out, quats, trans_out, frame_time, layouts, end_sites,
                                  name=name)


def _motion_from_curves(names, parents, layouts, end_sites, a: dict, frame_time: float, name: str) -> Motion:
    """A file written here whose curves are still the channels (fbx_curves.read_exact): each
    channel column is its curve, as the file holds it."""
    joints, first = [], 0
    data = np.zeros((a["exact_euler"].shape[0], sum(len(c) for c in layouts)))
    for k, channels in enumerate(layouts):
        end = end_sites[k] if end_sites is not None else None
        joints.append(Joint(names[k], parents[k], a["exact_offsets"][k], list(channels),
                            None if end is None else np.asarray(end, dtype=np.float64), first))
        for i, c in enumerate(channels):
            axis = "XYZ".index(c[0])
            data[:, first + i] = a["exact_trans" if c in POSITION_CHANNELS else "exact_euler"][:, k, axis]
        first += len(channels)
    return Motion(joints, frame_time, data, name)


def write_fbx_many(items: list[tuple[Motion, Path, str | None, float | None]]) -> None:
    """Write several motions as FBX in one Blender process; each is one take named after `take`
    (else the motion), starting at the given time in seconds (a timecode; default 0)."""
    with tempfile.TemporaryDirectory(prefix="handsplice-fbx-w-") as tmp:
        jobs = []
        for k, (motion, path, take, start_s) in enumerate(items):
            _check_writable(motion, path)
            npz = Path(tmp) / f"motion{k}.npz"
            offsets = np.stack([j.offset for j in motion.joints])
            quat = local_rotations(motion)[..., [3, 0, 1, 2]]
            trans = local_translations(motion)
            euler, orders = _fbx_euler(motion)
            np.savez(npz, heads=rest_positions(motion), quat=quat, loc=trans - offsets, offsets=offsets,
                     trans=trans, euler=euler)
            custom = {"frame_time": motion.frame_time,
                      "names": [j.name for j in motion.joints], "channels": [j.channels for j in motion.joints],
                      "end_sites": [None if j.end_site is None else [float(v) for v in j.end_site]
                                    for j in motion.joints]}
            meta = {"names": [_bone_name(j.name) for j in motion.joints],
                    "parents": [j.parent for j in motion.joints], "fps": motion.fps,
                    "name": motion.name or "clip", "custom": json.dumps(custom), "orders": orders,
                    "start_frame": int(round((start_s or 0.0) * motion.fps))}
            jobs.append({"op": "write", "npz": str(npz), "fbx": str(Path(path).resolve()), "take": take, "meta": meta})
        results = _run_blender(jobs, ", ".join(str(item[1]) for item in items))
        for (_, path, _, _), res in zip(items, results):
            if not res["ok"]:
                raise RuntimeError(f"writing {path} as FBX failed: {res['error']}")


def _fbx_euler(motion: Motion) -> tuple[np.ndarray, list[str]]:
    """(F, J, 3) each joint's rotation channels as FBX Lcl Rotation (degrees about X, Y, Z; zero
    for axes it lacks) and its FBX rotation order: the curves are the channels."""
    euler = np.zeros((motion.n_frames, len(motion.joints), 3))
    for k, j in enumerate(motion.joints):
        for c, col in zip(j.rotation_order, rotation_columns(j)):
            euler[:, k, "XYZ".index(c)] = motion.data[:, col]
    return euler, [fbx_order(j.channels) for j in motion.joints]


def _bone_name(name: str) -> str:
    return name.encode("utf-8")[:63].decode("utf-8", errors="ignore") or "joint"


def _check_writable(motion: Motion, path) -> None:
    names = [_bone_name(j.name) for j in motion.joints]
    if len(set(names)) != len(names):
        raise FormatError("joint names must be unique (after Blender's 63-byte limit) to be written as FBX",
                          where=str(path))
    if any(j.parent >= k for k, j in enumerate(motion.joints)):
        raise FormatError("joints must come after their parents to be written as FBX", where=str(path))


def read_fbx(path, take: FbxTake | None = None, info: FbxInfo | None = None) -> Motion:
    path = Path(path)
    return read_fbx_many([ReadRequest(path, take, info or scan_fbx(path))])[0]


def write_fbx(motion: Motion, path, take: str | None = None, start_s: float | None = None) -> None:
    write_fbx_many([(motion, Path(path), take, start_s)])
