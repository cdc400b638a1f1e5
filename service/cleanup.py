"""Retention: delete what outlived HANDSPLICE_RETENTION_S, and blobs no record owns. (Attempts
whose worker is gone are the monitor's: lifecycle/monitor.py.)"""

from __future__ import annotations

import logging
import time

import redis

from lifecycle import jobs
from lifecycle.records import Records
from lifecycle.storage import BlobStore, job_ids

log = logging.getLogger("handsplice.cleanup")

ORPHAN_MIN_AGE_S = 3600  # a folder without a record may be an upload in progress


def run_cleanup(conn: redis.Redis, records: Records, store: BlobStore, at: float | None = None) -> dict[str, int]:
    t = time.time() if at is None else at
    done = {"expired": 0, "orphans": 0, "partials": 0}
    for job_id in records.expired_ids(t):
        jobs.purge(conn, records, store, job_id)
        done["expired"] += 1
    for job_id, mtime in job_ids(store).items():
        if mtime < t - max(records.retention_s, ORPHAN_MIN_AGE_S) and records.get(job_id) is None:
            store.delete(job_id)
            done["orphans"] += 1
    sweep = getattr(store, "sweep", None)  # local stores: files of writes a killed process left
    if sweep is not None:
        done["partials"] = sweep(ORPHAN_MIN_AGE_S - (t - time.time()))
    if any(done.values()):
        log.info("cleanup: %s", done)
    return done
