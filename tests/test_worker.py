"""Worker behaviour a caller depends on, with real burst worker processes on private queues:
transient errors are retried with backoff and then fail with a code; a timeout fails at once."""

from __future__ import annotations

import json
import subprocess
import sys
import uuid
from pathlib import Path

import redis
import pytest

from api_schema.jobs import InputFile
from conftest import REPO, service_env
from lifecycle.jobs import BODY_KEY, HAND_KEY, enqueue, records_for
from lifecycle.records import JobRecord
from service.settings import Settings
from lifecycle.storage import make_store


def settings_for(redis_url: str, tmp_path: Path, **kw) -> Settings:
    return Settings(REDIS_URL=redis_url, data_dir=tmp_path / "data", queue=f"hs-w-{uuid.uuid4().hex[:8]}", **kw)


def put_job(settings: Settings, body: Path | None, hand: Path | None, options: dict | None = None) -> str:
    store, job_id = make_store(settings), uuid.uuid4().hex
    if body:
        store.put(BODY_KEY.format(id=job_id), body.read_bytes())
    if hand:
        store.put(HAND_KEY.format(id=job_id), hand.read_bytes())
    rec = JobRecord(id=job_id, body=InputFile(filename="b.bvh", size=1), hand=InputFile(filename="h.bvh", size=1),
                    result_filename="b_spliced.bvh", options=options)
    conn = redis.Redis.from_url(settings.redis_url)
    enqueue(settings, conn, records_for(settings, conn), rec)
    return job_id


def burst(settings: Settings, tmp_path: Path, timeout: float = 120) -> str:
    # The retry policy and the timeout are the worker's (the same environment as the API's).
    env = service_env(settings.redis_url, settings.data_dir, settings.queue, retries=settings.retries,
                      retry_backoff_s=json.dumps(settings.retry_backoff_s), job_timeout_s=settings.job_timeout_s,
                      job_max_memory_mb=settings.job_max_memory_mb)
    out = subprocess.run([sys.executable, "-m", "worker", "--burst"], env=env, cwd=REPO, capture_output=True,
                         text=True, timeout=timeout)
    assert out.returncode == 0, out.stdout + out.stderr
    return out.stdout + out.stderr


def record(settings: Settings, job_id: str) -> JobRecord:
    return records_for(settings, redis.Redis.from_url(settings.redis_url)).get(job_id)


def test_transient_error_is_retried_then_fails_with_a_code(redis_url, tmp_path):
    """Inputs missing from storage (a store hiccup, not bad input): every attempt is made."""
    settings = settings_for(redis_url, tmp_path, retries=2, retry_backoff_s=[0])
    job_id = put_job(settings, None, None)
    log = burst(settings, tmp_path)
    rec = record(settings, job_id)
    assert rec.status == "failed", log
    assert rec.attempts == 3, log  # first try + 2 retries
    assert rec.error.code == "internal_error" and "FileNotFoundError" in rec.error.message


def test_timeout_fails_at_once(redis_url, tmp_path, mocap_dir):
    from test_service_e2e import long_body

    body = tmp_path / "long_body.bvh"
    body.write_bytes(long_body(mocap_dir))
    settings = settings_for(redis_url, tmp_path, retries=2, retry_backoff_s=[0], job_timeout_s=1)
    job_id = put_job(settings, body, mocap_dir / "hand_manipnet_cube_med2_rightHand.bvh",
                     {"side": "right", "endpoints": "open"})
    log = burst(settings, tmp_path)
    rec = record(settings, job_id)
    assert rec.status == "failed" and rec.error.code == "timeout", log
    assert rec.attempts == 1, "a timeout must not be retried"
    assert "1 s" in rec.error.message
    # Stopped at the limit (the alignment itself takes several seconds), not 60 s later.
    assert (rec.finished_at - rec.started_at).total_seconds() < 3.5, log


def test_worker_without_redis_url_says_what_to_do(tmp_path):
    env = {k: v for k, v in service_env("", tmp_path, "q").items() if k != "REDIS_URL"}
    out = subprocess.run([sys.executable, "-m", "worker"], env=env, cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "REDIS_URL" in out.stderr


def test_healthcheck(service):
    out = subprocess.run([sys.executable, "-m", "worker", "--check"], env=service.env, cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr


@pytest.mark.parametrize("delay", [0.0, 1.0])
def test_idle_worker_stops_promptly_on_sigterm(redis_url, tmp_path, delay):
    """docker stop / `serve` shutdown: an idle worker must not sit out RQ's 60 s pubsub poll."""
    import signal
    import time

    from conftest import wait_until

    log = tmp_path / "worker.log"
    env = service_env(redis_url, tmp_path / "data", f"hs-stop-{uuid.uuid4().hex[:8]}")
    proc = subprocess.Popen([sys.executable, "-m", "worker"], env=env, cwd=REPO, stdout=open(log, "wb"),
                            stderr=subprocess.STDOUT)
    try:
        wait_until(lambda: b"Listening on" in log.read_bytes(), 60, "the worker to listen")
        time.sleep(delay)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        proc.wait(15)
        assert time.monotonic() - t0 < 5, log.read_text()
        assert proc.returncode == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_memory_limit_fails_the_job_without_retry(redis_url, tmp_path, mocap_dir):
    """HANDSPLICE_JOB_MAX_MEMORY_MB bounds one attempt: beyond it the job fails with a code that
    names the variable, and is not retried (it would need the same memory again)."""
    from test_service_e2e import long_body

    body = tmp_path / "long_body.bvh"
    body.write_bytes(long_body(mocap_dir))
    settings = settings_for(redis_url, tmp_path, retries=2, retry_backoff_s=[0], job_max_memory_mb=16)
    job_id = put_job(settings, body, mocap_dir / "hand_manipnet_cube_med2_rightHand.bvh",
                     {"side": "right", "endpoints": "open"})
    log = burst(settings, tmp_path)
    rec = record(settings, job_id)
    assert rec.status == "failed" and rec.error.code == "limit_exceeded", (rec.error, log[-3000:])
    assert "HANDSPLICE_JOB_MAX_MEMORY_MB" in rec.error.message and rec.attempts == 1
