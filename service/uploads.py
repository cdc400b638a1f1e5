"""Streaming multipart reader for POST /v1/jobs.

Starlette's form parser spools every file to a temp file first and learns the size only at the
end; this writes `body` and `hand` straight into the blob store as the bytes arrive (memory stays
flat for any size) and stops at the first byte over the limit. The parser, and so every write
to the store (a local fsync, an S3 part upload), runs in the thread pool: a slow store holds up
this upload, never the event loop that serves everyone else."""

from __future__ import annotations

import asyncio
import time
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import PurePosixPath, PureWindowsPath

from python_multipart.multipart import MultipartParser, parse_options_header
from starlette.concurrency import run_in_threadpool
from starlette.requests import ClientDisconnect, Request

from api_schema.jobs import InputFile
from service import metrics
from service.errors import ApiError, storage_error
from service.settings import Settings
from lifecycle.storage import BlobStore

FILE_PARTS = ("body", "hand")
FIELD_PARTS = ("constraints", "options", "metadata", "from_job", "notify")
HOW = "send multipart/form-data with parts body and hand, e.g. curl -F body=@body.bvh -F hand=@hand.bvh"


@dataclass
class Upload:
    files: dict[str, InputFile] = field(default_factory=dict)
    fields: dict[str, bytes] = field(default_factory=dict)


def _basename(filename: str) -> str:
    return PureWindowsPath(PurePosixPath(filename).name).name


class _Parts:
    """python-multipart callbacks: route each part to the store (files) or a small buffer (fields)."""

    def __init__(self, store: BlobStore, keys: dict[str, str], settings: Settings):
        self.store, self.keys, self.settings = store, keys, settings
        self.upload = Upload()
        self.stack = ExitStack()
        self._reset()

    def _reset(self):
        self.header_field, self.header_value, self.headers = b"", b"", {}
        self.name, self.filename, self.out, self.buf, self.size = None, None, None, None, 0

    def on_part_begin(self):
        self._reset()

    def on_header_field(self, data, start, end):
        self.header_field += data[start:end]

    def on_header_value(self, data, start, end):
        self.header_value += data[start:end]

    def on_header_end(self):
        self.headers[self.header_field.strip().lower()] = self.header_value.strip()
        self.header_field, self.header_value = b"", b""

    def on_headers_finished(self):
        _, params = parse_options_header(self.headers.get(b"content-disposition", b""))
        name = params.get(b"name", b"").decode("utf-8", "replace")
        if name not in FILE_PARTS + FIELD_PARTS:
            raise ApiError(422, "unknown_part", f"unknown part {name!r}: expected body and hand (or from_job) "
                           "and optionally constraints, options, metadata, notify", part=name or None)
        if name in self.upload.files or name in self.upload.fields:
            raise ApiError(422, "duplicate_part", f"part {name!r} was sent twice", part=name)
        self.name = name
        self.filename = _basename(params.get(b"filename", b"").decode("utf-8", "replace")) or f"{name}.bvh"
        if name in FILE_PARTS:
            self.out = self.stack.enter_context(self.store.writer(self.keys[name]))
        else:
            self.buf = bytearray()

    def on_part_data(self, data, start, end):
        n = end - start
        self.size += n
        if self.out is not None:
            if self.size > self.settings.max_upload_bytes:
                raise ApiError(413, "upload_too_large", f"{self.name}: file is larger than the "
                               f"{self.settings.max_upload_mb:g} MB limit", part=self.name,
                               limit="HANDSPLICE_MAX_UPLOAD_MB")
            self.out.write(data[start:end])
            metrics.observe_upload(self.name, n)
        else:
            if self.size > self.settings.max_field_kb * 1024:
                raise ApiError(413, "part_too_large", f"{self.name}: larger than {self.settings.max_field_kb} KB",
                               part=self.name, limit="HANDSPLICE_MAX_FIELD_KB")
            self.buf += data[start:end]

    def on_part_end(self):
        if self.out is not None:
            self.stack.close()  # commits the blob
            self.stack = ExitStack()
            self.upload.files[self.name] = InputFile(filename=self.filename, size=self.size)
        elif self.buf is not None:
            self.upload.fields[self.name] = bytes(self.buf)
        self._reset()


def _abort(parts: _Parts, e: BaseException | None) -> None:
    """Drop a half-written blob (the writer only commits on a clean exit)."""
    err = e or ApiError(400, "malformed_multipart", "truncated")
    try:
        parts.stack.__exit__(type(err), err, err.__traceback__)
    except BaseException:
        pass


async def _chunks(request: Request, settings: Settings, limit: int):
    """The request body, bounded: total bytes (chunked uploads have no Content-Length to check
    first), the wait for each chunk and the whole upload's time."""
    stream, total = request.stream().__aiter__(), 0
    deadline = time.monotonic() + settings.upload_timeout_s
    while True:
        wait = min(settings.upload_read_timeout_s, deadline - time.monotonic())
        try:
            chunk = await asyncio.wait_for(stream.__anext__(), timeout=max(wait, 0.001))
        except StopAsyncIteration:
            return
        except asyncio.TimeoutError:
            slow = time.monotonic() >= deadline
            raise ApiError(408, "upload_timeout", (
                f"the upload took longer than {settings.upload_timeout_s:g} s (HANDSPLICE_UPLOAD_TIMEOUT_S)" if slow
                else f"no bytes for {settings.upload_read_timeout_s:g} s (HANDSPLICE_UPLOAD_READ_TIMEOUT_S)"),
                limit="HANDSPLICE_UPLOAD_TIMEOUT_S" if slow else "HANDSPLICE_UPLOAD_READ_TIMEOUT_S",
                headers={"Connection": "close"}) from None
        total += len(chunk)
        if total > limit:
            raise ApiError(413, "upload_too_large", f"request body is larger than {limit / 2**20:.1f} MB, what two "
                           f"{settings.max_upload_mb:g} MB files and the JSON parts need",
                           limit="HANDSPLICE_MAX_UPLOAD_MB", headers={"Connection": "close"})
        yield chunk


async def receive(request: Request, store: BlobStore, keys: dict[str, str], settings: Settings) -> Upload:
    ctype, params = parse_options_header(request.headers.get("content-type"))
    if ctype != b"multipart/form-data":
        raise ApiError(415, "unsupported_media_type", f"got Content-Type {ctype.decode() or 'none'}; {HOW}")
    boundary = params.get(b"boundary")
    if not boundary:
        raise ApiError(400, "malformed_multipart", "multipart Content-Type without a boundary")
    limit = 2 * settings.max_upload_bytes + 3 * settings.max_field_kb * 1024 + 65536
    length = request.headers.get("content-length")
    if length and length.isdigit() and int(length) > limit:
        raise ApiError(413, "upload_too_large", f"request of {int(length) / 2**20:.1f} MB exceeds what two "
                       f"{settings.max_upload_mb:g} MB files need", limit="HANDSPLICE_MAX_UPLOAD_MB",
                       headers={"Connection": "close"})
    parts = _Parts(store, keys, settings)
    callbacks = {k: getattr(parts, k) for k in ("on_part_begin", "on_header_field", "on_header_value",
                                                  "on_header_end", "on_headers_finished", "on_part_data", "on_part_end")}
    parser = MultipartParser(boundary, callbacks)
    try:
        async for chunk in _chunks(request, settings, limit):
            await run_in_threadpool(parser.write, chunk)
        await run_in_threadpool(parser.finalize)
    except ApiError as e:
        await run_in_threadpool(_abort, parts, e)
        raise
    except OSError as e:  # the blob store: full disk, gone mount
        await run_in_threadpool(_abort, parts, e)
        raise storage_error(e, f"storing part {parts.name!r}") from None
    except ClientDisconnect as e:
        await run_in_threadpool(_abort, parts, e)
        raise ApiError(400, "malformed_multipart", "the client went away before the upload ended")
    except Exception as e:  # python-multipart's MultipartParseError and friends
        await run_in_threadpool(_abort, parts, e)
        raise ApiError(400, "malformed_multipart", f"cannot parse the multipart body: {e}")
    if parts.name is not None:
        await run_in_threadpool(_abort, parts, None)
        raise ApiError(400, "malformed_multipart", f"the multipart body ended inside part {parts.name!r}")
    for name in FILE_PARTS:
        if name not in parts.upload.files and "from_job" not in parts.upload.fields:
            raise ApiError(422, "missing_part", f"part {name!r} is missing; {HOW}", part=name)
    return parts.upload
