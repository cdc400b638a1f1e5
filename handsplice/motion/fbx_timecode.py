"""Per-frame timecode on an FBX skeleton's root: read it, and write it into a file we made.

Capture tools and engines put SMPTE timecode on the root bone as animated custom properties
TCHour, TCMinute, TCSecond, TCFrame (optionally TCSubframe and TCRate): the convention Unreal's
importer reads as timecode bone attributes. Blender's importer and exporter carry no animated
custom property (only transforms, shape keys, camera lens), so both directions are done here on
the binary node tree, without Blender: reading with fbx_scan's bounded reader, writing by
adding the curves to the FBX Blender wrote. A frame's timecode, in seconds, is
H*3600 + M*60 + S + (F + subframe) / rate, with the rate TCRate, else the file's rate rounded
(drop-frame labels are not decoded: a 29.97 DF take is read as 30 nominal frames a second)."""

from __future__ import annotations

import io
import struct
from pathlib import Path

import numpy as np

from handsplice.motion.fbx_scan import KTIME_PER_SECOND, FbxTake, _Node, _object_name, _Reader, top_nodes

FIELDS = ("TCHour", "TCMinute", "TCSecond", "TCFrame", "TCSubframe", "TCRate")
_SCALE = {"TCHour": 3600.0, "TCMinute": 60.0, "TCSecond": 1.0}
_MAX_KEYS = 10_000_000


# ---------------------------------------------------------------- reading


def _descend(name: str, depth: int) -> bool:
    if depth == 0:
        return name in ("Objects", "Connections")
    if depth == 1:
        return name in ("Model", "AnimationCurveNode", "AnimationCurve", "AnimationLayer", "AnimationStack", "C")
    return name in ("Properties70", "P", "KeyTime", "KeyValueFloat")


def read_timecode(path: str | Path, take: FbxTake | None, times: np.ndarray, fps: float) -> np.ndarray | None:
    """Each frame's timecode (s) at the take's frame `times` (s), from the root-most model that
    carries animated TC properties in that take; None where no model does."""
    top = {n.name: n for n in top_nodes(Path(path), _descend, _MAX_KEYS)[1]}
    objects, conns = top.get("Objects"), top.get("Connections")
    if objects is None or conns is None:
        return None
    nodes = {o.props[0]: o for o in objects.children if o.props and isinstance(o.props[0], int)}
    parent_of, prop_links, owners = {}, {}, {}
    for c in conns.children:
        if c.name != "C" or len(c.props) < 3:
            continue
        kind, child, parent = c.props[:3]
        if kind == "OO":
            parent_of.setdefault(child, []).append(parent)
        elif kind == "OP" and len(c.props) > 3:
            prop_links.setdefault(child, []).append((parent, c.props[3]))
    wanted_stack = take.name if take is not None else None

    def in_take(curve_node: int) -> bool:
        for layer in parent_of.get(curve_node, []):
            for stack in parent_of.get(layer, []):
                s = nodes.get(stack)
                if s is not None and s.name == "AnimationStack" and \
                        (wanted_stack is None or _object_name(s.props) == wanted_stack):
                    return True
        return False

    curves_of = {}  # curve node -> its curve (the one property channel)
    for curve, links in prop_links.items():
        if curve in nodes and nodes[curve].name == "AnimationCurve":
            for cnode, _ in links:
                curves_of.setdefault(cnode, curve)
    for cnode, links in prop_links.items():
        n = nodes.get(cnode)
        if n is None or n.name != "AnimationCurveNode" or cnode not in curves_of or not in_take(cnode):
            continue
        for model, prop in links:
            if prop in FIELDS and model in nodes and nodes[model].name == "Model":
                owners.setdefault(model, {})[prop] = nodes[curves_of[cnode]]
    owners = {m: f for m, f in owners.items() if "TCFrame" in f or "TCSecond" in f}
    if not owners:
        return None

    def depth(m):
        d, seen = 0, {m}
        while True:
            up = [p for p in parent_of.get(m, []) if p in nodes and nodes[p].name == "Model" and p not in seen]
            if not up:
                return d
            m, d = up[0], d + 1
            seen.add(m)

    model = min(owners, key=depth)
    static = _static_values(nodes[model])
    times = np.asarray(times, dtype=np.float64)
    values = {}
    for name in FIELDS:
        curve = owners[model].get(name)
        values[name] = _evaluate(curve, times, fps) if curve is not None else np.full(len(times), static.get(name, 0.0))
    rate = values["TCRate"] if "TCRate" in owners[model] or "TCRate" in static else np.full(len(times), round(fps))
    rate = np.where(rate > 0, rate, round(fps))
    seconds = sum(values[k] * _SCALE[k] for k in _SCALE)
    return seconds + (values["TCFrame"] + values["TCSubframe"]) / rate


def _static_values(model: _Node) -> dict[str, float]:
    p70 = model.child("Properties70")
    out = {}
    for p in p70.children if p70 else []:
        if p.props and p.props[0] in FIELDS and len(p.props) > 4 and isinstance(p.props[4], (int, float)):
            out[p.props[0]] = float(p.props[4])
    return out


def _evaluate(curve: _Node, times: np.ndarray, fps: float) -> np.ndarray:
    """A timecode component at `times`: the last key at or before each (the components step
    from frame to frame), within half a frame so a key's float time cannot miss its frame."""
    key_t, key_v = curve.child("KeyTime"), curve.child("KeyValueFloat")
    if key_t is None or key_v is None or key_t.props[0] is None or not len(key_t.props[0]):
        return np.zeros(len(times))
    t = np.asarray(key_t.props[0], dtype=np.float64) / KTIME_PER_SECOND
    v = np.asarray(key_v.props[0], dtype=np.float64)
    k = np.searchsorted(t, times + 0.5 / fps, side="right") - 1
    return v[np.clip(k, 0, len(v) - 1)]


# ---------------------------------------------------------------- writing


class _Raw:
    """A node kept as it was read (props undecoded), so the tree writes back byte for byte."""

    __slots__ = ("name", "n_props", "props", "children", "sentinel")

    def __init__(self, name: bytes, n_props: int, props: bytes, children: list, sentinel: bool):
        self.name, self.n_props, self.props, self.children, self.sentinel = name, n_props, props, children, sentinel

    def decoded(self) -> list:
        r = _Reader(io.BytesIO(self.props), len(self.props), "fbx")
        return [r.prop() for _ in range(self.n_props)]

    def child(self, name: bytes):
        return next((c for c in self.children if c.name == name), None)


def _read_raw(f, wide: bool):
    """One node record as it is (None for the null record that ends a list)."""
    head = f.read(25 if wide else 13)
    end, n_props, props_len = struct.unpack("<QQQ" if wide else "<III", head[:-1])
    if end == 0:
        return None
    name = f.read(head[-1])
    props = f.read(props_len)
    children, sentinel = [], False
    while f.tell() < end:
        child = _read_raw(f, wide)
        if child is None:
            sentinel = True
            break
        children.append(child)
    f.seek(end)
    return _Raw(name, n_props, props, children, sentinel)


def _write_raw(out: bytearray, node: _Raw, wide: bool) -> None:
    head_len = 25 if wide else 13
    start = len(out)
    out += b"\0" * (head_len - 1) + bytes([len(node.name)]) + node.name + node.props
    for c in node.children:
        _write_raw(out, c, wide)
    if node.sentinel or node.children:
        out += b"\0" * head_len
    struct.pack_into("<QQQ" if wide else "<III", out, start, len(out), node.n_props, len(node.props))


def _props(*values) -> tuple[int, bytes]:
    """Encode scalar, string and array properties (arrays uncompressed)."""
    out = bytearray()
    for v in values:
        if isinstance(v, str):
            b = v.encode("utf-8")
            out += b"S" + struct.pack("<I", len(b)) + b
        elif isinstance(v, bool):
            out += b"C" + struct.pack("<?", v)
        elif isinstance(v, tuple) and v[0] == "I":
            out += b"I" + struct.pack("<i", v[1])
        elif isinstance(v, int):
            out += b"L" + struct.pack("<q", v)
        elif isinstance(v, float):
            out += b"D" + struct.pack("<d", v)
        else:
            a = np.asarray(v)
            code = {np.dtype("int64"): b"l", np.dtype("float32"): b"f", np.dtype("int32"): b"i"}[a.dtype]
            data = a.astype(a.dtype.newbyteorder("<")).tobytes()
            out += code + struct.pack("<III", len(a), 0, len(data)) + data
    return len(values), bytes(out)


def _node(name: str, *props, children=(), sentinel=False) -> _Raw:
    n, raw = _props(*props)
    return _Raw(name.encode(), n, raw, list(children), sentinel)


def components(timecode: np.ndarray, fps: float) -> dict[str, np.ndarray]:
    """Seconds of timecode -> TCHour, TCMinute, TCSecond, TCFrame, TCSubframe at the nominal rate."""
    rate = round(fps)
    frames_total = np.asarray(timecode, dtype=np.float64) * rate
    whole = np.floor(frames_total + 1e-6)
    sub = np.clip(frames_total - whole, 0.0, None)
    frame = np.mod(whole, rate)
    secs = np.floor_divide(whole, rate)
    return {"TCHour": np.floor_divide(secs, 3600), "TCMinute": np.mod(np.floor_divide(secs, 60), 60),
            "TCSecond": np.mod(secs, 60), "TCFrame": frame, "TCSubframe": np.round(sub, 6),
            "TCRate": np.full(len(frames_total), float(rate))}


def write_timecode(path: str | Path, timecode: np.ndarray, fps: float) -> None:
    """Add per-frame TC properties to the root bone of an FBX this package wrote (one take),
    keyed at the take's frames."""
    path = Path(path)
    data = path.read_bytes()
    version = struct.unpack("<I", data[23:27])[0]
    wide = version >= 7500
    f = io.BytesIO(data)
    f.seek(27)
    top = []
    while True:
        node = _read_raw(f, wide)
        if node is None:
            break
        top.append(node)
    sections = {n.name: n for n in top}
    objects, conns = sections[b"Objects"], sections[b"Connections"]
    decoded = [(o, o.decoded()) for o in objects.children]
    bones = {p[0] for o, p in decoded if o.name == b"Model" and len(p) > 2 and p[2] == "LimbNode"}
    links = [c.decoded() for c in conns.children if c.name == b"C"]
    children = {c[1] for c in links if c[0] == "OO" and c[1] in bones and c[2] in bones}
    model_id = min(bones - children)  # the bone no bone is the parent of (one skeleton)
    layer_id = next(p[0] for o, p in decoded if o.name == b"AnimationLayer")
    stack_p70 = next(o for o in objects.children if o.name == b"AnimationStack").child(b"Properties70")
    stack_props = {p[0]: p for p in (c.decoded() for c in (stack_p70.children if stack_p70 else []))}
    start = stack_props.get("LocalStart", [0] * 5)[4]  # absent: the template's default, 0
    keys = start + np.round(np.arange(len(timecode)) / fps * KTIME_PER_SECOND).astype(np.int64)
    used = {p[0] for _, p in decoded if p and isinstance(p[0], int)}
    next_id = max(used, default=0) + 1
    model = next(o for o, p in decoded if o.name == b"Model" and p[0] == model_id)
    p70 = model.child(b"Properties70")
    if p70 is None:
        p70 = _node("Properties70")
        model.children.insert(0, p70)
    comps = components(timecode, fps)
    for name, values in comps.items():
        node_id, curve_id = next_id, next_id + 1
        next_id += 2
        p70.children.append(_node("P", name, "Number", "", "A+U", float(values[0])))
        objects.children.append(_node("AnimationCurveNode", node_id, name + "\x00\x01AnimCurveNode", "", children=[
            _node("Properties70", children=[_node("P", "d|" + name, "Number", "", "A", float(values[0]))])]))
        objects.children.append(_node("AnimationCurve", curve_id, "\x00\x01AnimCurve", "", children=[
            _node("Default", float(values[0])), _node("KeyVer", ("I", 4009)),
            _node("KeyTime", keys), _node("KeyValueFloat", values.astype(np.float32)),
            _node("KeyAttrFlags", np.array([2], np.int32)),  # constant interpolation: a label steps
            _node("KeyAttrDataFloat", np.zeros(4, np.float32)),
            _node("KeyAttrRefCount", np.array([len(keys)], np.int32))]))
        conns.children += [_node("C", "OO", node_id, layer_id), _node("C", "OP", node_id, model_id, name),
                           _node("C", "OP", curve_id, node_id, "d|" + name)]
    _count_objects(sections.get(b"Definitions"), len(comps))
    out = bytearray(data[:27])
    for n in top:
        _write_raw(out, n, wide)
    out += b"\0" * (25 if wide else 13)
    out += b"\xfa\xbc\xab\x09\xd0\xc8\xd4\x66\xb1\x76\xfb\x83\x1c\xf7\x26\x7e" + b"\0" * 4
    pad = ((len(out) + 15) & ~15) - len(out)
    out += b"\0" * (pad or 16) + struct.pack("<I", version) + b"\0" * 120
    out += b"\xf8\x5a\x8c\x6a\xde\xf5\xd9\x7e\xec\xe9\x0c\xe3\x75\x8f\x29\x0b"
    path.write_bytes(bytes(out))


def _count_objects(definitions: _Raw | None, added: int) -> None:
    """Keep the Definitions' object counts true: each component adds a curve node and a curve."""
    if definitions is None:
        return
    for c in definitions.children:
        if c.name == b"Count":
            c.n_props, c.props = _props(("I", c.decoded()[0] + 2 * added))
        elif c.name == b"ObjectType" and c.decoded()[0] in ("AnimationCurveNode", "AnimationCurve"):
            count = c.child(b"Count")
            if count is not None:
                count.n_props, count.props = _props(("I", count.decoded()[0] + added))
