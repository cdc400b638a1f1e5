"""Job lifecycle operations shared by the API, the workers and the cleanup: where blobs live, how
a job is enqueued, cancelled and purged."""

from __future__ import annotations

import logging

import redis
from rq import Callback, Queue, Retry
from rq.command import send_stop_job_command
from rq.exceptions import InvalidJobOperation, NoSuchJobError
from rq.job import Job as RQJob
from rq.job import JobStatus as RQStatus

from api_schema.jobs import ACTIVE_STATES, Job, JobLinks
from lifecycle.records import JobRecord, Records
from lifecycle.settings import LifecycleSettings as Settings
from lifecycle.storage import BlobStore

log = logging.getLogger("handsplice.jobs")

BODY_KEY = "{id}/input/body.bvh"
HAND_KEY = "{id}/input/hand.bvh"
RESULT_KEY = "{id}/output/result.bvh"
ALIGNMENT_KEY = "{id}/output/alignment.json"
REPORT_KEY = "{id}/output/report/{name}"

TASK = "worker.tasks.run_splice"
ON_FAILURE = "worker.tasks.on_failure"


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
        stage, progress = live_progress(conn, rec.id)
    elif rec.status == "succeeded":
        progress = 1.0
    return Job.model_validate({**rec.model_dump(), "stage": stage, "progress": progress,
                               "expires_at": records.expires_at(rec), "links": links(rec.id)})


def queue_for(settings: Settings, conn: redis.Redis) -> Queue:
    return Queue(settings.queue, connection=conn)


def enqueue(settings: Settings, conn: redis.Redis, records: Records, rec: JobRecord) -> None:
    """Record the job, then put its id (never its data) on the queue."""
    records.create(rec)
    retry = Retry(max=settings.retries, interval=settings.retry_backoff_s) if settings.retries else None
    queue_for(settings, conn).enqueue(
        TASK, rec.id, job_id=rec.id, job_timeout=settings.job_timeout_s, retry=retry,
        result_ttl=settings.retention_s, failure_ttl=settings.retention_s,
        on_failure=Callback(ON_FAILURE), description=f"splice {rec.hand.filename} onto {rec.body.filename}")


def live_progress(conn: redis.Redis, job_id: str) -> tuple[str | None, float | None]:
    """Stage and progress the worker last wrote into the RQ job's meta."""
    try:
        meta = RQJob.fetch(job_id, connection=conn).get_meta(refresh=False)
    except NoSuchJobError:
        return None, None
    return meta.get("stage"), meta.get("progress")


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


def cancel(settings: Settings, conn: redis.Redis, records: Records, store: BlobStore, job_id: str) -> JobRecord | None:
    """Cancel a queued or running job and delete its files. None if it was not active."""
    rec = records.transition(job_id, "canceled", ACTIVE_STATES)
    if rec is None:
        return None
    _stop_rq_job(conn, job_id)
    store.delete(job_id)
    return rec


def purge(conn: redis.Redis, records: Records, store: BlobStore, job_id: str) -> None:
    """Forget a job entirely: files, record, webhook deliveries and RQ's job."""
    from lifecycle.webhooks import forget

    store.delete(job_id)
    records.delete(job_id)
    forget(conn, records.ns, job_id)
    try:
        RQJob.fetch(job_id, connection=conn).delete()
    except NoSuchJobError:
        pass
