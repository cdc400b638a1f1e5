"""Job counters for /metrics, kept in Redis so every worker and API process adds to the same
figures: retries, failures by code and stage durations (a histogram), bumped in the transaction of
the state change that causes them (lifecycle.records.write). service/metrics.py exposes them."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from redis.client import Pipeline

STAGE_BUCKETS = (0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60, 120, 300, 600, 1800, math.inf)


def _key(ns: str, what: str) -> str:
    return f"{ns}:metrics:{what}"


def _le(b: float) -> str:
    return "+Inf" if b == math.inf else repr(float(b))


def write_change(p: Pipeline, ns: str, old, new) -> None:
    if new.status == old.status:
        return
    if old.status == "running" and new.status == "queued":
        p.hincrby(_key(ns, "counters"), "retries", 1)
    elif new.status == "failed":
        error = new.error if isinstance(new.error, dict) else new.error.model_dump() if new.error else {}
        p.hincrby(_key(ns, "failures"), str(error.get("code") or "unknown")[:64], 1)
    elif new.status == "succeeded":
        for stage, seconds in (new.timings or {}).items():
            stage, seconds = str(stage)[:32], float(seconds)
            p.hincrbyfloat(_key(ns, "stage_sum"), stage, float(seconds))
            for b in STAGE_BUCKETS:
                if seconds <= b:
                    p.hincrby(_key(ns, "stage_buckets"), f"{stage}|{_le(b)}", 1)


@dataclass
class StageHistogram:
    buckets: list[tuple[str, float]] = field(default_factory=list)  # cumulative (le, count)
    sum: float = 0.0


@dataclass
class Counters:
    retries: int = 0
    failures: dict[str, int] = field(default_factory=dict)
    stages: dict[str, StageHistogram] = field(default_factory=dict)


def read(conn, ns: str) -> Counters:
    with conn.pipeline(transaction=False) as p:
        for what in ("counters", "failures", "stage_sum", "stage_buckets"):
            p.hgetall(_key(ns, what))
        counters, failures, sums, buckets = ({k.decode(): v.decode() for k, v in h.items()} for h in p.execute())
    out = Counters(retries=int(counters.get("retries", 0)), failures={k: int(v) for k, v in failures.items()})
    for stage, total in sums.items():
        out.stages[stage] = StageHistogram(
            buckets=[(_le(b), float(buckets.get(f"{stage}|{_le(b)}", 0))) for b in STAGE_BUCKETS], sum=float(total))
    return out


def queue_depth(settings, conn) -> int:
    from lifecycle.jobs import queue_for

    return queue_for(settings, conn).count
