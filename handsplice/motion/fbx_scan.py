"""A small reader of binary FBX's node tree: enough for takes, frame rate, start time, the
skeletons (armatures) and which takes animate them, without Blender and without reading any
array (mesh data is skipped by offset).

Bounded on hostile input: every node's end offset must lie inside its parent, depth and node
count are capped, and only the few top-level sections needed are descended into."""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from handsplice.errors import FormatError

MAGIC = b"Kaydara FBX Binary  \x00"
KTIME_PER_SECOND = 46186158000
_MAX_DEPTH = 32
_MAX_NODES = 2_000_000
# FBX TimeMode enum -> frames per second (0 = default, 14 = custom: CustomFrameRate)
_TIME_MODES = {1: 120.0, 2: 100.0, 3: 60.0, 4: 50.0, 5: 48.0, 6: 30.0, 7: 30.0, 8: 29.97, 9: 29.97,
               10: 25.0, 11: 24.0, 12: 1000.0, 13: 23.976, 15: 96.0, 16: 72.0, 17: 59.94, 18: 119.88}
_WANTED = {"GlobalSettings", "Objects", "Connections", "Takes"}
_ARRAYS = {b"f": "<f4", b"d": "<f8", b"l": "<i8", b"i": "<i4", b"b": "?"}
_SCALARS = {b"Y": ("<h", 2), b"C": ("<?", 1), b"I": ("<i", 4), b"F": ("<f", 4), b"D": ("<d", 8), b"L": ("<q", 8)}


@dataclass
class FbxTake:
    name: str
    start: float  # seconds (the take's local start: a timecode when the capture tool wrote one)
    stop: float


@dataclass
class FbxArmature:
    """One skeleton: the bones under one root node (named as Blender names its armature: after
    the bones' parent node, else 'Armature'), and the takes with curves on its bones."""

    name: str
    bones: list[int]  # LimbNode model ids
    roots: list[str]  # names of its top bones
    takes: set[str] = field(default_factory=set)


@dataclass
class FbxInfo:
    version: int
    fps: float | None
    unit_scale: float  # centimetres per file unit (GlobalSettings UnitScaleFactor)
    takes: list[FbxTake]
    bones: dict[int, str]  # LimbNode model id -> name
    parents: dict[int, int] = field(default_factory=dict)  # model id -> parent model id
    header_bytes: int = 0  # bytes of everything but the Objects arrays (what was actually read)
    armatures: list[FbxArmature] = field(default_factory=list)

    @property
    def depth(self) -> int:
        return self.depth_of(self.bones)

    def depth_of(self, bones) -> int:
        """Bones on the longest chain among `bones` (one armature's)."""
        deepest = 0
        for b in bones:
            d, p, seen = 1, self.parents.get(b), {b}
            while p in self.bones and p not in seen:
                seen.add(p)
                d, p = d + 1, self.parents.get(p)
            deepest = max(deepest, d)
        return deepest


class _Node:
    __slots__ = ("name", "props", "children")

    def __init__(self, name, props, children):
        self.name, self.props, self.children = name, props, children

    def child(self, name):
        return next((c for c in self.children if c.name == name), None)


class _Reader:
    arrays = 0  # decode array properties of up to this many elements (0: skip every array)

    def __init__(self, f, size: int, source: str):
        self.f, self.size, self.source = f, size, source
        self.nodes = 0
        self.read_bytes = 0

    def fail(self, why: str) -> FormatError:
        return FormatError(f"not a readable binary FBX: {why}", where=self.source)

    def read(self, n: int) -> bytes:
        b = self.f.read(n)
        if len(b) != n:
            raise self.fail("truncated")
        self.read_bytes += n
        return b

    def node(self, wide: bool, limit: int, depth: int, descend) -> _Node | None:
        """One node record at the current offset (None for the null record that ends a list)."""
        start = self.f.tell()
        head = self.read(25 if wide else 13)
        end, n_props, props_len = struct.unpack("<QQQ" if wide else "<III", head[:-1])
        name_len = head[-1]
        if end == 0 and n_props == 0 and props_len == 0 and name_len == 0:
            return None
        if not start < end <= limit or props_len > end - start:
            raise self.fail(f"a node at byte {start} ends outside its parent")
        self.nodes += 1
        if self.nodes > _MAX_NODES or depth > _MAX_DEPTH:
            raise self.fail("too many or too deeply nested nodes")
        name = self.read(name_len).decode("latin-1")
        props_start = self.f.tell()
        if not descend(name, depth):
            self.f.seek(end)
            return _Node(name, [], [])
        props = [self.prop() for _ in range(min(n_props, 64))]
        self.f.seek(props_start + props_len)
        children = []
        while self.f.tell() < end:
            child = self.node(wide, end, depth + 1, descend)
            if child is None:
                break
            children.append(child)
        self.f.seek(end)
        return _Node(name, props, children)

    def prop(self):
        kind = self.read(1)
        if kind in _SCALARS:
            fmt, n = _SCALARS[kind]
            return struct.unpack(fmt, self.read(n))[0]
        if kind in (b"S", b"R"):
            (n,) = struct.unpack("<I", self.read(4))
            if n > 1 << 20:
                raise self.fail("a string property is implausibly long")
            raw = self.read(n)
            return raw.decode("utf-8", errors="replace") if kind == b"S" else raw
        if kind in (b"f", b"d", b"l", b"i", b"b"):
            count, encoding, n = struct.unpack("<III", self.read(12))
            if not self.arrays or count > self.arrays:
                self.f.seek(n, 1)  # arrays are skipped unless asked for (fbx_timecode reads key arrays)
                return None
            raw = self.read(n)
            try:
                raw = zlib.decompress(raw) if encoding == 1 else raw
                return np.frombuffer(raw, dtype=_ARRAYS[kind], count=count)
            except (zlib.error, ValueError):
                raise self.fail("a corrupt array") from None
        raise self.fail(f"unknown property type {kind!r}")


def _descend(name: str, depth: int) -> bool:
    if depth == 0:
        return name in _WANTED
    if depth == 1:
        return name in ("Properties70", "Model", "AnimationStack", "C", "Take")
    return name in ("Properties70", "P", "LocalTime")


def scan_fbx(path: str | Path) -> FbxInfo:
    path = Path(path)
    version, top, read = top_nodes(path, _descend)
    if version is None:
        raise FormatError("not a binary FBX (ASCII FBX is not supported: re-export it as binary FBX)",
                          where=str(path))
    return _info(version, {n.name: n for n in top}, read)


def top_nodes(path: Path, descend, arrays: int = 0) -> tuple[int | None, list[_Node], int]:
    """(version, the top-level nodes `descend` keeps, bytes read) of a binary FBX; version None
    and no nodes when the file is not one. Arrays of up to `arrays` elements are decoded."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(27)
        if not head.startswith(MAGIC):
            return None, [], 0
        version = struct.unpack("<I", head[23:27])[0]
        r = _Reader(f, size, str(path))
        r.read_bytes, r.arrays = 27, arrays
        wide = version >= 7500
        top = []
        while f.tell() < size - (25 if wide else 13):
            node = r.node(wide, size, 0, descend)
            if node is None:
                break
            top.append(node)
    return version, top, r.read_bytes


def _properties70(node: _Node | None) -> dict[str, list]:
    out = {}
    p70 = node.child("Properties70") if node else None
    for p in p70.children if p70 else []:
        if p.name == "P" and p.props and isinstance(p.props[0], str):
            out[p.props[0]] = p.props[4:]
    return out


def _object_name(props) -> str:
    raw = props[1] if len(props) > 1 and isinstance(props[1], str) else ""
    return raw.split("\x00\x01")[0]


def _info(version: int, sections: dict[str, _Node], read_bytes: int) -> FbxInfo:
    settings = _properties70(sections.get("GlobalSettings"))
    mode = (settings.get("TimeMode") or [0])[0]
    fps = _TIME_MODES.get(mode)
    if mode == 14 or fps is None:
        custom = (settings.get("CustomFrameRate") or [None])[0]
        fps = float(custom) if isinstance(custom, (int, float)) and custom > 0 else fps
    unit = (settings.get("UnitScaleFactor") or [1.0])[0]
    bones, models, stacks, stack_ids = {}, {}, [], {}
    objects = sections.get("Objects")
    for obj in objects.children if objects else []:
        if obj.name == "Model" and len(obj.props) > 2:
            models[obj.props[0]] = _object_name(obj.props)
            if obj.props[2] == "LimbNode":
                bones[obj.props[0]] = _object_name(obj.props)
        elif obj.name == "AnimationStack" and obj.props:
            p = _properties70(obj)
            start = (p.get("LocalStart") or [0])[0]
            stop = (p.get("LocalStop") or [0])[0]
            stacks.append(FbxTake(_object_name(obj.props), start / KTIME_PER_SECOND, stop / KTIME_PER_SECOND))
            stack_ids[obj.props[0]] = stacks[-1].name
    parents, links, animated = {}, [], {}
    conns = sections.get("Connections")
    for c in conns.children if conns else []:
        if c.name != "C" or len(c.props) < 3:
            continue
        if c.props[0] == "OO" and c.props[1] in bones:
            # a bone is also the child of its skin clusters: the parent that is a bone wins
            if c.props[2] in bones or c.props[1] not in parents:
                parents[c.props[1]] = c.props[2]
        elif c.props[0] == "OO":
            links.append((c.props[1], c.props[2]))  # layer -> stack, curve node -> layer, ...
        elif c.props[0] == "OP" and c.props[2] in bones:
            animated.setdefault(c.props[1], set()).add(c.props[2])  # curve node -> bone
    takes = stacks or _takes_section(sections.get("Takes"))
    return FbxInfo(version, fps, float(unit) if isinstance(unit, (int, float)) else 1.0, takes, bones, parents,
                   read_bytes, _armatures(bones, models, parents, stack_ids, links, animated))


def _armatures(bones, models, parents, stack_ids, links, animated) -> list[FbxArmature]:
    """Bones grouped by the node above their top bone, with the stacks whose layers hold curve
    nodes on them (stack <- layer <- curve node -> bone)."""
    groups: dict[object, FbxArmature] = {}
    home = {}
    for b in bones:
        top, seen = b, {b}
        while parents.get(top) in bones and parents[top] not in seen:
            top = parents[top]
            seen.add(top)
        above = parents.get(top)
        key = above if above in models else None  # bones under the scene root share one armature
        arm = groups.setdefault(key, FbxArmature(models[key] if key is not None else "Armature", [], []))
        arm.bones.append(b)
        if top == b:
            arm.roots.append(bones[b])
        home[b] = arm
    layer_stack = {src: stack_ids[dst] for src, dst in links if dst in stack_ids}
    for node, layer in links:
        if layer in layer_stack:
            for b in animated.get(node, ()):
                home[b].takes.add(layer_stack[layer])
    return list(groups.values())


def _takes_section(node: _Node | None) -> list[FbxTake]:
    out = []
    for take in node.children if node else []:
        if take.name != "Take" or not take.props:
            continue
        local = take.child("LocalTime")
        start, stop = (local.props[:2] if local and len(local.props) >= 2 else (0, 0))
        out.append(FbxTake(str(take.props[0]), start / KTIME_PER_SECOND, stop / KTIME_PER_SECOND))
    return out
