"""The curves of FBX written by handsplice are the BVH channels. Runs in the Blender child only
(it uses Blender's own FBX parser and encoder, io_scene_fbx).

Blender's exporter derives every node's local transform from float32 matrices, which errs by
~1e-5 of the clip's size (3e-5 cm on a 3 m walk) and always writes Euler XYZ. So once it has
written the file, each bone's Lcl Translation and Lcl Rotation curves are replaced by the
joint's channel values (one float32 rounding, what KeyValueFloat holds), its RotationOrder set
to the joint's Euler order (RotationActive on, as FBX SDK readers require), and its rest
translation set to the exact offset. Any FBX reader sees the same motion; ours reads the
curves back as the channels, when the file still has the structure written here."""

from __future__ import annotations

import array

import numpy as np

KTIME_PER_SECOND = 46186158000
FBX_ORDERS = ("XYZ", "XZY", "YZX", "YXZ", "ZXY", "ZYX")  # RotationOrder enum values 0..5
# node properties that must be absent or neutral for a node's curves to be its channels
_NEUTRAL = {b"PreRotation": 0.0, b"PostRotation": 0.0, b"RotationOffset": 0.0, b"RotationPivot": 0.0,
            b"ScalingOffset": 0.0, b"ScalingPivot": 0.0, b"GeometricTranslation": 0.0,
            b"GeometricRotation": 0.0, b"GeometricScaling": 1.0, b"Lcl Scaling": 1.0}


def fbx_order(channels: list[str]) -> str:
    """The FBX RotationOrder of a joint with these BVH channels: BVH 'Zrotation Xrotation
    Yrotation' is R = Rz Rx Ry, which turns about Y first, FBX's 'YXZ'. Axes a joint lacks
    come last in BVH order (they stay at zero; BVH never repeats a channel)."""
    axes = "".join(c[0] for c in channels if c in ("Xrotation", "Yrotation", "Zrotation"))
    return (axes + "".join(a for a in "XYZ" if a not in axes))[::-1]


class _Elem:
    __slots__ = ("id", "props", "types", "elems")

    def __init__(self, id, props, types, elems):
        self.id, self.props, self.types, self.elems = id, props, types, elems

    def child(self, name: bytes):
        return next((e for e in self.elems if e.id == name), None)


def _load(path):
    from io_scene_fbx import parse_fbx

    def conv(e):
        return _Elem(e.id, list(e.props), bytearray(e.props_type), [conv(c) for c in e.elems])

    root, version = parse_fbx.parse(str(path))
    return conv(root), version


_ADD = {b"B"[0]: "add_bool", b"C"[0]: "add_char", b"Z"[0]: "add_int8", b"Y"[0]: "add_int16",
        b"I"[0]: "add_int32", b"L"[0]: "add_int64", b"F"[0]: "add_float32", b"D"[0]: "add_float64",
        b"R"[0]: "add_bytes", b"S"[0]: "add_string", b"i"[0]: "add_int32_array", b"l"[0]: "add_int64_array",
        b"f"[0]: "add_float32_array", b"d"[0]: "add_float64_array", b"b"[0]: "add_bool_array",
        b"c"[0]: "add_byte_array"}


def _save(path, root: _Elem, version: int) -> None:
    from io_scene_fbx import encode_bin

    def conv(e):
        out = encode_bin.FBXElem(e.id)
        for value, kind in zip(e.props, e.types):
            getattr(out, _ADD[kind])(value)
        out.elems = [conv(c) for c in e.elems]
        return out

    encode_bin.write(str(path), conv(root), version)


class _Scene:
    """Objects by id, bone models by name, and each model's animated properties' curves."""

    def __init__(self, root: _Elem):
        objects = root.child(b"Objects")
        self.objects = {e.props[0]: e for e in (objects.elems if objects else []) if e.props}
        self.models = {}
        for e in self.objects.values():
            if e.id == b"Model" and len(e.props) > 2 and e.props[2] == b"LimbNode":
                self.models.setdefault(e.props[1].split(b"\x00\x01")[0].decode("utf-8", "replace"), e)
        self.nodes: dict[tuple[int, bytes], int] = {}  # (model id, b'Lcl Rotation') -> curve node id
        self.curves: dict[tuple[int, bytes], int] = {}  # (curve node id, b'd|X') -> curve id
        conns = root.child(b"Connections")
        for c in conns.elems if conns else []:
            if len(c.props) < 4 or c.props[0] != b"OP":
                continue
            src = self.objects.get(c.props[1])
            if src is not None and src.id == b"AnimationCurveNode":
                self.nodes[(c.props[2], c.props[3])] = c.props[1]
            elif src is not None and src.id == b"AnimationCurve":
                self.curves[(c.props[2], c.props[3])] = c.props[1]

    def curve(self, model: _Elem, prop: bytes, axis: int) -> _Elem | None:
        node = self.nodes.get((model.props[0], prop))
        cid = self.curves.get((node, b"d|" + b"XYZ"[axis:axis + 1])) if node is not None else None
        return self.objects.get(cid) if cid is not None else None


def _p70(elem: _Elem) -> dict[bytes, _Elem]:
    p70 = elem.child(b"Properties70")
    return {p.props[0]: p for p in (p70.elems if p70 else []) if p.id == b"P" and p.props}


def _set_p(elem: _Elem, name: bytes, values: list) -> None:
    """Set a Properties70 entry's values (doubles, or ints for enums and bools), adding enum or
    bool entries the exporter left at their template default."""
    p70 = elem.child(b"Properties70")
    existing = _p70(elem).get(name)
    head = existing.props[:4] if existing is not None else [name, b"enum" if name == b"RotationOrder" else b"bool",
                                                             b"", b""]
    types = bytearray(b"SSSS") + bytearray((b"D" if isinstance(v, float) else b"I")[0] for v in values)
    new = _Elem(b"P", head + values, types, [])
    if existing is not None:
        p70.elems[p70.elems.index(existing)] = new
    else:
        p70.elems.append(new)


def _nearest_keys(key_times: np.ndarray, ticks: np.ndarray) -> np.ndarray:
    if len(key_times) < 2:
        return np.zeros(len(ticks), dtype=int)
    i = np.clip(np.searchsorted(key_times, ticks), 1, len(key_times) - 1)
    return np.where(ticks - key_times[i - 1] <= key_times[i] - ticks, i - 1, i)


def write_exact(path, nodes: list[str], offsets: np.ndarray, trans: np.ndarray, euler: np.ndarray,
                orders: list[str]) -> None:
    """Rewrite the curves of the FBX Blender just exported at `path`: bone `nodes[k]` gets rest
    translation `offsets[k]`, curves `trans[:, k]` and `euler[:, k]` (degrees about X, Y, Z) and
    RotationOrder `orders[k]` (FBX's letters: 'YXZ' turns about Y first)."""
    root, version = _load(path)
    scene = _Scene(root)
    n_frames = trans.shape[0]
    for k, name in enumerate(nodes):
        model = scene.models[name]
        _set_p(model, b"Lcl Translation", [float(v) for v in offsets[k]])
        _set_p(model, b"Lcl Rotation", [0.0, 0.0, 0.0])
        _set_p(model, b"RotationOrder", [FBX_ORDERS.index(orders[k])])
        _set_p(model, b"RotationActive", [1])
        _set_p(model, b"Lcl Scaling", [1.0, 1.0, 1.0])  # the exporter's decomposition leaves 1 - 6e-8
        ones = np.ones((n_frames, 3))
        for prop, values in ((b"Lcl Translation", trans[:, k]), (b"Lcl Rotation", euler[:, k]), (b"Lcl Scaling", ones)):
            node = scene.objects[scene.nodes[(model.props[0], prop)]]
            for axis in range(3):
                curve = scene.curve(model, prop, axis)
                key_values = curve.child(b"KeyValueFloat")
                if len(key_values.props[0]) != n_frames:
                    raise ValueError(f"Blender wrote {len(key_values.props[0])} keys for {name}, not {n_frames}")
                key_values.props[0] = array.array("f", values[:, axis].astype(np.float32).tobytes())
                default = curve.child(b"Default")
                if default is not None:
                    default.props[0] = float(values[0, axis])
            for axis, p in enumerate((b"d|X", b"d|Y", b"d|Z")):
                if p in _p70(node):
                    _set_p(node, p, [float(values[0, axis])])
    _save(path, root, version)


def read_exact(path, nodes: list[str], orders: list[str], times: np.ndarray) -> dict | None:
    """The channels of an FBX written by write_exact, at `times` (seconds): per bone the rest
    translation (J, 3), the translation and Euler curves (F, J, 3). None when the file no longer
    has that structure (another tool re-saved it with pivots, pre-rotations, other orders or
    keys off the frames): Blender's importer reads it then."""
    root, _ = _load(path)
    scene = _Scene(root)
    ticks = np.round(np.asarray(times, dtype=np.float64) * KTIME_PER_SECOND)
    tick_tol = 0.01 * KTIME_PER_SECOND * (np.diff(times).min() if len(times) > 1 else 1.0)
    out = {k: np.zeros((len(nodes), 3)) if k == "offsets" else np.zeros((len(times), len(nodes), 3))
           for k in ("offsets", "trans", "euler")}
    for k, name in enumerate(nodes):
        model = scene.models.get(name)
        if model is None:
            return None
        p = _p70(model)
        active = p.get(b"RotationActive")
        order = p.get(b"RotationOrder")
        if not (active and active.props[4]) or not order or order.props[4] != FBX_ORDERS.index(orders[k]):
            return None
        for prop, neutral in _NEUTRAL.items():
            if prop in p and any(abs(float(v) - neutral) > 1e-6 for v in p[prop].props[4:7]):
                return None
        scales = [scene.curve(model, b"Lcl Scaling", axis) for axis in range(3)]
        if any(c is not None and np.abs(np.asarray(c.child(b"KeyValueFloat").props[0]) - 1.0).max(initial=0.0) > 1e-6
               for c in scales):
            return None
        if b"Lcl Translation" not in p:
            return None
        out["offsets"][k] = [float(v) for v in p[b"Lcl Translation"].props[4:7]]
        for prop, key in ((b"Lcl Translation", "trans"), (b"Lcl Rotation", "euler")):
            default = [float(v) for v in p[prop].props[4:7]] if prop in p else [0.0, 0.0, 0.0]
            for axis in range(3):
                curve = scene.curve(model, prop, axis)
                if curve is None:
                    out[key][:, k, axis] = default[axis]
                    continue
                key_times = np.asarray(curve.child(b"KeyTime").props[0], dtype=np.float64)
                values = np.asarray(curve.child(b"KeyValueFloat").props[0], dtype=np.float64)
                at = _nearest_keys(key_times, ticks)
                if len(key_times) == 0 or np.abs(key_times[at] - ticks).max() > tick_tol:
                    return None
                out[key][:, k, axis] = values[at]
    return out
