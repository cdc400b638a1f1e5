"""RQ job entry points. A job gets only its id; inputs and outputs go through the blob store.

Bad input (HandspliceError) ends the job as failed with the error's code and is never retried:
the job returns normally, so RQ does not retry it. Anything else raises; RQ then retries it with
backoff (transient: storage hiccup, lost worker) and `on_failure` keeps our record in step."""

from __future__ import annotations

import json
import logging
import tempfile
import time
from pathlib import Path

from rq import get_current_job
from rq.exceptions import AbandonedJobError
from rq.timeouts import JobTimeoutException

from handsplice.errors import HandspliceError
from lifecycle.jobs import ALIGNMENT_KEY, BODY_KEY, HAND_KEY, REPORT_KEY, RESULT_KEY, records_for
from lifecycle.settings import get_settings
from lifecycle.storage import local_file, make_store

log = logging.getLogger("handsplice.worker")

PROGRESS_EVERY_S = 0.25  # at most this often to Redis


class _Progress:
    """Pipeline progress -> RQ job meta, throttled, never going backwards."""

    def __init__(self, job):
        self.job, self.last_write, self.value, self.stage = job, 0.0, 0.0, None

    def __call__(self, stage: str, fraction: float) -> None:
        # The pipeline's 1.0 is not the job's: storing the outputs comes after it.
        self.value = max(self.value, min(max(float(fraction), 0.0), 1.0) * 0.97)
        t = time.monotonic()
        if stage != self.stage or t - self.last_write >= PROGRESS_EVERY_S:
            self.stage, self.last_write = stage, t
            self.job.meta.update(stage=stage, progress=round(self.value, 4))
            self.job.save_meta()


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


def run_splice(job_id: str) -> dict:
    from handsplice.motion.formats import SUFFIX, write_motion
    from handsplice.pipeline import splice_files
    from handsplice.report import render_report

    settings = get_settings()
    job = get_current_job()
    records, store = records_for(settings, job.connection), make_store(settings)
    rec = records.start(job_id)
    if rec is None:
        log.info("job %s: not active any more (canceled or deleted), skipping", job_id)
        return {"skipped": True}
    progress = _Progress(job)
    progress("read", 0.0)
    ids = {"id": job_id}
    with local_file(store, BODY_KEY.format(**ids)) as body, local_file(store, HAND_KEY.format(**ids)) as hand:
        labels = {body: f"body '{rec.body.filename}'", hand: f"hand '{rec.hand.filename}'"}
        try:
            result = splice_files(body, hand, constraints=rec.constraints, options=rec.options, progress=progress)
        except HandspliceError as e:
            records.transition(job_id, "failed", ("running",), error={"code": e.code, "message": _message(e, labels)})
            log.info("job %s: bad input: %s %s", job_id, e.code, e)
            return {"status": "failed", "code": e.code}

    progress("store", 1.0)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="handsplice-") as tmp:
        out = Path(tmp) / f"result{SUFFIX[result.output_format]}"
        write_motion(result.motion, out, result.output_format, start_s=result.start_s.get("body"))
        with open(out, "rb") as f:
            store.put(RESULT_KEY.format(**ids), f)
    store.put(ALIGNMENT_KEY.format(**ids), json.dumps(result.alignment).encode())
    plots = render_report(result)
    for name, png in plots.items():
        store.put(REPORT_KEY.format(id=job_id, name=name), png)
    timings = {k: round(float(v), 4) for k, v in dict(result.timings).items()}
    timings["store"] = round(time.perf_counter() - t0, 4)

    done = records.transition(job_id, "succeeded", ("running",), timings=timings, report_files=sorted(plots),
                              costs=_costs(result.alignment), error=None)
    if done is None:  # canceled while we worked: leave nothing behind
        store.delete(job_id)
        return {"skipped": True}
    job.meta.update(stage=None, progress=1.0)
    job.save_meta()
    return {"status": "succeeded"}


def _after_crash(job, code: str, message: str) -> None:
    """Record a failure that RQ handles (retry or give up). Runs wherever RQ noticed it."""
    settings = get_settings()
    records = records_for(settings, job.connection)
    if job.should_retry:
        records.transition(job.id, "queued", ("running", "queued"), last_error=f"{code}: {message}")
        log.warning("job %s: %s (%s); will retry, %s left", job.id, code, message, job.retries_left)
    else:
        records.transition(job.id, "failed", ("running", "queued"), error={"code": code, "message": message})
        log.error("job %s: failed for good: %s (%s)", job.id, code, message)


def on_failure(job, connection, exc_type, exc_value, tb) -> None:
    """RQ failure callback: the job raised, timed out, or its worker vanished."""
    if exc_type is not None and issubclass(exc_type, JobTimeoutException):
        # A timeout would time out again: fail now instead of burning the retries.
        job.retries_left = 0
        stage = job.get_meta(refresh=True).get("stage")
        _after_crash(job, "timeout", f"the job ran longer than its {job.timeout} s timeout (stage: {stage})")
    elif exc_type is not None and issubclass(exc_type, AbandonedJobError):
        _after_crash(job, "worker_lost", "the worker running this job stopped responding")
    else:
        _after_crash(job, "internal_error", f"{getattr(exc_type, '__name__', exc_type)}: {exc_value}")


def on_horse_killed(job, retpid, ret_val, rusage) -> None:
    """Worker hook: the work horse died (out of memory, killed) without reaching on_failure."""
    _after_crash(job, "worker_crashed", f"the process running the job died (wait status {ret_val})")
