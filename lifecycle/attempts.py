"""The attempt state machine: how a job moves between states without losing work or running twice.

    queued --start(token)--> running --finish(token)--> succeeded | failed
       ^                        |
       +----retry(token)--------+   (a transient error, a crashed work horse, a lost worker)
    queued | running --DELETE--> canceled          (lifecycle/jobs.cancel_or_delete)

Every queued attempt has a token (in the record, and in the RQ job that delivers it). A worker
starts a job only from `queued` and only with the current token; while it runs, its worker renews
a lease (a Redis key holding the token, expiring after `lease_s`). Every later step, commit
included, holds only if the token is still the record's: a stale delivery, a run that outlived
its lease and was re-queued, or one canceled meanwhile, changes nothing. Each step is one Redis
transaction (lifecycle/records.atomically). The API's monitor (lifecycle/monitor.py) re-queues or
fails attempts whose lease lapsed."""

from __future__ import annotations

import logging
import time
from typing import Callable, Literal, TypeVar

import redis
from redis.client import Pipeline

from api_schema.jobs import ACTIVE_STATES, JobError
from lifecycle.jobs import new_token, push_attempt
from lifecycle.records import JobRecord, Records, atomically, now
from lifecycle.settings import LifecycleSettings

log = logging.getLogger("handsplice.attempts")

# Why an attempt ended without a result, and whether another attempt may follow:
#   error: the code raised (transient: storage, Redis); retried with backoff up to `retries`.
#   crash: the work horse was killed by a signal (out of memory, segfault); retried once at most.
#   lost: the worker vanished (killed, machine gone; found by the monitor) or never started a
#         delivered attempt; retried up to `retries`.
#   interrupted: the worker was stopped (deploy, shutdown) before the job ended; as lost.
Ending = Literal["error", "crash", "lost", "interrupted"]

_RENEW = """
if redis.call('GET', KEYS[1]) == ARGV[1] then
  return redis.call('PEXPIRE', KEYS[1], ARGV[2])
end
return 0
"""

T = TypeVar("T")


def lease_key(records: Records, job_id: str) -> str:
    return f"{records.ns}:lease:{job_id}"


def start(settings: LifecycleSettings, records: Records, job_id: str, token: str, worker: str | None) -> JobRecord | None:
    """Claim the attempt: queued -> running, with a fresh lease. None if `token` is not the
    current attempt's (canceled, deleted, already taken, or superseded by a re-queue)."""

    def change(rec: JobRecord) -> JobRecord | None:
        if rec.status != "queued" or rec.attempt != token:
            return None
        rec.status, rec.attempts, rec.started_at, rec.worker = "running", rec.attempts + 1, now(), worker
        return rec

    def then(p: Pipeline, old: JobRecord, new: JobRecord) -> None:
        p.set(lease_key(records, job_id), token, px=int(settings.lease_s * 1000))
        p.delete(records.progress_key(job_id))

    return records.update(job_id, change, then)


def renew(settings: LifecycleSettings, records: Records, job_id: str, token: str) -> bool:
    """Extend the lease of attempt `token`; False if it is not held any more."""
    return bool(records.conn.eval(_RENEW, 1, lease_key(records, job_id), token, int(settings.lease_s * 1000)))


def finish(records: Records, job_id: str, token: str, status: Literal["succeeded", "failed"], **fields) -> JobRecord | None:
    """Commit the end of running attempt `token` (with `fields`, e.g. output, error); None, and
    nothing changed, if the token no longer holds."""

    def change(rec: JobRecord) -> JobRecord | None:
        if rec.status != "running" or rec.attempt != token:
            return None
        rec.status, rec.finished_at = status, now()
        for k, v in fields.items():
            setattr(rec, k, v)
        return rec

    return records.update(job_id, change, lambda p, old, new: p.delete(lease_key(records, job_id)))


def end_attempt(settings: LifecycleSettings, records: Records, job_id: str, token: str, ending: Ending,
                code: str, message: str, only_if_lapsed: bool = False) -> JobRecord | None:
    """Attempt `token` ended without a result: queue the next attempt if the budget allows
    (`retries`; at most one after a crash), else fail the job with `code`. With `only_if_lapsed`
    (the monitor) nothing happens while the attempt's lease is still held. None if the token is
    no longer current (or the lease is held)."""
    lease = lease_key(records, job_id)

    def plan(p: Pipeline):
        rec = records.read(p, job_id)
        if rec is None or rec.status not in ACTIVE_STATES or rec.attempt != token:
            return None
        if only_if_lapsed and p.exists(lease):
            return None
        new = rec.model_copy(deep=True)
        again = rec.attempts <= settings.retries
        if ending == "crash":
            new.crashes += 1
            again = again and rec.crashes == 0
        if again:
            new.status, new.attempt, new.queued_at, new.worker = "queued", new_token(), now(), None
            new.last_error = f"{code}: {message}"
        else:
            new.status, new.finished_at = "failed", now()
            new.error = JobError(code=code, message=message)
        delay = backoff(settings, rec.attempts) if ending == "error" else 0

        def write(p: Pipeline) -> None:
            records.write(p, rec, new)
            p.delete(lease)
            if new.status == "queued":
                push_attempt(p, records.conn, settings, new, delay)

        return (rec, new), write

    done = atomically(records.conn, (records.key(job_id), lease), plan)
    new = done[1] if done else None
    if done is not None:
        records.committed(*done)
        if new.status == "queued":
            log.warning("job %s: attempt %s ended (%s: %s); attempt %s queued", job_id, token, code, message, new.attempt)
        else:
            log.error("job %s: failed for good: %s (%s)", job_id, code, message)
    return new


def backoff(settings: LifecycleSettings, attempts: int) -> float:
    """Wait before the next attempt after `attempts` attempts ended in errors."""
    waits = settings.retry_backoff_s
    return float(waits[min(max(attempts - 1, 0), len(waits) - 1)])


def patiently(step: Callable[[], T], for_s: float) -> T:
    """Run a Redis step, retrying connection errors for up to `for_s` seconds (a Redis restart
    must not throw away a finished computation); then the error is raised."""
    deadline, wait = time.monotonic() + for_s, 0.2
    while True:
        try:
            return step()
        except (redis.ConnectionError, redis.TimeoutError) as e:
            if time.monotonic() + wait > deadline:
                raise
            log.warning("redis unavailable (%s); retrying in %.1f s", e, wait)
            time.sleep(wait)
            wait = min(wait * 2, 2.0)
