"""Job lifecycle operations of the API side: where blobs live, how a job is enqueued (record, queue
entry and idempotency claim in one transaction), cancelled or deleted (one atomic decision), and
purged. The attempt state machine the workers follow is in lifecycle/attempts.py."""

from __future__ import annotations

import logging
import uuid
from datetime import timedelta

import redis
from redis.client import Pipeline
from rq import Queue
from rq.command import send_stop_job_command
from rq.exceptions import InvalidJobOperation, NoSuchJobError
from rq.job import Job as RQJob
from rq.job import JobStatus as RQStatus

from api_schema.jobs import ACTIVE_STATES, Job, JobLinks
from lifecycle.records import JobRecord, Records, atomically, now
from lifecycle.settings import LifecycleSettings as Settings
from lifecycle.storage import BlobStore

log = logging.getLogger("handsplice.jobs")

BODY_KEY = "{id}/input/body.bvh"
HAND_KEY = "{id}/input/hand.bvh"

TASK = "worker.tasks.run_splice"


def output_prefix(job_id: str, token: str) -> str:
    """Where attempt `token` writes its outputs; published when the record points at it."""
    return f"{job_id}/output/{token}"


def _outputs(rec: JobRecord) -> str:
    return rec.output or f"{rec.id}/output"


def result_key(rec: JobRecord) -> str:
    return f"{_outputs(rec)}/result.bvh"


def alignment_key(rec: JobRecord) -> str:
    return f"{_outputs(rec)}/alignment.json"


def report_key(rec: JobRecord, name: str) -> str:
    return f"{_outputs(rec)}/report/{name}"


PREVIEW_PARTS = ("result", "hand")


def preview_key(outputs: str, part: str) -> str:
    """The BVH copy of the result or the hand clip, written where that file is FBX or USD, for
    the QC page's viewer (which plays BVH): the API never loads Blender to convert one."""
    return f"{outputs}/preview/{part}.bvh"


def preview_keys(rec: JobRecord, part: str) -> list[str]:
    """Where the BVH to show for `part` is, best first: the preview, else the file itself."""
    own = result_key(rec) if part == "result" else HAND_KEY.format(id=rec.id)
    return [preview_key(_outputs(rec), part), own]


def rq_id(job_id: str, token: str | None) -> str:
    """RQ's job id for one attempt: each attempt is its own delivery, so a stale one never
    overwrites (or is mistaken for) the current one."""
    return f"{job_id}-{token}" if token else job_id


def new_token() -> str:
    return uuid.uuid4().hex[:16]


def records_for(settings: Settings, conn: redis.Redis) -> Records:
    def announce(rec: JobRecord) -> None:
        from lifecycle.webhooks import job_ended

        job_ended(settings, conn, rec)

    return Records(conn, settings.queue, settings.retention_s, on_end=announce)


def links(job_id: str) -> JobLinks:
    base = f"/v1/jobs/{job_id}"
    return JobLinks(self=base, result=f"{base}/result", alignment=f"{base}/alignment", report=f"{base}/report")


def job_view(conn: redis.Redis, records: Records, rec: JobRecord) -> Job:
    """The job as GET /v1/jobs/{id} shows it (and as a webhook announces it): the record's fields
    the Job model declares, plus live stage and progress, expiry and links."""
    stage, progress = None, None
    if rec.status == "running":
        stage, progress = live_progress(records, rec)
    elif rec.status == "succeeded":
        progress = 1.0
    return Job.model_validate({**rec.model_dump(), "stage": stage, "progress": progress,
                               "expires_at": records.expires_at(rec), "links": links(rec.id)})


def queue_for(settings: Settings, conn: redis.Redis) -> Queue:
    return Queue(settings.queue, connection=conn)


def push_attempt(p: Pipeline, conn: redis.Redis, settings: Settings, rec: JobRecord, delay_s: float = 0) -> None:
    """Queue the delivery of `rec`'s current attempt to a worker, inside the caller's transaction.
    RQ never retries by itself: retries are new attempts, decided in lifecycle/attempts.py."""
    queue = queue_for(settings, conn)
    args = dict(args=(rec.id, rec.attempt), job_id=rq_id(rec.id, rec.attempt), pipeline=p,
                job_timeout=settings.job_timeout_s + 3 * settings.beat_s + 5,  # the worker parent enforces ours
                result_ttl=settings.retention_s, failure_ttl=settings.retention_s,
                description=f"splice {rec.hand.filename} onto {rec.body.filename}")
    if delay_s > 0:
        queue.enqueue_in(timedelta(seconds=delay_s), TASK, **args)
    else:
        queue.enqueue(TASK, **args)


class Duplicate(Exception):
    """An earlier request with the same idempotency key created this job."""

    def __init__(self, rec: JobRecord):
        super().__init__(rec.id)
        self.rec = rec


def earlier(records: Records, idempotency_key: str | None) -> JobRecord | None:
    """The job an earlier request with this idempotency key (a Redis key name) created, if known."""
    job_id = records.conn.get(idempotency_key) if idempotency_key else None
    return records.get(job_id.decode()) if job_id else None


def enqueue(settings: Settings, conn: redis.Redis, records: Records, rec: JobRecord,
            idempotency_key: str | None = None, idempotency_ttl_s: int | None = None) -> JobRecord:
    """Record the job, claim its idempotency key and queue its first attempt, all or nothing (one
    Redis transaction): a Redis error leaves no record that cannot run and no claimed key. Raises
    Duplicate if the key already names a job that still exists (a concurrent twin or a retry)."""
    rec = rec.model_copy(update={"status": "queued", "attempt": new_token(), "queued_at": now()})
    ttl = idempotency_ttl_s or settings.retention_s + settings.job_timeout_s * (settings.retries + 1)

    def plan(p: Pipeline):
        if idempotency_key:
            other = p.get(idempotency_key)
            prior = records.read(p, other.decode()) if other else None
            if prior is not None:  # a key whose job is gone is taken over by this one
                raise Duplicate(prior)

        def write(p: Pipeline) -> None:
            records.write_new(p, rec)
            if idempotency_key:
                p.set(idempotency_key, rec.id, ex=ttl)
            push_attempt(p, conn, settings, rec)

        return rec, write

    return atomically(conn, (idempotency_key,) if idempotency_key else (), plan)


def live_progress(records: Records, rec: JobRecord) -> tuple[str | None, float | None]:
    """Stage and progress the running attempt last wrote."""
    return records.progress(rec)


def _stop_rq_job(conn: redis.Redis, job_id: str) -> None:
    try:
        job = RQJob.fetch(job_id, connection=conn)
        status = job.get_status()
        if status == RQStatus.STARTED:
            send_stop_job_command(conn, job_id)  # the worker kills the work horse
        elif status in (RQStatus.QUEUED, RQStatus.SCHEDULED, RQStatus.DEFERRED):
            job.cancel()
    except (NoSuchJobError, InvalidJobOperation) as e:
        log.info("job %s: nothing to stop in RQ (%s)", job_id, e)


def cancel_or_delete(settings: Settings, conn: redis.Redis, records: Records, store: BlobStore,
                     job_id: str) -> tuple[str, JobRecord] | None:
    """DELETE of a job, decided in one transaction against the record as it is at that instant:
    a queued or running job becomes `canceled` (its attempt stopped, its files deleted, its record
    kept until retention ends): ("canceled", record); a finished job is deleted, record and files:
    ("deleted", record). A job that completes meanwhile is deleted, never canceled and then
    purged. None if there is no such job."""

    def plan(p: Pipeline):
        rec = records.read(p, job_id)
        if rec is None:
            return None
        if rec.status in ACTIVE_STATES:
            new = rec.model_copy(update={"status": "canceled", "finished_at": now()})
            return ("canceled", rec, new), lambda p: records.write(p, rec, new)
        return ("deleted", rec, rec), lambda p: records.write_delete(p, job_id, rec)

    outcome = atomically(conn, (records.key(job_id),), plan)
    if outcome is None:
        return None
    what, old, rec = outcome
    if what == "canceled":
        records.committed(old, rec)
        _stop_rq_job(conn, rq_id(job_id, rec.attempt))
    else:
        from lifecycle.webhooks import forget

        _delete_rq_job(conn, rq_id(job_id, rec.attempt))
        forget(conn, records.ns, job_id)
    store.delete(job_id)
    return what, rec


def _delete_rq_job(conn: redis.Redis, rq_job_id: str) -> None:
    try:
        RQJob.fetch(rq_job_id, connection=conn).delete()
    except NoSuchJobError:
        pass


def purge(conn: redis.Redis, records: Records, store: BlobStore, job_id: str) -> None:
    """Forget a job entirely (retention over): files, record, webhook deliveries and RQ's job."""
    from lifecycle.webhooks import forget

    rec = records.get(job_id)
    store.delete(job_id)
    records.delete(job_id)
    forget(conn, records.ns, job_id)
    if rec is not None:
        _delete_rq_job(conn, rq_id(job_id, rec.attempt))
