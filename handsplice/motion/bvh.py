"""BVH reading and writing.

The HIERARCHY is small and parsed token by token in Python, so every error can name its line.
The MOTION block can be 100 MB: np.loadtxt's C parser reads and width-checks it in one pass, and
only when that fast path fails does a line-by-line Python scan run to say where and why."""

from __future__ import annotations

import io
import math
import re
import warnings
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from handsplice.errors import BVHError
from handsplice.motion.skeleton import POSITION_CHANNELS, ROTATION_CHANNELS, Joint, Motion

_CHANNELS = {c.upper(): c for c in POSITION_CHANNELS + ROTATION_CHANNELS}
_FRAMES = re.compile(r"^\s*frames\s*:?\s*(\S+)\s*$", re.IGNORECASE)
_FRAME_TIME = re.compile(r"^\s*frame\s*time\s*:?\s*(\S+)\s*$", re.IGNORECASE)
_MAX_INDENT = 32  # tabs; deeper joints are not indented further (a 10,000-deep chain stays small)
_NUM = "%.10g"  # exact for the 6-7 digits files carry; <=5e-7 absolute error below 1e4


class BVHWarning(UserWarning):
    """The file is usable but not what it declares (e.g. more rows than `Frames:`)."""


@dataclass
class BVHHeader:
    joints: list[Joint]
    frame_time: float
    n_frames: int  # as declared by `Frames:`
    n_channels: int


# ---------------------------------------------------------------- reading


def parse_bvh(text: str, source: str = "<bvh>") -> Motion:
    return _read(io.BytesIO(text.encode("utf-8")), source, Path(source).stem if source != "<bvh>" else "clip")


def read_bvh(path: str | Path) -> Motion:
    path = Path(path)
    with open(path, "rb") as f:
        return _read(f, str(path), path.stem)


def _read(f, source: str, name: str) -> Motion:
    header, first_line, end = _read_header(f, source)
    f.seek(end)
    data = _parse_rows(f.read(), header, first_line, source)
    return Motion(header.joints, header.frame_time, data, name=name)


def read_bvh_header(path: str | Path, max_bytes: int | None = None) -> BVHHeader:
    """HIERARCHY and Frames/Frame Time only: reads the start of the file, never the rows."""
    with open(path, "rb") as f:
        return _read_header(f, str(path), max_bytes)[0]


class HeaderTooLong(BVHError):
    """No end of the header (MOTION, Frames:, Frame Time:) within the first `max_bytes` bytes,
    and what came before is a valid start of a hierarchy."""


class TooManyJoints(BVHError):
    """The hierarchy declares more than `max_joints` joints: parsing stopped there, so a header
    of 100,000 joints costs no more to refuse than one just over the limit."""


_BOM = b"\xef\xbb\xbf"


def _read_header(f, source: str, max_bytes: int | None = None,
                 max_joints: int | None = None) -> tuple[BVHHeader, int, int]:
    """-> header, line number of the first data row, byte offset of the rows. Reads growing
    chunks until the header's end is in view, at most `max_bytes` (None: no cap). A UTF-8 BOM
    is skipped. More than `max_joints` joints: TooManyJoints."""
    buf = b""
    motion_end, scan_from = None, 0
    while True:
        want = max(1 << 16, len(buf))
        if max_bytes is not None:
            want = min(want, max_bytes + 1 - len(buf))
        chunk = f.read(want) if want > 0 else b""
        buf += chunk
        capped = max_bytes is not None and len(buf) > max_bytes
        if motion_end is None:
            motion_end, scan_from = _motion_line(buf, scan_from, eof=not chunk)
        end = _header_end(buf, not chunk, motion_end)
        if end is not None or not chunk or capped:
            break
    if end is None and capped:  # stopped at the cap, not at the end of the file
        _first_error(_decoded(buf[:_PROBE_BYTES]), source)
        raise HeaderTooLong(f"no end of the header (MOTION, Frames:, Frame Time:) in the first {max_bytes} bytes",
                            source=source)
    head = buf if end is None else buf[:end]
    text = _decoded(head)
    header, first_line = _parse_header(text, source, max_joints)
    return header, first_line, len(head)


def _decoded(head: bytes) -> str:
    """Header text: UTF-8 (a BOM skipped), else latin-1."""
    head = head[len(_BOM):] if head.startswith(_BOM) else head
    try:
        return head.decode("utf-8")
    except UnicodeDecodeError:
        return head.decode("latin-1")


_PROBE_BYTES = 1 << 13


def _first_error(text: str, source: str) -> None:
    """Raise the syntax error in the header's first lines, if any (a file that is not BVH at all
    deserves that message more than 'header too long'); running out of text is no error here."""
    probe = text[: text.rfind("\n") + 1] or text
    try:
        _parse_header(probe, source)
    except BVHError as e:
        if not e.message.startswith(("unexpected end of file", "missing 'Frames:'", "missing 'Frame Time:'")):
            raise


_TWO_LINES = re.compile(rb"\n(?:[ \t\r\f\v]*\n)*[ \t\r\f\v]*\S[^\n]*\n(?:[ \t\r\f\v]*\n)*[ \t\r\f\v]*\S[^\n]*")


def _motion_line(buf: bytes, start: int, eof: bool) -> tuple[int | None, int]:
    """End of the first line from `start` on that is MOTION alone (any case), or None, and where
    the next search should start. bytes.find, not a regular expression: 20x faster on a long
    header, and each call only looks at what the last one had not seen."""
    upper = buf[start:].upper()
    at = upper.find(b"MOTION")
    while at >= 0:
        line_start = upper.rfind(b"\n", 0, at) + 1
        line_end = upper.find(b"\n", at)
        if line_end < 0 and not eof:
            return None, start + line_start  # the line may go on in the next chunk
        line = upper[line_start:] if line_end < 0 else upper[line_start:line_end]
        if line.strip() == b"MOTION":
            return start + (len(upper) if line_end < 0 else line_end), 0
        at = upper.find(b"MOTION", at + 6)
    return None, max(start, len(buf) - 8)


def _header_end(buf: bytes, eof: bool, motion_end: int | None) -> int | None:
    """Offset just past the two non-blank lines after the MOTION line (Frames, Frame Time), or None."""
    if motion_end is None:
        return None
    m = _TWO_LINES.match(buf, motion_end)
    if m is None:
        return None
    end = m.end()
    if end < len(buf):
        return end + 1  # past the newline
    return end if eof else None  # the second line may go on in the next chunk


def count_rows(f, chunk_bytes: int = 1 << 20) -> int:
    """Non-blank lines from `f`'s position to its end (the MOTION rows, as np.loadtxt reads
    them), in bounded memory and numpy time per chunk, however the lines are shaped."""
    rows, pending = 0, False  # pending: the unterminated line so far has a non-blank byte
    while chunk := f.read(chunk_bytes):
        a = np.frombuffer(chunk, np.uint8)
        content = np.cumsum(~_WHITESPACE[a], dtype=np.int64)
        at_newline = content[a == 10]
        if len(at_newline):
            per_line = np.diff(at_newline, prepend=0)
            rows += int(np.count_nonzero(per_line)) + int(pending and per_line[0] == 0)
            pending = bool(content[-1] > at_newline[-1])
        else:
            pending = pending or bool(content[-1] > 0)
    return rows + int(pending)


_WHITESPACE = np.zeros(256, bool)
_WHITESPACE[[9, 10, 11, 12, 13, 32]] = True


def check_frame_count(declared: int, rows: int, source: str, last_line: int | None = None, warn: bool = True) -> int:
    """The clip's length, one rule for every reader of a clip (the submission check counts rows,
    the worker parses them): the number of data rows. Fewer rows than `Frames:` declares is a
    truncated file (an error); more is kept with a BVHWarning (Leap Motion recorders write one
    row more than they declare)."""
    if rows < declared:
        raise BVHError(f"'Frames:' declares {declared} frames but the file has {rows} (file truncated?)",
                       source=source, line=last_line)
    if rows > declared and warn:
        warnings.warn(f"{source}: 'Frames:' declares {declared} frames but the file has {rows}; "
                      "keeping all rows", BVHWarning, stacklevel=3)
    return rows


class _Tokens:
    """Tokens with their line numbers, split a line at a time so that a file missing MOTION fails
    at the first bad token instead of tokenising 100 MB of rows. Kept lean: a header of 10,000
    joints is 200,000 tokens."""

    def __init__(self, text: str, source: str):
        self.source = source
        self.lines = text.split("\n")
        self._next_line = 0
        self._buf: deque[tuple[str, int]] = deque()  # the rest of the current line's tokens

    def error(self, msg: str, line: int | None) -> BVHError:
        return BVHError(msg, source=self.source, line=line)

    def _fill(self) -> bool:
        lines, buf = self.lines, self._buf
        while not buf and self._next_line < len(lines):
            line = lines[self._next_line]
            self._next_line += 1
            if "{" in line or "}" in line:
                line = line.replace("{", " { ").replace("}", " } ")
            no = self._next_line
            buf.extend((t, no) for t in line.split())
        return bool(buf)

    def peek(self) -> tuple[str | None, int]:
        if self._buf or self._fill():
            return self._buf[0]
        return None, len(self.lines)

    def take(self, expected: str, *args) -> tuple[str, int]:
        """The next token; at the end, an error saying `expected % args` was expected."""
        if self._buf or self._fill():
            return self._buf.popleft()
        raise self.error(f"unexpected end of file, expected {expected % args if args else expected} "
                         "(hierarchy truncated?)", len(self.lines))

    def expect(self, word: str) -> int:
        tok, line = self.take("'%s'", word)
        if tok.upper() != word.upper():
            raise self.error(f"expected '{word}', found '{tok}'", line)
        return line

    def number(self, what: str) -> float:
        tok, line = self.take(what)
        try:
            v = float(tok)
        except ValueError:
            raise self.error(f"expected a number for {what}, found '{tok}'", line) from None
        if not math.isfinite(v):
            raise self.error(f"{what} is not finite: '{tok}'", line)
        return v

    def rest_of_line(self, line: int) -> list[str]:
        out, buf = [], self._buf
        while buf and buf[0][1] == line and buf[0][0] != "{":
            out.append(buf.popleft()[0])
        return out


def _parse_header(text: str, source: str, max_joints: int | None = None) -> tuple[BVHHeader, int]:
    """-> header and the 1-based line number of the first data row."""
    t = _Tokens(text, source)
    t.expect("HIERARCHY")
    table = _JointTable(max_joints)
    joints = table.joints
    while True:
        tok, line = t.peek()
        if tok is None:
            raise t.error("unexpected end of file, expected ROOT or MOTION", line)
        if tok.upper() == "MOTION":
            break
        if tok.upper() != "ROOT":
            raise t.error(f"unknown keyword '{tok}', expected ROOT or MOTION", line)
        t.take("ROOT")
        _parse_joint(t, line, -1, table)
    if not joints:
        raise t.error("no ROOT joint in HIERARCHY", line)
    motion_line = t.take("MOTION")[1]
    if t.rest_of_line(motion_line):
        raise t.error("unexpected text after MOTION", motion_line)

    frames = frame_time = None
    lines = t.lines
    no = motion_line  # index of the line after MOTION, 0-based
    for _ in range(2):
        while no < len(lines) and not lines[no].strip():
            no += 1
        if no >= len(lines):
            break
        line = lines[no].rstrip("\r")
        if m := _FRAME_TIME.match(line):
            frame_time = _header_number(m.group(1), float, "Frame Time", source, no + 1)
        elif m := _FRAMES.match(line):
            frames = _header_number(m.group(1), int, "Frames", source, no + 1)
        else:
            want = "Frames:" if frames is None else "Frame Time:"
            raise BVHError(f"expected '{want}', found '{line.strip()[:40]}'", source=source, line=no + 1)
        no += 1
    if frames is None:
        raise BVHError("missing 'Frames:' after MOTION", source=source, line=no)
    if frame_time is None:
        raise BVHError("missing 'Frame Time:' after MOTION", source=source, line=no)
    if frames < 0:
        raise BVHError(f"Frames: must not be negative, got {frames}", source=source, line=motion_line + 1)
    if not (frame_time > 0 and np.isfinite(frame_time)):
        raise BVHError(f"Frame Time: must be positive, got {frame_time}", source=source, line=no)
    n_channels = table.n_channels
    if n_channels == 0:
        raise BVHError("the hierarchy declares no channels", source=source, line=motion_line)
    return BVHHeader(joints, frame_time, frames, n_channels), no + 1


def _header_number(tok: str, kind, what: str, source: str, line: int):
    try:
        return kind(tok)
    except ValueError:
        raise BVHError(f"'{what}:' needs a number, found '{tok}'", source=source, line=line) from None


class _JointTable:
    """The joints parsed so far, with what the checks need kept up to date, so that a header of
    thousands of joints parses in linear time."""

    def __init__(self, max_joints: int | None = None):
        self.joints: list[Joint] = []
        self.names: set[str] = set()
        self.n_channels = 0
        self.max_joints = max_joints


def _parse_joint(t: _Tokens, line: int, parent: int, table: _JointTable) -> None:
    """A ROOT and everything below it. An explicit stack instead of recursion: hierarchies can be
    thousands of joints deep."""
    stack = [_open_joint(t, line, parent, table)]  # (index, line, seen_offset) of open joints
    joints = table.joints
    while stack:
        index, line, seen_offset = stack[-1]
        joint = joints[index]
        name = joint.name
        tok, tline = t.take("'}' closing joint '%s'", name)
        key = tok.upper()
        if key == "}":
            if not seen_offset:
                raise t.error(f"joint '{name}' has no OFFSET", line)
            stack.pop()
        elif key == "OFFSET":
            joint.offset = np.array([t.number(f"OFFSET {a}") for a in "xyz"])
            stack[-1] = (index, line, True)
        elif key == "CHANNELS":
            if joint.channels:
                raise t.error(f"second CHANNELS line in joint '{name}'", tline)
            if index != len(joints) - 1:
                raise t.error(f"CHANNELS of joint '{name}' must come before its child joints", tline)
            joint.channels = _parse_channels(t, name)
            joint.first_channel = table.n_channels
            table.n_channels += len(joint.channels)
        elif key == "JOINT":
            stack.append(_open_joint(t, tline, index, table))
        elif key == "ROOT":
            raise t.error("ROOT inside a joint (use JOINT)", tline)
        elif key in ("END", "ENDSITE"):
            if key == "END":
                t.expect("Site")
            if joint.end_site is not None:
                raise t.error(f"joint '{name}' has a second End Site", tline)
            t.expect("{")
            t.expect("OFFSET")
            joint.end_site = np.array([t.number(f"End Site OFFSET {a}") for a in "xyz"])
            t.expect("}")
        else:
            raise t.error(f"unknown keyword '{tok}' in joint '{name}'", tline)


def _open_joint(t: _Tokens, line: int, parent: int, table: _JointTable) -> tuple[int, int, bool]:
    name = " ".join(t.rest_of_line(line))
    if not name:
        raise t.error("joint without a name", line)
    if name in table.names:
        raise t.error(f"duplicate joint name '{name}'", line)
    if table.max_joints is not None and len(table.joints) >= table.max_joints:
        raise TooManyJoints(f"more than {table.max_joints} joints", source=t.source, line=line)
    t.expect("{")
    table.names.add(name)
    table.joints.append(Joint(name, parent, np.zeros(3), [], None, table.n_channels))
    return len(table.joints) - 1, line, False


def _parse_channels(t: _Tokens, name: str) -> list[str]:
    tok, line = t.take("channel count")
    try:
        n = int(tok)
    except ValueError:
        raise t.error(f"CHANNELS needs a count, found '{tok}'", line) from None
    if not 0 <= n <= 6:
        raise t.error(f"CHANNELS count must be 0..6, got {n}", line)
    channels = []
    for _ in range(n):
        tok, cline = t.take("%d channel names", n)
        if cline != line or tok in ("{", "}"):
            raise t.error(f"CHANNELS declares {n} channels but lists {len(channels)}", line)
        canon = _CHANNELS.get(tok.upper())
        if canon is None:
            raise t.error(f"unknown channel '{tok}' in joint '{name}' (declared {n} channels)", cline)
        if canon in channels:
            raise t.error(f"channel '{tok}' repeated in joint '{name}'", cline)
        channels.append(canon)
    return channels


def _parse_rows(body: bytes, header: BVHHeader, first_line: int, source: str) -> np.ndarray:
    """Parse and validate the data rows; `first_line` is the line number of body's first line.

    np.loadtxt's C parser checks that every row has the same width while it parses; any failure
    (or a wrong width, or a non-finite value) sends us to `_diagnose` for the exact line."""
    c = header.n_channels
    data = np.zeros((0, c))
    if body.strip():
        try:
            data = np.loadtxt(io.BytesIO(body), dtype=np.float64, comments=None, ndmin=2)
        except ValueError:
            _diagnose(body, c, first_line, source)
        if data.shape[1] != c or not np.isfinite(data).all():
            _diagnose(body, c, first_line, source)
    n = data.shape[0]
    last = first_line + body.rstrip().count(b"\n") if n < header.n_frames else None
    check_frame_count(header.n_frames, n, source, last)
    return data


_NUMBER = re.compile(rb"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")


def _diagnose(body: bytes, c: int, first_line: int, source: str) -> None:
    """Slow path, run only after the fast parse failed: raise for the first bad row or value."""
    rows = [(no, line) for no, line in enumerate(body.split(b"\n"), first_line) if line.strip()]
    for k, (no, line) in enumerate(rows):
        toks = line.split()
        if len(toks) != c:
            if k == len(rows) - 1 and len(toks) < c:
                raise BVHError(f"last frame is incomplete: {len(toks)} of {c} values (file truncated?)",
                               source=source, line=no)
            raise BVHError(f"expected {c} values per frame, found {len(toks)}", source=source, line=no)
        try:
            if np.isfinite(np.array(toks, dtype=np.float64)).all():
                continue
        except ValueError:
            pass
        for i, tok in enumerate(toks):
            if not _NUMBER.match(tok):
                shown = tok[:40].decode("utf-8", errors="replace")
                if shown.lower().lstrip("+-") in ("nan", "inf", "infinity"):
                    raise BVHError(f"value '{shown}' in channel {i} is not finite", source=source, line=no)
                raise BVHError(f"non-numeric value '{shown}' in channel {i}", source=source, line=no)
        raise BVHError("MOTION row could not be parsed", source=source, line=no)
    raise BVHError("MOTION data could not be parsed", source=source, line=first_line)


# ---------------------------------------------------------------- writing


def format_bvh(motion: Motion) -> str:
    return "".join(_bvh_chunks(motion))


def write_bvh(motion: Motion, path: str | Path) -> None:
    with open(path, "w", encoding="utf-8", newline="\n") as f:
        for chunk in _bvh_chunks(motion):
            f.write(chunk)


def _bvh_chunks(motion: Motion, rows_per_chunk: int = 2048):
    """Hierarchy in depth-first order (children by index), then the rows with their columns
    in that same order, so a joint list that is not depth-first still writes a valid file."""
    joints = motion.joints
    if motion.data.ndim != 2 or motion.data.shape[1] != sum(len(j.channels) for j in joints):
        raise ValueError("motion.data columns do not match the joints' channels")
    children = motion.child_lists()
    lines = ["HIERARCHY"]
    order: list[int] = []
    # An explicit stack instead of recursion (hierarchies can be thousands of joints deep); ("open",
    # i) writes a joint's head and schedules its children and its close.
    stack = [("open", i, 0) for i in reversed(range(len(joints))) if joints[i].parent < 0]
    while stack:
        what, i, depth = stack.pop()
        j, pad = joints[i], "\t" * min(depth, _MAX_INDENT)
        if what == "open":
            order.append(i)
            lines.append(f"{pad}{'ROOT' if j.parent < 0 else 'JOINT'} {j.name}")
            lines.append(f"{pad}{{")
            lines.append(f"{pad}\tOFFSET {_vec(j.offset)}")
            if j.channels or j.parent < 0:
                lines.append(f"{pad}\tCHANNELS {len(j.channels)} {' '.join(j.channels)}".rstrip())
            stack.append(("close", i, depth))
            stack.extend(("open", k, depth + 1) for k in reversed(children[i]))
        else:
            if j.end_site is not None:
                lines.extend([f"{pad}\tEnd Site", f"{pad}\t{{", f"{pad}\t\tOFFSET {_vec(j.end_site)}", f"{pad}\t}}"])
            lines.append(f"{pad}}}")

    lines += ["MOTION", f"Frames: {motion.n_frames}", f"Frame Time: {motion.frame_time:.10g}", ""]
    yield "\n".join(lines)

    cols = [c for i in order for c in motion.joint_columns(i)]
    data = motion.data[:, cols] if cols != list(range(motion.n_channels)) else motion.data
    row_fmt = " ".join([_NUM] * data.shape[1]) + "\n"
    for s in range(0, data.shape[0], rows_per_chunk):
        yield "".join([row_fmt % tuple(r) for r in data[s:s + rows_per_chunk].tolist()])


def _vec(v: np.ndarray) -> str:
    return " ".join(_NUM % float(x) for x in v)
