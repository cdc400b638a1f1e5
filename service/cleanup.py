"""Retention: delete what outlived HANDSPLICE_RETENTION_S, and repair records RQ left behind."""

from __future__ import annotations

import logging
import time

import redis
from rq.exceptions import NoSuchJobError
from rq.job import Job as RQJob
from rq.job import JobStatus as RQStatus

from lifecycle import jobs
from lifecycle.records import Records
from lifecycle.storage import BlobStore, job_ids

log = logging.getLogger("handsplice.cleanup")

GRACE_S = 120  # records younger than this may still be between create() and enqueue()
ORPHAN_MIN_AGE_S = 3600  # a folder without a record may be an upload in progress


def run_cleanup(conn: redis.Redis, records: Records, store: BlobStore, at: float | None = None) -> dict[str, int]:
    t = time.time() if at is None else at
    done = {"expired": 0, "orphans": 0, "repaired": 0}
    for job_id in records.expired_ids(t):
        jobs.purge(conn, records, store, job_id)
        done["expired"] += 1
    for job_id, mtime in job_ids(store).items():
        if mtime < t - max(records.retention_s, ORPHAN_MIN_AGE_S) and records.get(job_id) is None:
            store.delete(job_id)
            done["orphans"] += 1
    for job_id in records.active_ids():
        rec = records.get(job_id)
        if rec is None or rec.created_at.timestamp() > t - GRACE_S:
            continue
        try:
            status = RQJob.fetch(job_id, connection=conn).get_status()
        except NoSuchJobError:
            status = None
        if status in (None, RQStatus.FAILED, RQStatus.STOPPED, RQStatus.CANCELED, RQStatus.FINISHED):
            # RQ is done with it but nobody told the record (e.g. a worker killed mid-update).
            records.transition(job_id, "failed", ("queued", "running"), error={
                "code": "worker_lost", "message": f"the job was lost by its worker (queue state: {status})"})
            done["repaired"] += 1
    if any(done.values()):
        log.info("cleanup: %s", done)
    return done
