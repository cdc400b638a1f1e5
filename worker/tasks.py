"""RQ job entry point, run in the work horse. A delivery carries only the job id and its attempt
token; inputs and outputs go through the blob store, every state change through
lifecycle/attempts.py (token-guarded, so a stale or superseded attempt changes nothing).

Bad input (HandspliceError) fails the job with the error's code and is never retried; so does
running out of the per-attempt memory (`limit_exceeded`). Anything else ends the attempt as an
`error`, and the state machine queues another with backoff or fails the job. Outputs are written
under the attempt's own prefix and published by the commit that points the record at them."""

from __future__ import annotations

import json
import logging
import tempfile
import time
from pathlib import Path

import redis
from rq import get_current_job
from rq.timeouts import JobTimeoutException

from api_schema.jobs import JobError
from handsplice.errors import HandspliceError
from lifecycle import attempts
from lifecycle.jobs import BODY_KEY, HAND_KEY, output_prefix, preview_key, records_for
from lifecycle.records import JobRecord, Records
from lifecycle.settings import LifecycleSettings, get_settings
from lifecycle.storage import BlobStore, local_file, make_store

log = logging.getLogger("handsplice.worker")

PROGRESS_EVERY_S = 0.25  # at most this often to Redis
PROGRESS_PAUSE_S = 5.0  # after a failed progress write, so a Redis outage does not slow the job


class _Progress:
    """Pipeline progress -> Redis, throttled, never going backwards, best-effort: an error while
    saving progress is logged and never aborts the job."""

    def __init__(self, settings: LifecycleSettings, records: Records, job_id: str, token: str):
        self.records, self.job_id, self.token = records, job_id, token
        # Its own connection with short timeouts: a hung Redis must not hold the computation.
        self.conn = redis.Redis.from_url(settings.redis_url, socket_timeout=2, socket_connect_timeout=2)
        self.last_write, self.value, self.stage, self.paused_until = 0.0, 0.0, None, 0.0

    def __call__(self, stage: str, fraction: float) -> None:
        # The pipeline's 1.0 is not the job's: storing the outputs comes after it.
        self.value = max(self.value, min(max(float(fraction), 0.0), 1.0) * 0.97)
        t = time.monotonic()
        if t < self.paused_until or (stage == self.stage and t - self.last_write < PROGRESS_EVERY_S):
            return
        self.stage, self.last_write = stage, t
        try:
            self.records.save_progress(self.job_id, self.token, stage, self.value, conn=self.conn)
        except redis.RedisError as e:
            log.warning("job %s: progress not saved (%s); the job goes on", self.job_id, e)
            self.paused_until = t + PROGRESS_PAUSE_S


def _message(err: HandspliceError, paths: dict[Path, str]) -> str:
    """The error's text, with our storage paths replaced by the caller's part and file name."""
    text = str(err)
    for path, label in paths.items():
        text = text.replace(str(path), label)
    for path, label in paths.items():
        text = text.replace(path.name, label)
    return text


def _costs(alignment: dict) -> dict:
    """The figures of the report: total and per-warp pass costs."""
    warps = alignment.get("warps") or {}
    return {"pass_costs": alignment.get("pass_costs"),
            "warps": {k: {p: w[p] for p in ("pass1", "pass2") if p in w} for k, w in warps.items()}}


def run_splice(job_id: str, token: str) -> dict:
    settings = get_settings()
    job = get_current_job()
    records, store = records_for(settings, job.connection), make_store(settings)
    rec = attempts.start(settings, records, job_id, token, worker=job.worker_name)
    if rec is None:
        log.info("job %s: attempt %s is not current (canceled, deleted, taken or re-queued); skipping", job_id, token)
        return {"skipped": True}

    def fail(code: str, message: str) -> dict:
        attempts.patiently(lambda: attempts.finish(records, job_id, token, "failed",
                                                   error=JobError(code=code, message=message)), settings.lease_s)
        return {"status": "failed", "code": code}

    try:
        return _splice(settings, records, store, rec, token, fail)
    except MemoryError:
        return fail("limit_exceeded", f"the job needed more memory than the {settings.job_max_memory_mb} MB one "
                                      "attempt may use (HANDSPLICE_JOB_MAX_MEMORY_MB raises it)")
    except JobTimeoutException:
        return fail("timeout", f"the job ran longer than its {settings.job_timeout_s} s timeout")
    except Exception as e:  # transient (storage, Redis): the state machine decides on another attempt
        log.exception("job %s: attempt %s raised", job_id, token)
        _discard(store, output_prefix(job_id, token))
        attempts.patiently(lambda: attempts.end_attempt(settings, records, job_id, token, "error", "internal_error",
                                                        f"{type(e).__name__}: {e}"), settings.lease_s)
        return {"status": "error"}


def _discard(store: BlobStore, prefix: str) -> None:
    """Delete an attempt's unpublished outputs (best-effort: the disk may be what failed)."""
    try:
        store.delete(prefix)
    except OSError as e:
        log.warning("could not delete %s: %s", prefix, e)


def _splice(settings: LifecycleSettings, records: Records, store: BlobStore, rec: JobRecord, token: str, fail) -> dict:
    from handsplice.motion.bvh import format_bvh
    from handsplice.motion.formats import SUFFIX, write_motion
    from handsplice.pipeline import splice_files
    from handsplice.report import render_report

    job_id = rec.id
    progress = _Progress(settings, records, job_id, token)
    progress("read", 0.0)
    with local_file(store, BODY_KEY.format(id=job_id)) as body, local_file(store, HAND_KEY.format(id=job_id)) as hand:
        labels = {body: f"body '{rec.body.filename}'", hand: f"hand '{rec.hand.filename}'"}
        try:
            result = splice_files(body, hand, constraints=rec.constraints, options=rec.options, progress=progress)
        except HandspliceError as e:
            log.info("job %s: bad input: %s %s", job_id, e.code, e)
            return fail(e.code, _message(e, labels))

    progress("store", 1.0)
    t0 = time.perf_counter()
    prefix = output_prefix(job_id, token)
    with tempfile.TemporaryDirectory(prefix="handsplice-") as tmp:
        out = Path(tmp) / f"result{SUFFIX[result.output_format]}"
        write_motion(result.motion, out, result.output_format, start_s=result.start_s.get("body"),
                     timecode=result.frame_timecode)
        with open(out, "rb") as f:
            store.put(f"{prefix}/result.bvh", f)
    for part, motion, fmt in (("result", result.motion, result.output_format),
                              ("hand", result.hand, result.formats.get("hand"))):
        if fmt != "bvh" and motion is not None:  # the QC page plays BVH
            store.put(preview_key(prefix, part), format_bvh(motion).encode())
    store.put(f"{prefix}/alignment.json", json.dumps(result.alignment).encode())
    plots = render_report(result)
    for name, png in plots.items():
        store.put(f"{prefix}/report/{name}", png)
    timings = {k: round(float(v), 4) for k, v in dict(result.timings).items()}
    timings["store"] = round(time.perf_counter() - t0, 4)

    done = attempts.patiently(lambda: attempts.finish(
        records, job_id, token, "succeeded", output=prefix, timings=timings, report_files=sorted(plots),
        costs=_costs(result.alignment), error=None), settings.lease_s)
    if done is None:  # canceled, deleted or superseded while we worked: these outputs were never published
        _discard(store, prefix)
        log.info("job %s: attempt %s no longer current at commit; outputs discarded", job_id, token)
        return {"skipped": True}
    return {"status": "succeeded"}
