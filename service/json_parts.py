"""The JSON parts of a submission (constraints, options, metadata), parsed with bounds: a hostile
part (nested 100 000 deep, a 10 000-digit number, NaN, a lone surrogate) is a 422 naming the part
and the limit, never a 500 and never a record that later breaks a listing."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

from service.errors import ApiError


@dataclass(frozen=True)
class JsonLimits:
    max_depth: int
    max_keys: int  # per object
    max_string_bytes: int  # every string and key, UTF-8


METADATA = JsonLimits(max_depth=8, max_keys=64, max_string_bytes=1024)
DOCUMENT = JsonLimits(max_depth=16, max_keys=1024, max_string_bytes=1024)  # constraints and options
MAX_NUMBER_CHARS = 40


class _Refused(ValueError):
    pass


def _constant(name: str):
    raise _Refused(f"{name} is not JSON")


def _float(text: str) -> float:
    if len(text) > MAX_NUMBER_CHARS:
        raise _Refused(f"number {text[:20]}… is longer than {MAX_NUMBER_CHARS} characters")
    value = float(text)
    if not math.isfinite(value):
        raise _Refused(f"number {text} is out of range")
    return value


def _int(text: str) -> int:
    if len(text) > MAX_NUMBER_CHARS:
        raise _Refused(f"number {text[:20]}… is longer than {MAX_NUMBER_CHARS} characters")
    return int(text)


def parse(raw: bytes, part: str, code: str, limits: JsonLimits) -> Any:
    """Decode and bound-check; None for an empty part."""
    if not raw.strip():
        return None

    def refuse(why: str, limit: str | None = None) -> ApiError:
        return ApiError(422, code, f"{part}: {why}", part=part, limit=limit)

    try:
        value = json.loads(raw, parse_constant=_constant, parse_float=_float, parse_int=_int)
    except RecursionError:
        raise refuse(f"nested deeper than {limits.max_depth} levels", "max_depth") from None
    except _Refused as e:
        raise refuse(str(e)) from None
    except json.JSONDecodeError as e:
        raise refuse(f"not valid JSON: {e.msg} at line {e.lineno} column {e.colno}") from None
    except (UnicodeDecodeError, ValueError) as e:
        raise refuse(f"not valid JSON: {str(e)[:200]}") from None
    _check(value, limits, refuse)
    return value


def _check(value: Any, limits: JsonLimits, refuse) -> None:
    """Iterative walk (no recursion for the caller to exhaust)."""
    stack = [(value, 1, "")]
    while stack:
        v, depth, where = stack.pop()
        at = f" at {where}" if where else ""
        if isinstance(v, str):
            _string(v, limits, refuse, f"string{at}")
            continue
        if not isinstance(v, (dict, list)):
            continue
        if depth > limits.max_depth:
            raise refuse(f"nested deeper than {limits.max_depth} levels{at}", "max_depth")
        if isinstance(v, dict):
            if len(v) > limits.max_keys:
                raise refuse(f"object{at} has {len(v)} keys, more than {limits.max_keys}", "max_keys")
            for k, item in v.items():
                _string(k, limits, refuse, f"key {k[:40]!r}{at}")
                stack.append((item, depth + 1, f"{where}.{k[:40]}" if where else k[:40]))
        else:
            stack.extend((item, depth + 1, f"{where}[{i}]") for i, item in enumerate(v))


def _string(s: str, limits: JsonLimits, refuse, what: str) -> None:
    try:
        n = len(s.encode("utf-8"))
    except UnicodeEncodeError:
        raise refuse(f"{what} holds an unpaired surrogate (\\ud800-\\udfff escape), which is not text") from None
    if n > limits.max_string_bytes:
        raise refuse(f"{what} is {n} bytes, more than {limits.max_string_bytes}", "max_string_bytes")
