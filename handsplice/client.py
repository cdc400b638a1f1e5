"""A Python client for the handsplice service (API v1), for pipelines.

    from handsplice.client import Client

    with Client("http://render-node:8000", api_key="...") as hs:
        job = hs.submit("take12_body.bvh", "take12_hands.bvh", options={"side": "right"},
                        metadata={"shot": "sh010", "take": 12}, idempotency_key="sh010-12")
        job = hs.wait(job.id, timeout=600)
        if job.status == "succeeded":
            hs.download_result(job.id, "take12_spliced.bvh")

Answers are the `api_schema` models (`Job`, `JobList`). Every error answer raises an `ApiError`
subclass carrying the server's `code` and `message` (plain `{"code", "message"}` bodies and RFC 9457
problem details alike). Reads, and submissions that carry an idempotency key, are retried when the
service says it is busy (429/503, honouring `Retry-After`) or cannot be reached."""

from __future__ import annotations

import json
import os
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any, BinaryIO, Callable, Iterator, Union

import httpx
from pydantic import BaseModel

from api_schema.jobs import TERMINAL_STATES, Job, JobList

FileLike = Union[str, os.PathLike, tuple[str, Union[bytes, BinaryIO]]]
JsonPart = Union[dict[str, Any], BaseModel, None]

RETRY_STATUSES = (429, 502, 503, 504)
MAX_RETRY_AFTER_S = 60.0


class ApiError(Exception):
    """The service answered with an error. `code` is the server's machine-readable reason."""

    def __init__(self, status: int, code: str, message: str, *, part: str | None = None,
                 job_status: str | None = None, body: Any = None):
        super().__init__(f"{code}: {message}")
        self.status, self.code, self.message, self.part = status, code, message, part
        self.job_status, self.body = job_status, body


class InputRejected(ApiError):
    """400/413/415/422: the service refused what was sent (a file, a JSON part, a header)."""


class Unauthorized(ApiError):
    """401/403: no API key, a wrong one, or one not allowed to do this."""


class NotFound(ApiError):
    """404/410: no such job (never existed, deleted, past retention) or its file is gone."""


class Conflict(ApiError):
    """409: the job is not in a state that allows this (e.g. the result of an unfinished job)."""


class ServerError(ApiError):
    """5xx, or a 429 that outlasted the retries: the service is down, overloaded or broken."""


class WaitTimeout(TimeoutError):
    """wait() ran out of time; `job` is the job as last seen."""

    def __init__(self, job: Job, timeout: float):
        super().__init__(f"job {job.id} still {job.status} after {timeout:g} s")
        self.job = job


def _error_class(status: int) -> type[ApiError]:
    if status in (401, 403):
        return Unauthorized
    if status in (404, 410):
        return NotFound
    if status == 409:
        return Conflict
    if 400 <= status < 500 and status != 429:
        return InputRejected
    return ServerError


def error_from_response(r: httpx.Response) -> ApiError:
    """The typed error of an error answer: `code` and `message` (or `detail`) from the JSON body,
    whichever form it has; a made-up `http_<status>` code when the body is not ours (a proxy's)."""
    try:
        body = r.json()
    except ValueError:
        body = None
    if not isinstance(body, dict):
        body = {}
    code = body.get("code") or f"http_{r.status_code}"
    message = body.get("message") or body.get("detail") or body.get("title") or r.text.strip()[:300] or r.reason_phrase
    if not isinstance(message, str):
        message = json.dumps(message)
    job_status = body.get("job_status") or (body.get("status") if isinstance(body.get("status"), str) else None)
    return _error_class(r.status_code)(r.status_code, str(code), message, part=body.get("part"),
                                       job_status=job_status, body=body or r.text)


def retry_after(r: httpx.Response) -> float | None:
    """Seconds the answer asks us to wait (`Retry-After`: delta-seconds or an HTTP date)."""
    value = r.headers.get("retry-after")
    if not value:
        return None
    try:
        return max(0.0, float(value))
    except ValueError:
        from email.utils import parsedate_to_datetime

        try:
            return max(0.0, parsedate_to_datetime(value).timestamp() - time.time())
        except (TypeError, ValueError):
            return None


def _json_part(value: JsonPart) -> str | None:
    if value is None:
        return None
    if isinstance(value, BaseModel):
        return value.model_dump_json(exclude_unset=True)
    return json.dumps(value)


class Client:
    """handsplice API v1 over HTTP. `base_url` like `http://host:8000`; `api_key` is sent as
    `Authorization: Bearer <key>`. Use as a context manager, or call close()."""

    def __init__(self, base_url: str, api_key: str | None = None, *, timeout: float = 60.0, retries: int = 4,
                 transport: httpx.BaseTransport | None = None):
        headers = {"Authorization": f"Bearer {api_key}"} if api_key else {}
        self.retries = retries
        self.http = httpx.Client(base_url=base_url.rstrip("/"), headers=headers, transport=transport,
                                 timeout=httpx.Timeout(timeout, connect=10.0))

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.http.close()

    # ------------------------------------------------------------ transport

    def _send(self, method: str, url: str, *, retry: bool = True, stream: bool = False, files=None,
              **kw) -> httpx.Response:
        """One request; retried (when `retry`) on 429/5xx-busy and transport errors, waiting what
        the server asks (`Retry-After`) or a growing backoff. Error answers raise ApiError.
        `files` is a callable making the multipart files afresh for each attempt."""
        attempt = 0
        while True:
            try:
                with ExitStack() as stack:
                    sent = {**kw, "files": files(stack)} if files else kw
                    r = self.http.send(self.http.build_request(method, url, **sent), stream=stream)
            except httpx.TransportError:
                if not retry or attempt >= self.retries:
                    raise
                wait = min(0.5 * 2 ** attempt, 10.0)
            else:
                if r.status_code < 400:
                    return r
                if stream:
                    r.read()
                    r.close()
                if not retry or r.status_code not in RETRY_STATUSES or attempt >= self.retries:
                    raise error_from_response(r)
                asked = retry_after(r)
                wait = min(asked if asked is not None else 0.5 * 2 ** attempt, MAX_RETRY_AFTER_S)
            attempt += 1
            time.sleep(wait)

    def _job(self, r: httpx.Response) -> Job:
        return Job.model_validate(r.json())

    # ------------------------------------------------------------ jobs

    def submit(self, body: FileLike, hand: FileLike, *, constraints: JsonPart = None, options: JsonPart = None,
               metadata: dict[str, Any] | None = None, notify: JsonPart = None,
               idempotency_key: str | None = None) -> Job:
        """POST /v1/jobs. `body`/`hand`: a path, or `(filename, bytes or file)`. With an
        `idempotency_key`, a retried or repeated submission returns the job the first one made."""
        fields = {"constraints": _json_part(constraints), "options": _json_part(options),
                  "metadata": _json_part(metadata), "notify": _json_part(notify)}
        data = {k: v for k, v in fields.items() if v is not None}

        def files(stack: ExitStack) -> dict:
            out = {}
            for name, given in (("body", body), ("hand", hand)):
                if isinstance(given, tuple):
                    filename, content = given
                    if hasattr(content, "seek"):
                        content.seek(0)
                    out[name] = (filename, content)
                else:
                    path = Path(given)
                    out[name] = (path.name, stack.enter_context(open(path, "rb")))
            return out

        headers = {"Idempotency-Key": idempotency_key} if idempotency_key else {}
        r = self._send("POST", "/v1/jobs", retry=idempotency_key is not None, files=files, data=data,
                       headers=headers)
        return self._job(r)

    def get(self, job_id: str) -> Job:
        """GET /v1/jobs/{id}."""
        return self._job(self._send("GET", f"/v1/jobs/{job_id}"))

    def wait(self, job_id: str, timeout: float | None = None, *, poll_s: float = 0.25, max_poll_s: float = 2.0,
             on_poll: Callable[[Job], None] | None = None) -> Job:
        """Poll until the job is succeeded, failed or canceled and return it (a failed job is
        returned, not raised: its `error` says why). Between polls it waits what the service asks
        (`Retry-After`), else a backoff from `poll_s` to `max_poll_s`. WaitTimeout after `timeout` s.
        `on_poll` sees the job after every poll (a progress bar)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        delay = poll_s
        while True:
            r = self._send("GET", f"/v1/jobs/{job_id}")
            job = self._job(r)
            if on_poll is not None:
                on_poll(job)
            if job.status in TERMINAL_STATES:
                return job
            asked = retry_after(r)
            pause = min(asked, MAX_RETRY_AFTER_S) if asked is not None else delay
            delay = min(delay * 1.5, max_poll_s)
            if deadline is not None:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise WaitTimeout(job, timeout)
                pause = min(pause, left)
            time.sleep(pause)

    def download_result(self, job_id: str, path: str | os.PathLike) -> Path:
        """Write the spliced file to `path` (into it, under the server's file name, if it is a
        folder). Written to a temporary file first: `path` is never left half-written."""
        return self._download(f"/v1/jobs/{job_id}/result", Path(path))

    def download_alignment(self, job_id: str, path: str | os.PathLike) -> Path:
        return self._download(f"/v1/jobs/{job_id}/alignment", Path(path))

    def _download(self, url: str, path: Path) -> Path:
        r = self._send("GET", url, stream=True)
        try:
            if path.is_dir():
                path = path / _attachment_name(r, default=url.rstrip("/").rsplit("/", 2)[-2])
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".part")
            try:
                with os.fdopen(fd, "wb") as out:
                    for chunk in r.iter_bytes(1 << 20):
                        out.write(chunk)
                os.replace(tmp, path)
            except BaseException:
                Path(tmp).unlink(missing_ok=True)
                raise
        finally:
            r.close()
        return path

    def alignment(self, job_id: str) -> dict[str, Any]:
        """The alignment JSON (as `handsplice splice --alignment` writes it)."""
        return self._send("GET", f"/v1/jobs/{job_id}/alignment").json()

    def report(self, job_id: str) -> dict[str, Any]:
        """Costs, timings and plot links."""
        return self._send("GET", f"/v1/jobs/{job_id}/report").json()

    def cancel(self, job_id: str) -> Job | None:
        """Cancel a queued or running job (returns it, now canceled); a finished job is deleted
        (returns None)."""
        r = self._send("DELETE", f"/v1/jobs/{job_id}")
        return None if r.status_code == 204 else self._job(r)

    def jobs(self, status: str | None = None, *, page_size: int = 100) -> Iterator[Job]:
        """Every job (newest first), optionally of one status, following the pages to the end."""
        params: dict[str, Any] | None = {"limit": page_size, "offset": 0, **({"status": status} if status else {})}
        url: str | None = "/v1/jobs"
        seen: set[str] = set()
        while url:
            page = JobList.model_validate(self._send("GET", url, params=params).json())
            for job in page.jobs:
                if job.id not in seen:  # a job created meanwhile shifts the pages by one
                    seen.add(job.id)
                    yield job
            url, params = page.links.next, None

    def deliveries(self, job_id: str) -> dict[str, Any]:
        """Webhook deliveries of the job: attempts and the receiver's answers."""
        return self._send("GET", f"/v1/jobs/{job_id}/deliveries").json()


def _attachment_name(r: httpx.Response, default: str) -> str:
    from email.message import Message

    m = Message()
    m["content-disposition"] = r.headers.get("content-disposition", "")
    name = m.get_param("filename", header="content-disposition")
    return Path(str(name)).name if name else default
