"""Job records in Redis: the service's view of a job, shared by API and workers.

The record is the truth about a job; RQ only delivers attempts to workers. Each attempt has a
token (`attempt`): a worker may start the job only with the token of the current attempt, and
its result counts only if that token still holds when it commits (see lifecycle/attempts.py).
Every change is one optimistic transaction (WATCH/MULTI) through `atomically`. Live stage and
progress sit beside the record, written best-effort. Sorted sets index records for listing
(newest first, per status) and for retention."""

from __future__ import annotations

import logging
import time
from datetime import datetime, timezone
from typing import Any, Callable

import redis
from pydantic import BaseModel, Field
from redis.client import Pipeline

from api_schema.jobs import ACTIVE_STATES, TERMINAL_STATES, InputFile, JobError, JobState
from lifecycle import metrics, tenancy

log = logging.getLogger("handsplice.records")


def now() -> datetime:
    return datetime.now(timezone.utc)


class JobRecord(BaseModel):
    id: str
    status: JobState = "queued"
    created_at: datetime = Field(default_factory=now)
    started_at: datetime | None = None
    finished_at: datetime | None = None
    attempts: int = 0
    error: JobError | None = None
    last_error: str | None = None  # transient failure before a retry (not shown to callers)
    timings: dict[str, float] = Field(default_factory=dict)
    body: InputFile
    hand: InputFile
    result_filename: str
    metadata: dict[str, Any] = Field(default_factory=dict)
    options: dict[str, Any] | None = None
    constraints: dict[str, Any] | None = None
    report_files: list[str] = Field(default_factory=list)
    costs: Any = None
    parent_job: str | None = None  # the job this one was resubmitted from (POST from_job)
    notify: dict[str, Any] | None = None  # webhook: {"url", "events"} (lifecycle/webhooks.py)
    tenant: str | None = None  # who created it (service/auth.py); None: the open service
    attempt: str | None = None  # token of the current attempt (queued or running)
    queued_at: datetime | None = None  # when the current attempt was queued
    worker: str | None = None  # RQ worker name running the current attempt
    crashes: int = 0  # attempts that ended by a killed process or a lost worker
    output: str | None = None  # blob prefix of the published outputs (None: '<id>/output', older records)


def _readable(raw: bytes | None) -> JobRecord | None:
    """One unreadable record (an older or broken one) must not break a listing for everyone."""
    if not raw:
        return None
    try:
        return JobRecord.model_validate_json(raw)
    except ValueError as e:
        log.error("skipping an unreadable job record: %s", str(e)[:300])
        return None


def atomically(conn: redis.Redis, keys: tuple[str, ...], plan: Callable[[Pipeline], Any]) -> Any:
    """One optimistic transaction. `plan(pipe)` reads through `pipe` (the `keys` are watched; with no
    keys it must not read) and
    returns None (nothing to do) or `(result, write)`; `write(pipe)` queues the writes, which
    commit only if no watched key changed meanwhile; otherwise the plan runs again."""
    with conn.pipeline() as p:
        while True:
            try:
                if keys:
                    p.watch(*keys)  # from here the pipeline reads at once
                planned = plan(p)
                if planned is None:
                    p.reset()
                    return None
                result, write = planned
                p.multi()
                write(p)
                p.execute()
                return result
            except redis.WatchError:
                continue


class Records:
    def __init__(self, conn: redis.Redis, namespace: str, retention_s: int,
                 on_end: Callable[[JobRecord], None] | None = None):
        self.conn = conn
        self.ns = namespace
        self.retention_s = retention_s
        self.on_end = on_end  # called once per job, by whoever moved it to a terminal state

    def _key(self, job_id: str) -> str:
        return f"{self.ns}:job:{job_id}"

    @property
    def _all(self) -> str:
        return f"{self.ns}:jobs"

    def _by_status(self, status: str) -> str:
        return f"{self.ns}:jobs:{status}"

    @property
    def _ends(self) -> str:
        return f"{self.ns}:ends"

    def key(self, job_id: str) -> str:
        return self._key(job_id)

    def progress_key(self, job_id: str) -> str:
        return f"{self.ns}:progress:{job_id}"

    def create(self, rec: JobRecord) -> None:
        with self.conn.pipeline() as p:
            self.write_new(p, rec)
            p.execute()

    def write_new(self, p: Pipeline, rec: JobRecord) -> None:
        """Queue the commands that store a new record (inside the caller's transaction)."""
        score = rec.created_at.timestamp()
        p.set(self._key(rec.id), rec.model_dump_json())
        p.zadd(self._all, {rec.id: score})
        p.zadd(self._by_status(rec.status), {rec.id: score})
        tenancy.write_new(p, self.ns, rec)

    def write(self, p: Pipeline, old: JobRecord, new: JobRecord) -> None:
        """Queue the commands that replace `old` by `new` (inside the caller's transaction)."""
        p.set(self._key(new.id), new.model_dump_json())
        if new.status != old.status:
            score = new.created_at.timestamp()
            p.zrem(self._by_status(old.status), new.id)
            p.zadd(self._by_status(new.status), {new.id: score})
        if new.status in TERMINAL_STATES and new.finished_at:
            p.zadd(self._ends, {new.id: new.finished_at.timestamp()})
            p.delete(self.progress_key(new.id))
        tenancy.write_change(p, self.ns, old, new)
        metrics.write_change(p, self.ns, old, new)

    def get(self, job_id: str) -> JobRecord | None:
        raw = self.conn.get(self._key(job_id))
        return JobRecord.model_validate_json(raw) if raw else None

    def read(self, p: Pipeline, job_id: str) -> JobRecord | None:
        """The record, read through a (watching) pipeline."""
        raw = p.get(self._key(job_id))
        return JobRecord.model_validate_json(raw) if raw else None

    def update(self, job_id: str, change: Callable[[JobRecord], JobRecord | None],
               then: Callable[[Pipeline, JobRecord, JobRecord], None] | None = None) -> JobRecord | None:
        """Apply `change` atomically. `change` returns None to leave the record as it is; `then`
        queues more writes in the same transaction. The result is the new record, or None when
        unchanged or absent."""
        def plan(p: Pipeline):
            old = self.read(p, job_id)
            new = change(old.model_copy(deep=True)) if old else None
            if new is None:
                return None

            def write(p: Pipeline) -> None:
                self.write(p, old, new)
                if then:
                    then(p, old, new)

            return (old, new), write

        done = atomically(self.conn, (self._key(job_id),), plan)
        if done is None:
            return None
        self.committed(*done)
        return done[1]

    def committed(self, old: JobRecord, new: JobRecord) -> None:
        """Call after a transaction that replaced `old` by `new` committed: runs the end hook once
        per job, when it reached a terminal state."""
        if self.on_end and new.status in TERMINAL_STATES and old.status not in TERMINAL_STATES:
            try:
                self.on_end(new)
            except Exception:  # the transition stands; a lost announcement must not undo it
                log.exception("job %s: the end-of-job hook failed", new.id)

    def transition(self, job_id: str, to: JobState, allowed_from: tuple[str, ...], **fields) -> JobRecord | None:
        """Move to `to` only from one of `allowed_from` (a canceled job stays canceled)."""

        def change(rec: JobRecord) -> JobRecord | None:
            if rec.status not in allowed_from:
                return None
            rec.status = to
            for k, v in fields.items():
                setattr(rec, k, v)
            if to in TERMINAL_STATES:
                rec.finished_at = now()
            return rec

        return self.update(job_id, change)

    def delete(self, job_id: str) -> None:
        rec = self.get(job_id)
        with self.conn.pipeline() as p:
            self.write_delete(p, job_id, rec)
            p.execute()

    def write_delete(self, p: Pipeline, job_id: str, rec: JobRecord | None) -> None:
        if rec is not None:
            tenancy.write_delete(p, self.ns, rec)
        p.delete(self._key(job_id), self.progress_key(job_id))
        p.zrem(self._all, job_id)
        for s in ACTIVE_STATES + TERMINAL_STATES:
            p.zrem(self._by_status(s), job_id)
        p.zrem(self._ends, job_id)

    def save_progress(self, job_id: str, token: str, stage: str, fraction: float, conn: redis.Redis | None = None) -> None:
        """Best-effort live progress of attempt `token` (the caller ignores Redis errors)."""
        key = self.progress_key(job_id)
        with (conn or self.conn).pipeline(transaction=False) as p:
            p.hset(key, mapping={"attempt": token, "stage": stage, "progress": round(float(fraction), 4)})
            p.expire(key, self.retention_s)
            p.execute()

    def progress(self, rec: JobRecord) -> tuple[str | None, float | None]:
        """Stage and progress the current attempt last wrote (None, None if it wrote nothing)."""
        got = {k.decode(): v.decode() for k, v in self.conn.hgetall(self.progress_key(rec.id)).items()}
        if not got or got.get("attempt") != rec.attempt:
            return None, None
        return got.get("stage"), float(got["progress"]) if got.get("progress") else None

    def ids_in(self, status: str) -> list[str]:
        return [i.decode() for i in self.conn.zrange(self._by_status(status), 0, -1)]

    def list(self, status: str | None, offset: int, limit: int, tenant: str | None = None,
             all_tenants: bool = True) -> tuple[list[JobRecord], int]:
        """Newest first; one tenant's jobs only unless `all_tenants`."""
        if all_tenants:
            index = self._by_status(status) if status else self._all
        else:
            index = tenancy.index(self.ns, tenant, status)
        total = self.conn.zcard(index)
        ids = self.conn.zrevrange(index, offset, offset + limit - 1)
        raws = self.conn.mget([self._key(i.decode()) for i in ids]) if ids else []
        return [rec for rec in map(_readable, raws) if rec is not None], total

    def count_by_state(self) -> dict[str, int]:
        with self.conn.pipeline(transaction=False) as p:
            for s in ACTIVE_STATES + TERMINAL_STATES:
                p.zcard(self._by_status(s))
            return dict(zip(ACTIVE_STATES + TERMINAL_STATES, p.execute()))

    def count_active(self, tenant: str | None) -> int:
        return tenancy.count_active(self.conn, self.ns, tenant)

    def stored_bytes(self, tenant: str | None) -> int:
        return tenancy.stored_bytes(self.conn, self.ns, tenant)

    def expired_ids(self, at: float | None = None) -> list[str]:
        """Terminal jobs that ended more than retention_s before `at` (default: now)."""
        cutoff = (time.time() if at is None else at) - self.retention_s
        return [i.decode() for i in self.conn.zrangebyscore(self._ends, 0, cutoff)]

    def expires_at(self, rec: JobRecord) -> datetime | None:
        if rec.finished_at is None:
            return None
        return datetime.fromtimestamp(rec.finished_at.timestamp() + self.retention_s, timezone.utc)
