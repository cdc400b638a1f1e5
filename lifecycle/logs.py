"""Logs as one JSON object per line, for API and workers, carrying the request id and job id of
whatever is being handled (context variables, set by service.middleware and by the worker)."""

from __future__ import annotations

import json
import logging
import sys
import time
from contextvars import ContextVar

request_id: ContextVar[str | None] = ContextVar("request_id", default=None)
job_id: ContextVar[str | None] = ContextVar("job_id", default=None)

_STANDARD = set(vars(logging.makeLogRecord({}))) | {"message", "asctime", "taskName"}


def _current_rq_job_id() -> str | None:
    """In a work horse, RQ knows the job it runs; no need for the task to say it."""
    rq_job = sys.modules.get("rq.job")
    if rq_job is None:
        return None
    try:
        job = rq_job.get_current_job()
    except Exception:  # no connection, not in a horse
        return None
    return job.id if job is not None else None


class JsonFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        out = {"ts": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created)) + f".{int(record.msecs):03d}Z",
               "level": record.levelname.lower(), "logger": record.name, "msg": record.getMessage()}
        rid = request_id.get()
        jid = job_id.get() or _current_rq_job_id()
        if rid:
            out["request_id"] = rid
        if jid:
            out["job_id"] = jid
        for k, v in vars(record).items():  # extra={...} fields
            if k not in _STANDARD and not k.startswith("_"):
                out[k] = v
        if record.exc_info:
            out["exc"] = self.formatException(record.exc_info)
        return json.dumps(out, default=str, ensure_ascii=False)


def configure(level: str = "info") -> None:
    """Root logger -> stderr, JSON lines; uvicorn's and RQ's loggers go through it too."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonFormatter())
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level.upper())
    for name in ("uvicorn", "uvicorn.error", "uvicorn.access", "rq.worker", "rq"):
        lg = logging.getLogger(name)
        lg.handlers[:] = []
        lg.propagate = True
