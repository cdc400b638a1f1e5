"""USD (UsdSkel) reading and writing with `usd-core` (pxr).

A clip is a `Skeleton` (joints as paths, `restTransforms` = the rest offsets, `jointNames` = the
joints' own names, which need not be valid USD identifiers) with a `SkelAnimation` bound as its
`skel:animationSource`: per time code, each joint's local `translations` (float3) and `rotations`
(quatf); `timeCodesPerSecond` is the clip's rate. The writer's precision is USD's float32: a
rotation survives to ~1e-5 degree, a translation to half a float32 ulp (6e-8 of its size).

Takes: every SkelAnimation prim on the stage is one, named by its path. Writing also stores
`handsplice:channels` (each joint's BVH channel layout), `handsplice:endSites` and, per time
code on the SkelAnimation, `handsplice:rotationChannels` (the Euler channels, float32), so a
clip written here reads back with the channels it had, triple for triple (the stored triples
are used on frames where they still are the stored rotation); a foreign stage gets ZXY rotations on every
joint and positions on the root and on joints whose translation moves.

Timecode: USD has no standard place for SMPTE timecode (its "time codes" are frame numbers), so
a per-frame timecode is our own `double handsplice:timecode` on the SkelAnimation, time-sampled
at each frame: seconds since midnight, H*3600 + M*60 + S + F / rate."""

from __future__ import annotations

import json
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from handsplice.errors import FormatError
from handsplice.motion.kinematics import local_rotations, local_translations, rotation_columns
from handsplice.motion.skeleton import ROTATION_CHANNELS, Motion
from handsplice.motion.transforms import motion_from_transforms, rest_positions


@dataclass
class UsdTake:
    name: str  # the SkelAnimation prim path
    start: float  # first time code
    end: float  # last time code
    fps: float  # timeCodesPerSecond
    timecode: np.ndarray | None = None  # each frame's timecode (s): the animation's handsplice:timecode


_EULER = "handsplice:rotationChannels"  # on the SkelAnimation: each frame's Euler channels (float32)
TIMECODE = "handsplice:timecode"
_KINDS = {b"PXR-USDC": ".usdc", b"#usda": ".usda", b"PK\x03\x04": ".usdz"}


@contextmanager
def _opened(path: str | Path):
    """The stage in `path`, whatever the file is called: pxr picks the reader by extension, so a
    file stored under another name (an upload kept as body.bvh) is opened through a link with
    the extension its first bytes call for."""
    from pxr import Usd

    path = Path(path)
    with open(path, "rb") as f:
        head = f.read(8)
    suffix = next((ext for magic, ext in _KINDS.items() if head.startswith(magic)), path.suffix)
    with tempfile.TemporaryDirectory(prefix="handsplice-usd-") as tmp:
        target = path
        if path.suffix.lower() != suffix:
            target = Path(tmp) / f"clip{suffix}"
            target.symlink_to(path.resolve())
        try:
            stage = Usd.Stage.Open(str(target), Usd.Stage.LoadNone)
        except Exception as e:  # pxr raises Tf.ErrorException for unreadable layers
            why = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
            raise FormatError(f"not a readable USD stage: {why.replace(str(target), path.name)}",
                              where=str(path)) from None
        if stage is None:
            raise FormatError("not a readable USD stage", where=str(path))
        yield stage


def _animations(stage) -> list:
    from pxr import Usd, UsdSkel

    return [p for p in Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies()) if p.IsA(UsdSkel.Animation)]


def usd_takes(path: str | Path) -> list[UsdTake]:
    """The stage's SkelAnimations with their time range; cheap (no per-frame reads)."""
    with _opened(path) as stage:
        fps = float(stage.GetTimeCodesPerSecond())
        out = []
        for prim in _animations(stage):
            times = _sample_times(prim)
            start, end = (times[0], times[-1]) if times else (stage.GetStartTimeCode(), stage.GetEndTimeCode())
            out.append(UsdTake(str(prim.GetPath()), float(start), float(end), fps))
        return out


def _sample_times(anim_prim) -> list[float]:
    from pxr import UsdSkel

    anim = UsdSkel.Animation(anim_prim)
    times: set[float] = set()
    for attr in (anim.GetRotationsAttr(), anim.GetTranslationsAttr()):
        times.update(attr.GetTimeSamples())
    return sorted(times)


def _skeleton_for(stage, anim_prim):
    """The Skeleton that binds `anim_prim` (else the only Skeleton on the stage)."""
    from pxr import Usd, UsdSkel

    skeletons = [p for p in Usd.PrimRange.Stage(stage) if p.IsA(UsdSkel.Skeleton)]
    for p in skeletons:
        source = UsdSkel.BindingAPI(p).GetAnimationSourceRel().GetTargets()
        if anim_prim.GetPath() in source:
            return UsdSkel.Skeleton(p)
    if len(skeletons) == 1:
        return UsdSkel.Skeleton(skeletons[0])
    raise FormatError(f"no Skeleton binds the animation {anim_prim.GetPath()}")


def skeleton_joints(path: str | Path, take: str) -> tuple[list[str], list[int]]:
    """Joint names and parents of the Skeleton that plays `take` (no animation read)."""
    with _opened(path) as stage:
        skel = _skeleton_for(stage, stage.GetPrimAtPath(take))
        joints = [str(t) for t in skel.GetJointsAttr().Get() or []]
        names = [str(n) for n in (skel.GetJointNamesAttr().Get() or [])] or [j.rsplit("/", 1)[-1] for j in joints]
        return names, _parents(joints, str(path))


def read_usd(path: str | Path, take: str | None = None) -> tuple[Motion, UsdTake]:
    """The take's motion (a take name from usd_takes; None when the stage has one)."""
    with _opened(path) as stage:
        return _read_stage(stage, path, take)


def _read_stage(stage, path, take):
    from pxr import Gf, UsdSkel

    anims = _animations(stage)
    if not anims:
        raise FormatError("the stage has no SkelAnimation", where=str(path))
    anim_prim = next((a for a in anims if str(a.GetPath()) == take), anims[0] if take is None else None)
    if anim_prim is None:
        raise FormatError(f"no take {take!r}", where=str(path))
    skel = _skeleton_for(stage, anim_prim)
    anim = UsdSkel.Animation(anim_prim)
    skel_joints = [str(t) for t in skel.GetJointsAttr().Get() or []]
    if not skel_joints:
        raise FormatError(f"the skeleton {skel.GetPath()} has no joints", where=str(path))
    names = [str(n) for n in (skel.GetJointNamesAttr().Get() or [])] or [j.rsplit("/", 1)[-1] for j in skel_joints]
    parents = _parents(skel_joints, str(path))
    rest = skel.GetRestTransformsAttr().Get()
    offsets = np.array([Gf.Matrix4d(m).ExtractTranslation() for m in rest]) if rest else np.zeros((len(skel_joints), 3))

    anim_joints = [str(t) for t in anim.GetJointsAttr().Get() or []]
    where = {j: k for k, j in enumerate(anim_joints)}
    order = [where.get(j) for j in skel_joints]  # skeleton joint -> column in the animation arrays
    times = _sample_times(anim_prim) or [stage.GetStartTimeCode()]
    start, end = times[0], times[-1]
    frames = np.arange(int(round(end - start)) + 1) + start
    fps = float(stage.GetTimeCodesPerSecond())
    n = len(skel_joints)
    rot = np.tile([0.0, 0.0, 0.0, 1.0], (len(frames), n, 1))
    trans = np.tile(offsets, (len(frames), 1, 1))
    rot_attr, trans_attr = anim.GetRotationsAttr(), anim.GetTranslationsAttr()
    have = [k for k, o in enumerate(order) if o is not None]
    cols = [order[k] for k in have]
    for f, t in enumerate(frames):
        r = rot_attr.Get(float(t))
        if r is not None and len(r):
            rot[f, have] = np.asarray(r, dtype=np.float64)[cols]
        tr = trans_attr.Get(float(t))
        if tr is not None and len(tr):
            trans[f, have] = np.asarray(tr, dtype=np.float64)[cols]

    prim = skel.GetPrim()
    layout_attr = prim.GetAttribute("handsplice:channels")
    layouts = json.loads(layout_attr.Get()) if layout_attr and layout_attr.Get() else None
    ends_attr = prim.GetAttribute("handsplice:endSites")
    end_sites = json.loads(ends_attr.Get()) if ends_attr and ends_attr.Get() else [None] * n
    motion = motion_from_transforms(names, parents, offsets, rot, trans, 1.0 / fps, layouts, end_sites,
                                    name=Path(path).stem, euler=_stored_euler(anim_prim, frames, layouts))
    tc_attr = anim_prim.GetAttribute(TIMECODE)
    timecode = None
    if tc_attr and tc_attr.GetNumTimeSamples():
        timecode = np.array([tc_attr.Get(float(t)) for t in frames], dtype=np.float64)
    return motion, UsdTake(str(anim_prim.GetPath()), float(start), float(end), fps, timecode)


def _stored_euler(anim_prim, frames, layouts) -> np.ndarray | None:
    """The `handsplice:rotationChannels` written with the take, (F, rotation channels), when
    every frame has them for the layouts' joints."""
    attr = anim_prim.GetAttribute(_EULER)
    if not layouts or not attr or not attr.HasValue():
        return None
    width = sum(1 for channels in layouts for c in channels if c in ROTATION_CHANNELS)
    out = np.empty((len(frames), width))
    for f, t in enumerate(frames):
        v = attr.Get(float(t))
        if v is None or len(v) != width:
            return None
        out[f] = np.asarray(v, dtype=np.float64)
    return out


def _parents(joint_paths: list[str], source: str) -> list[int]:
    index = {j: k for k, j in enumerate(joint_paths)}
    parents = []
    for k, j in enumerate(joint_paths):
        parent = j.rsplit("/", 1)[0] if "/" in j else None
        p = index.get(parent, -1) if parent else -1
        if p >= k:
            raise FormatError(f"joint {j} comes before its parent {parent} (UsdSkel orders parents first)",
                              where=source)
        parents.append(p)
    return parents


def _joint_paths(motion: Motion) -> list[str]:
    from pxr import Tf

    tokens: list[str] = []
    used: set[str] = set()
    for j in motion.joints:
        token = Tf.MakeValidIdentifier(j.name)
        parent = tokens[j.parent] if j.parent >= 0 else ""
        path, k = f"{parent}/{token}" if parent else token, 1
        while path in used:
            k += 1
            path = f"{parent}/{token}_{k}" if parent else f"{token}_{k}"
        used.add(path)
        tokens.append(path)
    return tokens


def write_usd(motion: Motion, path: str | Path, start_time_code: float = 0.0,
              timecode: np.ndarray | None = None) -> None:
    """Write `motion` as one SkelRoot/Skeleton/SkelAnimation; .usda text, .usdc binary, .usdz
    package; `timecode`: each frame's timecode (s), as handsplice:timecode."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, UsdUtils, Vt

    path = Path(path)
    if any(motion.joints[k].parent >= k for k in range(len(motion.joints)) if motion.joints[k].parent >= 0):
        raise FormatError("joints must come after their parents to be written as UsdSkel", where=str(path))
    package = path.suffix.lower() == ".usdz"
    layer_path = path.with_name(path.stem + ".tmp.usdc") if package else path
    stage = Usd.Stage.CreateNew(str(layer_path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    fps = motion.fps
    stage.SetTimeCodesPerSecond(fps)
    stage.SetFramesPerSecond(fps)
    stage.SetStartTimeCode(start_time_code)
    stage.SetEndTimeCode(start_time_code + max(motion.n_frames - 1, 0))

    root_name = _prim_name(motion.name)
    root = UsdSkel.Root.Define(stage, f"/{root_name}")
    stage.SetDefaultPrim(root.GetPrim())
    skel = UsdSkel.Skeleton.Define(stage, f"/{root_name}/Skeleton")
    anim = UsdSkel.Animation.Define(stage, f"/{root_name}/Skeleton/Animation")
    joints = Vt.TokenArray(_joint_paths(motion))
    offsets = np.stack([j.offset for j in motion.joints])
    rest = [Gf.Matrix4d(1.0).SetTranslate(Gf.Vec3d(*o)) for o in offsets]
    world = rest_positions(motion)
    skel.CreateJointsAttr(joints)
    skel.CreateJointNamesAttr(Vt.TokenArray([j.name for j in motion.joints]))
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray(rest))
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray([Gf.Matrix4d(1.0).SetTranslate(Gf.Vec3d(*w)) for w in world]))
    prim = skel.GetPrim()
    prim.CreateAttribute("handsplice:channels", Sdf.ValueTypeNames.String).Set(
        json.dumps([j.channels for j in motion.joints]))
    prim.CreateAttribute("handsplice:endSites", Sdf.ValueTypeNames.String).Set(
        json.dumps([None if j.end_site is None else [float(v) for v in j.end_site] for j in motion.joints]))
    UsdSkel.BindingAPI.Apply(prim).CreateAnimationSourceRel().SetTargets([anim.GetPath()])

    anim.CreateJointsAttr(joints)
    rot = local_rotations(motion).astype(np.float32)
    trans = local_translations(motion).astype(np.float32)
    euler = motion.data[:, [c for j in motion.joints for c in rotation_columns(j)]].astype(np.float32)
    euler_attr = anim.GetPrim().CreateAttribute(_EULER, Sdf.ValueTypeNames.FloatArray)
    anim.CreateScalesAttr(Vt.Vec3hArray.FromNumpy(np.ones((len(motion.joints), 3), dtype=np.float16)))
    rot_attr, trans_attr = anim.CreateRotationsAttr(), anim.CreateTranslationsAttr()
    tc_attr = anim.GetPrim().CreateAttribute(TIMECODE, Sdf.ValueTypeNames.Double) if timecode is not None else None
    for f in range(motion.n_frames):
        t = Usd.TimeCode(start_time_code + f)
        rot_attr.Set(Vt.QuatfArray.FromNumpy(rot[f]), t)
        trans_attr.Set(Vt.Vec3fArray.FromNumpy(trans[f]), t)
        euler_attr.Set(Vt.FloatArray.FromNumpy(euler[f]), t)
        if tc_attr is not None:
            tc_attr.Set(float(timecode[f]), t)
    stage.GetRootLayer().Save()
    if package:
        try:
            if not UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(layer_path)), str(path)):
                raise FormatError("could not write the USDZ package", where=str(path))
        finally:
            layer_path.unlink(missing_ok=True)


def _prim_name(name: str) -> str:
    from pxr import Tf

    return Tf.MakeValidIdentifier(name or "clip")
