"""The attempt state machine on a real Redis: a job starts only once per attempt, a result counts
only while its attempt's token holds, DELETE never both cancels and deletes, enqueueing is all or
nothing, and the monitor re-queues what a vanished worker held."""

from __future__ import annotations

import threading
import time
import uuid

import pytest
import redis
from rq.job import Job as RQJob

from api_schema.jobs import InputFile
from lifecycle import attempts, jobs
from lifecycle.monitor import find_lost
from lifecycle.records import JobRecord
from lifecycle.settings import LifecycleSettings
from lifecycle.storage import LocalStore


@pytest.fixture
def env(redis_url, tmp_path):
    settings = LifecycleSettings(REDIS_URL=redis_url, data_dir=tmp_path, queue=f"hs-l-{uuid.uuid4().hex[:8]}",
                                 retries=2, retry_backoff_s=[0], lost_after_s=4)
    conn = redis.Redis.from_url(redis_url)
    return settings, conn, jobs.records_for(settings, conn), LocalStore(tmp_path / "blobs")


def new_job(settings, conn, records, **kw) -> JobRecord:
    rec = JobRecord(id=uuid.uuid4().hex, body=InputFile(filename="b.bvh", size=1),
                    hand=InputFile(filename="h.bvh", size=1), result_filename="b_spliced.bvh")
    return jobs.enqueue(settings, conn, records, rec, **kw)


def test_an_attempt_starts_once_and_only_from_queued(env):
    settings, conn, records, _ = env
    rec = new_job(settings, conn, records)
    assert attempts.start(settings, records, rec.id, "not-the-token", "w1") is None
    running = attempts.start(settings, records, rec.id, rec.attempt, "w1")
    assert running.status == "running" and running.attempts == 1 and running.worker == "w1"
    assert attempts.start(settings, records, rec.id, rec.attempt, "w2") is None  # a second delivery
    assert conn.get(attempts.lease_key(records, rec.id)).decode() == rec.attempt


def test_a_superseded_attempt_cannot_commit(env):
    settings, conn, records, _ = env
    rec = new_job(settings, conn, records)
    attempts.start(settings, records, rec.id, rec.attempt, "w1")
    again = attempts.end_attempt(settings, records, rec.id, rec.attempt, "lost", "worker_lost", "gone")
    assert again.status == "queued" and again.attempt != rec.attempt
    assert RQJob.exists(jobs.rq_id(rec.id, again.attempt), connection=conn)
    # The first run comes back and tries to publish: nothing changes.
    assert attempts.finish(records, rec.id, rec.attempt, "succeeded", output="x") is None
    assert records.get(rec.id).status == "queued" and records.get(rec.id).output is None
    attempts.start(settings, records, rec.id, again.attempt, "w2")
    done = attempts.finish(records, rec.id, again.attempt, "succeeded", output=jobs.output_prefix(rec.id, again.attempt))
    assert done.status == "succeeded" and done.attempts == 2
    assert not conn.exists(attempts.lease_key(records, rec.id))


def test_errors_are_retried_up_to_the_budget_and_a_crash_once(env):
    settings, conn, records, _ = env
    rec = new_job(settings, conn, records)
    for n in range(3):  # retries=2: three attempts, then failed
        attempts.start(settings, records, rec.id, rec.attempt, "w")
        rec = attempts.end_attempt(settings, records, rec.id, rec.attempt, "error", "internal_error", "OSError: x")
    assert rec.status == "failed" and rec.error.code == "internal_error" and rec.attempts == 3

    rec = new_job(settings, conn, records)
    for n in range(2):
        attempts.start(settings, records, rec.id, rec.attempt, "w")
        rec = attempts.end_attempt(settings, records, rec.id, rec.attempt, "crash", "worker_crashed", "signal 9")
    assert rec.status == "failed" and rec.error.code == "worker_crashed" and rec.attempts == 2 and rec.crashes == 2


def test_delete_racing_completion_either_cancels_or_deletes_never_both(env):
    settings, conn, records, store = env
    outcomes = set()
    for _ in range(20):
        rec = new_job(settings, conn, records)
        attempts.start(settings, records, rec.id, rec.attempt, "w")
        prefix = jobs.output_prefix(rec.id, rec.attempt)
        store.put(f"{prefix}/result.bvh", b"HIERARCHY")
        got = {}
        go = threading.Barrier(2)

        def commit():
            go.wait()
            got["commit"] = attempts.finish(records, rec.id, rec.attempt, "succeeded", output=prefix)

        def delete():
            go.wait()
            got["delete"] = jobs.cancel_or_delete(settings, conn, records, store, rec.id)

        threads = [threading.Thread(target=commit), threading.Thread(target=delete)]
        [t.start() for t in threads]
        [t.join() for t in threads]
        what, _ = got["delete"]
        outcomes.add(what)
        after = records.get(rec.id)
        if what == "canceled":  # DELETE came first: the run's commit was refused
            assert got["commit"] is None and after.status == "canceled"
        else:  # the job had finished: DELETE deleted it, record and files
            assert got["commit"].status == "succeeded" and after is None
        assert not store.exists(f"{prefix}/result.bvh")
    assert outcomes <= {"canceled", "deleted"}


def test_enqueue_is_all_or_nothing(env, monkeypatch):
    settings, conn, records, _ = env
    idem = f"{settings.queue}:idem:k1"

    def broken_push(*a, **k):
        raise redis.ConnectionError("Redis went away mid-enqueue")

    monkeypatch.setattr(jobs, "push_attempt", broken_push)
    with pytest.raises(redis.ConnectionError):
        new_job(settings, conn, records, idempotency_key=idem)
    assert records.list(None, 0, 10) == ([], 0) and not conn.exists(idem)  # no record that cannot run
    monkeypatch.undo()

    first = new_job(settings, conn, records, idempotency_key=idem)  # the client's retry
    assert conn.get(idem).decode() == first.id
    with pytest.raises(jobs.Duplicate) as dup:
        new_job(settings, conn, records, idempotency_key=idem)
    assert dup.value.rec.id == first.id and records.list(None, 0, 10)[1] == 1


def test_monitor_requeues_an_attempt_whose_lease_lapsed_and_leaves_live_ones(env):
    settings, conn, records, _ = env
    alive, dead = new_job(settings, conn, records), new_job(settings, conn, records)
    for rec in (alive, dead):
        attempts.start(settings, records, rec.id, rec.attempt, "w")
    conn.delete(attempts.lease_key(records, dead.id))  # its worker stopped renewing it
    assert find_lost(settings, records) == {"running": 1, "queued": 0}
    assert records.get(alive.id).status == "running"
    requeued = records.get(dead.id)
    assert requeued.status == "queued" and requeued.attempt != dead.attempt and requeued.last_error.startswith("worker_lost")
    assert RQJob.exists(jobs.rq_id(dead.id, requeued.attempt), connection=conn)


def test_monitor_requeues_a_delivery_lost_before_it_started(env):
    settings, conn, records, _ = env
    rec = new_job(settings, conn, records)
    RQJob.fetch(jobs.rq_id(rec.id, rec.attempt), connection=conn).delete()  # e.g. taken by a worker that died
    assert find_lost(settings, records)["queued"] == 0  # not yet: it may just be waiting
    assert find_lost(settings, records, at=time.time() + settings.lost_after_s + 1)["queued"] == 1
    again = records.get(rec.id)
    assert again.status == "queued" and again.attempt != rec.attempt
    assert RQJob.fetch(jobs.rq_id(rec.id, again.attempt), connection=conn).get_status() == "queued"


def test_monitor_requeues_a_delivery_a_dying_worker_took_off_the_queue(env):
    """A worker's BLMOVE moves the delivery to RQ's intermediate queue; the worker dies before
    starting it. RQ still says `queued`, but nobody will run it: the monitor queues a new attempt."""
    from rq import Queue

    settings, conn, records, _ = env
    rec = new_job(settings, conn, records)
    queue = Queue(settings.queue, connection=conn)
    rq_job = jobs.rq_id(rec.id, rec.attempt)
    assert conn.lmove(queue.key, queue.intermediate_queue.key, "RIGHT", "LEFT").decode() == rq_job
    assert RQJob.fetch(rq_job, connection=conn).get_status() == "queued"
    assert find_lost(settings, records)["queued"] == 0  # not yet: a live worker may be starting it
    assert find_lost(settings, records, at=time.time() + settings.lost_after_s + 1)["queued"] == 1
    again = records.get(rec.id)
    assert again.status == "queued" and again.attempt != rec.attempt
    assert conn.lpos(queue.key, jobs.rq_id(rec.id, again.attempt)) is not None
    assert attempts.start(settings, records, rec.id, rec.attempt, "late worker") is None  # the stranded one is void


def test_progress_is_best_effort(env):
    from worker.tasks import _Progress

    settings, conn, records, _ = env
    rec = new_job(settings, conn, records)
    attempts.start(settings, records, rec.id, rec.attempt, "w")
    _Progress(settings, records, rec.id, rec.attempt)("pass1", 0.5)
    assert records.progress(records.get(rec.id)) == ("pass1", 0.485)
    gone = settings.model_copy(update={"redis_url": "redis://127.0.0.1:1/0"})  # nothing listens there
    broken = _Progress(gone, jobs.records_for(gone, redis.Redis.from_url(gone.redis_url)), rec.id, rec.attempt)
    broken("pass2", 0.7)  # logged, not raised
    broken("splice", 0.8)  # paused: no second wait on a dead Redis
