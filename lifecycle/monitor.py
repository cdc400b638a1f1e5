"""The lost-attempt monitor (run by the API every `monitor_s`): finds attempts whose worker is gone
and re-queues or fails them, so no job stays queued or running past HANDSPLICE_LOST_AFTER_S
after its worker vanished.

- running, lease lapsed: the worker stopped renewing it (killed, machine gone, Redis lost it).
- queued for longer than lost_after_s, and RQ no longer holds its delivery waiting (a worker
  took it and died before starting it, or the delivery was lost). A delivery a worker took off
  the queue but never started sits in RQ's intermediate queue still saying `queued`: that is
  not waiting either."""

from __future__ import annotations

import logging
import time

import redis
from rq import Queue
from rq.exceptions import NoSuchJobError
from rq.job import Job as RQJob
from rq.job import JobStatus as RQStatus

from lifecycle import attempts
from lifecycle.jobs import rq_id
from lifecycle.records import Records
from lifecycle.settings import LifecycleSettings

log = logging.getLogger("handsplice.monitor")

WAITING = (RQStatus.QUEUED, RQStatus.SCHEDULED, RQStatus.DEFERRED)


def _delivery(conn: redis.Redis, job_id: str, token: str | None, t: float, lost_after_s: float) -> tuple[bool, str | None]:
    """(still in hand, RQ's status): waiting in the queue, or taken by a worker only just now."""
    try:
        job = RQJob.fetch(rq_id(job_id, token), connection=conn)
    except NoSuchJobError:
        return False, None
    status = job.get_status()
    if status == RQStatus.QUEUED and _taken_not_started(conn, job):
        return False, "taken off the queue by a worker that never started it"
    if status in WAITING:
        return True, status
    taken = job.started_at.timestamp() if status == RQStatus.STARTED and job.started_at else None
    return taken is not None and taken > t - lost_after_s, status


def _taken_not_started(conn: redis.Redis, job: RQJob) -> bool:
    queue = Queue(job.origin, connection=conn)
    return conn.lpos(queue.intermediate_queue.key, job.id) is not None and job.id not in queue.started_job_registry


def find_lost(settings: LifecycleSettings, records: Records, at: float | None = None) -> dict[str, int]:
    """One pass; returns how many attempts it re-queued or failed, by the state they were in."""
    t = time.time() if at is None else at
    done = {"running": 0, "queued": 0}
    conn = records.conn
    for job_id in records.ids_in("running"):
        rec = records.get(job_id)
        if rec is None or rec.status != "running" or conn.exists(attempts.lease_key(records, job_id)):
            continue
        if attempts.end_attempt(settings, records, job_id, rec.attempt, "lost", "worker_lost",
                                f"the worker running the job ({rec.worker}) stopped responding", only_if_lapsed=True):
            done["running"] += 1
    for job_id in records.ids_in("queued"):
        rec = records.get(job_id)
        if rec is None or rec.status != "queued":
            continue
        since = (rec.queued_at or rec.created_at).timestamp()
        if since > t - settings.lost_after_s:
            continue
        in_hand, status = _delivery(conn, job_id, rec.attempt, t, settings.lost_after_s)
        if in_hand:
            continue
        if attempts.end_attempt(settings, records, job_id, rec.attempt, "lost", "worker_lost",
                                f"the job's delivery to a worker was lost (queue state: {status})"):
            done["queued"] += 1
    if any(done.values()):
        log.warning("lost attempts: %s", done)
    return done
