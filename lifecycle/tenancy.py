"""Per-tenant indexes beside the job records: which jobs a tenant has (all, and per state, for
listing and the active-jobs quota) and how many input bytes its retained jobs hold (the storage
quota). Written in the same transaction as the record (lifecycle.records), so they never drift.
Jobs of the open service (no keys) have tenant None and are indexed under the empty name."""

from __future__ import annotations

from redis.client import Pipeline

from api_schema.jobs import ACTIVE_STATES, TERMINAL_STATES


def _t(tenant: str | None) -> str:
    return tenant or ""


def index(ns: str, tenant: str | None, status: str | None = None) -> str:
    base = f"{ns}:t:{_t(tenant)}:jobs"
    return f"{base}:{status}" if status else base


def stored_key(ns: str, tenant: str | None) -> str:
    return f"{ns}:t:{_t(tenant)}:stored"


def write_new(p: Pipeline, ns: str, rec) -> None:
    score = rec.created_at.timestamp()
    p.zadd(index(ns, rec.tenant), {rec.id: score})
    p.zadd(index(ns, rec.tenant, rec.status), {rec.id: score})
    p.incrby(stored_key(ns, rec.tenant), rec.body.size + rec.hand.size)


def write_change(p: Pipeline, ns: str, old, new) -> None:
    if new.status != old.status:
        p.zrem(index(ns, old.tenant, old.status), new.id)
        p.zadd(index(ns, new.tenant, new.status), {new.id: new.created_at.timestamp()})


def write_delete(p: Pipeline, ns: str, rec) -> None:
    p.zrem(index(ns, rec.tenant), rec.id)
    for s in ACTIVE_STATES + TERMINAL_STATES:
        p.zrem(index(ns, rec.tenant, s), rec.id)
    p.decrby(stored_key(ns, rec.tenant), rec.body.size + rec.hand.size)


def count_active(conn, ns: str, tenant: str | None) -> int:
    with conn.pipeline(transaction=False) as p:
        for s in ACTIVE_STATES:
            p.zcard(index(ns, tenant, s))
        return sum(p.execute())


def stored_bytes(conn, ns: str, tenant: str | None) -> int:
    return max(int(conn.get(stored_key(ns, tenant)) or 0), 0)
