"""Job records in Redis: the service's view of a job, shared by API and workers.

RQ runs the job; this record is what the API reports (status, timings, metadata), because RQ's own
job expires on its schedule and knows nothing of our states. Live stage/progress are in the RQ
job's meta. Sorted sets index records for listing (newest first, per status) and for retention."""

from __future__ import annotations

import logging
import time
from datetime import datetime, timezone
from typing import Any, Callable

import redis
from pydantic import BaseModel, Field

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


def _readable(raw: bytes | None) -> JobRecord | None:
    """One unreadable record (an older or broken one) must not break a listing for everyone."""
    if not raw:
        return None
    try:
        return JobRecord.model_validate_json(raw)
    except ValueError as e:
        log.error("skipping an unreadable job record: %s", str(e)[:300])
        return None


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

    def create(self, rec: JobRecord) -> None:
        score = rec.created_at.timestamp()
        with self.conn.pipeline() as p:
            p.set(self._key(rec.id), rec.model_dump_json())
            p.zadd(self._all, {rec.id: score})
            p.zadd(self._by_status(rec.status), {rec.id: score})
            tenancy.write_new(p, self.ns, rec)
            p.execute()

    def get(self, job_id: str) -> JobRecord | None:
        raw = self.conn.get(self._key(job_id))
        return JobRecord.model_validate_json(raw) if raw else None

    def update(self, job_id: str, change: Callable[[JobRecord], JobRecord | None]) -> JobRecord | None:
        """Apply `change` atomically (optimistic WATCH). `change` returns None to leave the record
        as it is; the result is the new record, or None when unchanged or absent."""
        key = self._key(job_id)
        with self.conn.pipeline() as p:
            while True:
                try:
                    p.watch(key)
                    raw = p.get(key)
                    if not raw:
                        return None
                    old = JobRecord.model_validate_json(raw)
                    new = change(old.model_copy(deep=True))
                    if new is None:
                        return None
                    p.multi()
                    p.set(key, new.model_dump_json())
                    if new.status != old.status:
                        score = new.created_at.timestamp()
                        p.zrem(self._by_status(old.status), job_id)
                        p.zadd(self._by_status(new.status), {job_id: score})
                    if new.status in TERMINAL_STATES and new.finished_at:
                        p.zadd(self._ends, {job_id: new.finished_at.timestamp()})
                    tenancy.write_change(p, self.ns, old, new)
                    metrics.write_change(p, self.ns, old, new)
                    p.execute()
                    if self.on_end and new.status in TERMINAL_STATES and old.status not in TERMINAL_STATES:
                        self._ended(new)
                    return new
                except redis.WatchError:
                    continue

    def _ended(self, rec: JobRecord) -> None:
        try:
            self.on_end(rec)
        except Exception:  # the transition stands; a lost announcement must not undo it
            log.exception("job %s: the end-of-job hook failed", rec.id)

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

    def start(self, job_id: str) -> JobRecord | None:
        def change(rec: JobRecord) -> JobRecord | None:
            if rec.status not in ACTIVE_STATES:
                return None
            rec.status, rec.attempts, rec.started_at = "running", rec.attempts + 1, now()
            return rec

        return self.update(job_id, change)

    def delete(self, job_id: str) -> None:
        rec = self.get(job_id)
        with self.conn.pipeline() as p:
            if rec is not None:
                tenancy.write_delete(p, self.ns, rec)
            p.delete(self._key(job_id))
            p.zrem(self._all, job_id)
            for s in ACTIVE_STATES + TERMINAL_STATES:
                p.zrem(self._by_status(s), job_id)
            p.zrem(self._ends, job_id)
            p.execute()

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

    def active_ids(self) -> list[str]:
        return [i.decode() for s in ACTIVE_STATES for i in self.conn.zrange(self._by_status(s), 0, -1)]

    def expired_ids(self, at: float | None = None) -> list[str]:
        """Terminal jobs that ended more than retention_s before `at` (default: now)."""
        cutoff = (time.time() if at is None else at) - self.retention_s
        return [i.decode() for i in self.conn.zrangebyscore(self._ends, 0, cutoff)]

    def expires_at(self, rec: JobRecord) -> datetime | None:
        if rec.finished_at is None:
            return None
        return datetime.fromtimestamp(rec.finished_at.timestamp() + self.retention_s, timezone.utc)
