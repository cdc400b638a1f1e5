"""One door for every motion format: recognise a file by its first bytes (never by its name),
list and choose its takes, read it into the Motion model, and write a Motion in the format an
output name or option asks for.

Formats: BVH; FBX binary (Blender's importer; ASCII FBX is recognised and refused with a
reason); USD as usda, usdc or usdz (UsdSkel). Takes: an FBX's animation stacks, a USD stage's
SkelAnimations; a BVH is one take. A take is chosen by exact name, else by a unique
case-insensitive suffix ('Idle' for 'Human Armature|Idle'); a file with one take needs no
choice; several and no choice is refused with the names listed. An FBX with several armatures
(skeletons) reads the one the take animates; when the take animates several (or none) an
armature is chosen by name as a take is."""

from __future__ import annotations

import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from handsplice.errors import ArmatureError, FormatError, TakeError
from handsplice.motion.skeleton import Joint, Motion, joint_depths

FORMATS = ("bvh", "fbx", "usd", "usda", "usdz")  # output formats; 'usd' is binary usdc
EXTENSIONS = {".bvh": "bvh", ".fbx": "fbx", ".usd": "usd", ".usdc": "usd", ".usda": "usda", ".usdz": "usdz"}
SUFFIX = {"bvh": ".bvh", "fbx": ".fbx", "usd": ".usd", "usda": ".usda", "usdz": ".usdz"}
MEDIA_TYPES = {"bvh": "application/octet-stream", "fbx": "application/octet-stream",
               "usd": "model/vnd.usd", "usda": "model/vnd.usda", "usdz": "model/vnd.usdz+zip"}
_SNIFF = 4096


@dataclass
class Take:
    name: str
    start_s: float  # the take's start time (a timecode when the capture tool wrote one)
    stop_s: float


@dataclass
class Header:
    """What a cheap look at a file gives: the skeleton (no motion), frame count and rate of the
    chosen take, and the takes. Feeds the submission check and the limits' summary."""

    format: str  # 'bvh' | 'fbx' | 'usd' | 'usda' | 'usdz' (the file's own kind)
    joints: list[Joint]
    n_frames: int
    frame_time: float
    depth: int
    header_bytes: int
    takes: list[Take] = field(default_factory=list)
    take: Take | None = None

    def skeleton(self, name: str = "clip") -> Motion:
        n_channels = sum(len(j.channels) for j in self.joints)
        return Motion(self.joints, self.frame_time, np.zeros((0, n_channels)), name)


@dataclass
class Clip:
    motion: Motion
    format: str
    take: Take | None = None
    takes: list[Take] = field(default_factory=list)
    timecode: np.ndarray | None = None  # each frame's timecode (s), where the file has one per frame

    @property
    def start_s(self) -> float | None:
        """The take's start time, when the format carries one (FBX takes, USD time codes)."""
        return self.take.start_s if self.take is not None and self.format != "bvh" else None


# ---------------------------------------------------------------- recognising


def detect(path: str | Path) -> str:
    """'bvh' | 'fbx' | 'usd' (usdc) | 'usda' | 'usdz', from the first bytes. Anything else is
    handed to the BVH parser, whose error names the line at fault (code bvh_invalid)."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(_SNIFF)
    except OSError as e:
        raise FormatError(f"cannot read the file: {e.strerror}", where=str(path)) from None
    if head.startswith(b"Kaydara FBX Binary"):
        return "fbx"
    if head.startswith(b"PXR-USDC"):
        return "usd"
    if head.startswith(b"#usda"):
        return "usda"
    if head.startswith(b"PK\x03\x04"):
        return _usdz_or_refuse(path)
    text = head.decode("latin-1")
    if text.lstrip("\ufeff\xef\xbb\xbf \t\r\n").startswith("; FBX") or "FBXHeaderExtension:" in text:
        raise FormatError("ASCII FBX is not supported: export the take as binary FBX", code="format_unsupported",
                          where=str(path))
    return "bvh"  # BVH, or nothing handsplice reads: the BVH parser says where and why


def _usdz_or_refuse(path: Path) -> str:
    try:
        with zipfile.ZipFile(path) as z:
            first = z.infolist()[0].filename if z.infolist() else ""
    except (zipfile.BadZipFile, OSError):
        first = ""
    if first.lower().endswith((".usd", ".usda", ".usdc")):
        return "usdz"
    raise FormatError("a zip archive that is not a USDZ package (its first file must be a USD layer)",
                      code="format_unknown", where=str(path))


def format_for_path(path: str | Path) -> str:
    """The output format an output file name asks for, from its extension."""
    suffix = Path(path).suffix.lower()
    if suffix not in EXTENSIONS:
        raise FormatError(f"cannot tell the output format from {suffix or 'no extension'!r}: "
                          f"use one of {', '.join(EXTENSIONS)}", code="format_unknown", where=str(path))
    return EXTENSIONS[suffix]


def output_format(requested: str | None, body_format: str) -> str:
    """The output format: the one asked for, else the body's own."""
    return requested or body_format


def result_name(stem: str, fmt: str) -> str:
    return f"{stem}_spliced{SUFFIX[fmt]}"


def media_type(filename: str) -> str:
    """Content-Type of a result file, from the extension its format gave it."""
    return MEDIA_TYPES.get(EXTENSIONS.get(Path(filename).suffix.lower(), "bvh"), "application/octet-stream")


# ---------------------------------------------------------------- takes


def choose_take(takes: list[Take], wanted: str | None, where: str) -> Take | None:
    return _choose(takes, wanted, where, "take", TakeError)


def choose_armature(armatures: list, take: str | None, wanted: str | None, where: str):
    """The FBX armature (fbx_scan.FbxArmature) to read: the one asked for (as a take is chosen),
    else the only one, else the only one `take` animates. Several and no way to tell is refused
    with their names (code armature_required), never settled by size."""
    if wanted is not None:
        return _choose(armatures, wanted, where, "armature", ArmatureError)
    if len(armatures) <= 1:
        return armatures[0] if armatures else None
    animated = [a for a in armatures if take is not None and take in a.takes]
    if len(animated) == 1:
        return animated[0]
    pool = animated or armatures
    raise ArmatureError(f"the file has {len(pool)} {'armatures the take animates' if animated else 'armatures'} "
                        f"({', '.join(repr(a.name) for a in pool)}); choose one (--body-armature / --hand-armature, "
                        "options body_armature / hand_armature)", where=where)


def _choose(items: list, wanted: str | None, where: str, kind: str, error):
    """By exact name, else by a unique case-insensitive suffix; one item needs no choice."""
    names = [t.name for t in items]
    listed = ", ".join(repr(n) for n in names)
    if wanted is None:
        if len(items) <= 1:
            return items[0] if items else None
        raise error(f"the file has {len(items)} {kind}s; choose one ({listed})", code=f"{kind}_required", where=where)
    exact = [t for t in items if t.name == wanted]
    if exact:
        return exact[0]
    suffix = [t for t in items if t.name.lower().endswith(wanted.lower())]
    if len(suffix) == 1:
        return suffix[0]
    if suffix:
        raise error(f"{kind} {wanted!r} matches {len(suffix)} {kind}s ({', '.join(repr(t.name) for t in suffix)}); "
                    "give more of the name", code=f"{kind}_ambiguous", where=where)
    raise error(f"no {kind} {wanted!r}; the file has {listed or 'none'}", code=f"{kind}_not_found", where=where)


# ---------------------------------------------------------------- headers (cheap)


def check_header(path: str | Path, take: str | None = None, where: str | None = None,
                 armature: str | None = None) -> Header:
    """The file's skeleton, takes and the chosen take's frames and rate, read cheaply (no motion,
    no Blender). Raises FormatError / TakeError / ArmatureError / BVHError naming the file.
    `armature`: an FBX's skeleton, when the take does not tell (other formats have one)."""
    path = Path(path)
    where = where or str(path)
    fmt = detect(path)
    if fmt == "bvh":
        from handsplice.motion.bvh import read_bvh_header

        h = read_bvh_header(path)
        return Header("bvh", h.joints, h.n_frames, h.frame_time, _depth(h.joints), _bvh_header_bytes(path))
    if fmt == "fbx":
        return _fbx_header(path, take, where, armature)
    return _usd_header(path, fmt, take, where)


def _depth(joints: list[Joint]) -> int:
    """Joints on the longest root-to-leaf chain (as handsplice.limits counts them)."""
    return max(joint_depths([j.parent for j in joints]), default=-1) + 1


def _bvh_header_bytes(path: Path) -> int:
    with open(path, "rb") as f:
        head = f.read(1 << 22)
    k = head.upper().find(b"MOTION")
    return k if k >= 0 else len(head)


def _fbx_header(path: Path, take: str | None, where: str, armature: str | None) -> Header:
    from handsplice.motion.fbx_scan import scan_fbx

    info = scan_fbx(path)
    takes = [Take(t.name, t.start, t.stop) for t in info.takes]
    chosen = choose_take(takes, take, where)
    arm = choose_armature(info.armatures, chosen.name if chosen else None, armature, where)
    fps = info.fps or 30.0
    n = int(round((chosen.stop_s - chosen.start_s) * fps)) + 1 if chosen else 1
    ids = arm.bones if arm is not None else list(info.bones)
    index = {b: k for k, b in enumerate(ids)}
    joints = []
    for k, b in enumerate(ids):
        parent = index.get(info.parents.get(b), -1)
        joints.append(Joint(info.bones[b], parent, np.zeros(3), ["Xposition", "Yposition", "Zposition",
                            "Zrotation", "Xrotation", "Yrotation"], None, 6 * k))
    if not joints:
        raise FormatError("the FBX has no skeleton (no LimbNode bones)", where=where)
    return Header("fbx", _parents_first(joints), max(n, 1), 1.0 / fps, info.depth_of(ids), info.header_bytes, takes,
                  chosen)


def _parents_first(joints: list[Joint]) -> list[Joint]:
    """FBX lists objects in any order; the model wants parents before children."""
    order: list[int] = []
    children: dict[int, list[int]] = {}
    for k, j in enumerate(joints):
        children.setdefault(j.parent if 0 <= j.parent < len(joints) else -1, []).append(k)
    stack = children.get(-1, [])[::-1]
    while stack:
        k = stack.pop()
        order.append(k)
        stack.extend(children.get(k, [])[::-1])
    new = {old: i for i, old in enumerate(order)}
    out = []
    for i, old in enumerate(order):
        j = joints[old]
        out.append(Joint(j.name, new.get(j.parent, -1), j.offset, j.channels, None, 6 * i))
    return out


def _usd_header(path: Path, fmt: str, take: str | None, where: str) -> Header:
    from handsplice.motion import usd

    found = usd.usd_takes(path)
    takes = [Take(t.name, t.start / t.fps, t.end / t.fps) for t in found]
    chosen = choose_take(takes, take, where)
    if chosen is None:
        raise FormatError("the stage has no SkelAnimation", where=where)
    info = found[takes.index(chosen)]
    names, parents = usd.skeleton_joints(path, info.name)
    joints = [Joint(n, p, np.zeros(3), ["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation",
                                        "Yrotation"], None, 6 * k) for k, (n, p) in enumerate(zip(names, parents))]
    return Header(fmt, joints, int(round(info.end - info.start)) + 1, 1.0 / info.fps, _depth(joints),
                  path.stat().st_size if fmt == "usda" else 0, takes, chosen)


# ---------------------------------------------------------------- reading and writing


def read_clips(requests: list[tuple]) -> list[Clip]:
    """Read (path, take, where[, armature]) requests; FBX files share one Blender process."""
    from handsplice.motion import fbx

    clips: list[Clip | None] = [None] * len(requests)
    fbx_jobs = []
    for k, (path, take, where, *rest) in enumerate(requests):
        path = Path(path)
        fmt = detect(path)
        if fmt == "bvh":
            from handsplice.motion.bvh import read_bvh

            clips[k] = Clip(read_bvh(path), "bvh")
        elif fmt == "fbx":
            from handsplice.motion.fbx_scan import scan_fbx

            info = scan_fbx(path)
            takes = [Take(t.name, t.start, t.stop) for t in info.takes]
            chosen = choose_take(takes, take, where)
            raw = info.takes[takes.index(chosen)] if chosen else None
            arm = choose_armature(info.armatures, chosen.name if chosen else None, rest[0] if rest else None, where)
            fbx_jobs.append((k, fbx.ReadRequest(path, raw, info, armature=arm), takes, chosen))
        else:
            from handsplice.motion import usd

            found = usd.usd_takes(path)
            takes = [Take(t.name, t.start / t.fps, t.end / t.fps) for t in found]
            chosen = choose_take(takes, take, where)
            motion, info = usd.read_usd(path, chosen.name if chosen else None)
            clips[k] = Clip(motion, fmt, chosen, takes, _per_frame(info.timecode, motion))
    if fbx_jobs:
        from handsplice.motion.fbx_timecode import read_timecode

        motions = fbx.read_fbx_many([r for _, r, _, _ in fbx_jobs])
        for (k, request, takes, chosen), motion in zip(fbx_jobs, motions):
            fps = request.info.fps or 1.0 / motion.frame_time
            timecode = read_timecode(request.path, request.take, fbx.frame_times(request.take, fps), fps)
            clips[k] = Clip(motion, "fbx", chosen, takes, _per_frame(timecode, motion))
    return clips  # type: ignore[return-value]


def _per_frame(timecode: np.ndarray | None, motion: Motion) -> np.ndarray | None:
    """A per-frame timecode that has one value for each frame of the motion read, else none."""
    return timecode if timecode is not None and len(timecode) == motion.n_frames else None


def read_clip(path: str | Path, take: str | None = None, where: str | None = None,
              armature: str | None = None) -> Clip:
    return read_clips([(path, take, where or str(path), armature)])[0]


def write_motion(motion: Motion, path: str | Path, fmt: str | None = None, start_s: float | None = None,
                 timecode: np.ndarray | None = None) -> None:
    """Write `motion` as `fmt` (default: from the path's extension). `start_s`: the take's start
    time to carry; `timecode`: each frame's timecode (s) to carry on the root (FBX and USD; BVH
    has neither)."""
    fmt = fmt or format_for_path(path)
    if fmt == "bvh":
        from handsplice.motion.bvh import write_bvh

        write_bvh(motion, path)
    elif fmt == "fbx":
        from handsplice.motion.fbx import write_fbx

        write_fbx(motion, path, start_s=start_s)
        if timecode is not None:
            from handsplice.motion.fbx_timecode import write_timecode

            write_timecode(path, timecode, motion.fps)
    elif fmt in ("usd", "usda", "usdz"):
        from handsplice.motion.usd import write_usd

        target = Path(path)
        wanted = {"usd": (".usd", ".usdc"), "usda": (".usda",), "usdz": (".usdz",)}[fmt]
        if target.suffix.lower() not in wanted:  # pxr picks the layer kind from the extension
            raise FormatError(f"a {fmt} file needs the extension {wanted[0]}", where=str(path))
        write_usd(motion, target, start_time_code=(start_s or 0.0) * motion.fps, timecode=timecode)
    else:
        raise FormatError(f"unknown output format {fmt!r}: use one of {', '.join(FORMATS)}", code="format_unknown")
