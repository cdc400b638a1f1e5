"""API errors as RFC 9457 problem details: every 4xx/5xx answer is `application/problem+json` with
`type`, `title`, `status`, `detail`, plus a stable `code`, `message` (= detail) and the `part` of the
request at fault. Unexpected errors are answered by service.middleware (500, with a request id)."""

from __future__ import annotations

import errno
import logging
from http import HTTPStatus
from typing import Any

import redis
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

from lifecycle.logs import request_id

log = logging.getLogger("handsplice.api")

PROBLEM_JSON = "application/problem+json"
TYPE_PREFIX = "urn:handsplice:problem:"


class ApiError(Exception):
    def __init__(self, status: int, code: str, message: str, *, part: str | None = None,
                 details: list[dict[str, Any]] | None = None, job_status: str | None = None,
                 limit: str | None = None, headers: dict[str, str] | None = None):
        super().__init__(message)
        self.status, self.code, self.message, self.part = status, code, message, part
        self.details, self.job_status, self.limit, self.headers = details, job_status, limit, headers

    def body(self) -> dict[str, Any]:
        out: dict[str, Any] = {"type": TYPE_PREFIX + self.code, "title": title(self.status), "status": self.status,
                               "detail": self.message, "code": self.code, "message": self.message}
        for k in ("part", "limit", "job_status", "details"):
            if getattr(self, k):
                out[k] = getattr(self, k)
        rid = request_id.get()
        if rid:
            out["request_id"] = rid
        return out


def title(status: int) -> str:
    try:
        return HTTPStatus(status).phrase
    except ValueError:
        return "Error"


class ProblemResponse(JSONResponse):
    media_type = PROBLEM_JSON


def error_response(e: ApiError) -> JSONResponse:
    return ProblemResponse(e.body(), status_code=e.status, headers=e.headers)


def storage_error(e: OSError, what: str) -> ApiError:
    """A full or broken blob store is the service's state, not the caller's input: retryable."""
    if e.errno in (errno.ENOSPC, errno.EDQUOT):
        return ApiError(507, "storage_full", f"{what}: the blob store is full; retry later",
                        headers={"Retry-After": "60"})
    return ApiError(503, "storage_unavailable", f"{what}: the blob store failed ({e.strerror or e}); retry later",
                    headers={"Retry-After": "10"})


def pydantic_details(errors: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Keep what a caller can act on: where and why (drop input echoes and doc URLs)."""
    return [{"loc": [str(x)[:100] for x in e.get("loc", ())][:10], "msg": str(e.get("msg", ""))[:300],
             "type": e.get("type", "")} for e in errors[:20]]


def summarize(errors: list[dict[str, Any]]) -> str:
    parts = []
    for e in errors[:3]:
        loc = ".".join(str(x)[:100] for x in e.get("loc", ()))
        parts.append(f"{loc}: {e.get('msg', '')}" if loc else e.get("msg", ""))
    more = f" (and {len(errors) - 3} more)" if len(errors) > 3 else ""
    return "; ".join(parts) + more


METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS")


def allowed_methods(app, scope) -> list[str]:
    """Every method some route serves at this path (Starlette's 405 names only the first route's)."""
    def serves(method: str) -> bool:
        probe = {**scope, "method": method}
        return any(r.matches(probe)[0] == Match.FULL for r in app.router.routes if hasattr(r, "matches"))

    return [m for m in METHODS if serves(m)]


_STATUS_CODES = {404: "not_found", 405: "method_not_allowed", 401: "unauthorized"}


def install(app: FastAPI) -> None:
    @app.exception_handler(ApiError)
    async def _api_error(request: Request, e: ApiError):
        return error_response(e)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, e: RequestValidationError):
        errors = list(e.errors())
        where = errors[0]["loc"][0] if errors and errors[0].get("loc") else "request"
        return error_response(ApiError(422, "request_invalid", f"{where}: {summarize(errors)}",
                                       part=str(where), details=pydantic_details(errors)))

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, e: StarletteHTTPException):
        code = _STATUS_CODES.get(e.status_code, f"http_{e.status_code}")
        msg = e.detail if isinstance(e.detail, str) else str(e.detail)
        headers = dict(getattr(e, "headers", None) or {})
        if e.status_code == 404:
            msg = f"no such endpoint: {request.method} {request.url.path[:200]} (see /docs)"
        if e.status_code == 405:
            allow = allowed_methods(request.app, request.scope)
            headers["Allow"] = ", ".join(allow)
            msg = f"{request.method} is not allowed on {request.url.path[:200]}; allowed: {', '.join(allow)}"
        return error_response(ApiError(e.status_code, code, msg, headers=headers or None))

    @app.exception_handler(redis.RedisError)
    async def _redis(request: Request, e: redis.RedisError):
        log.error("redis error on %s %s: %s", request.method, request.url.path, e)
        return error_response(ApiError(503, "redis_unavailable", "the job queue is unreachable; retry later",
                                       headers={"Retry-After": "5"}))


# ---------------------------------------------------------------- the codes, for the OpenAPI document

CODES: dict[str, tuple[int, str]] = {
    "malformed_multipart": (400, "the multipart body cannot be parsed (no boundary, truncated, client gone)"),
    "unauthorized": (401, "no API key, or not a known one: send `Authorization: Bearer KEY`"),
    "key_revoked": (403, "the API key was revoked (`handsplice keys revoke`)"),
    "admin_only": (403, "the endpoint needs an admin key"),
    "job_not_found": (404, "no such job for this tenant (never existed, another tenant's, deleted, or expired)"),
    "plot_not_found": (404, "the job's report has no plot of that name"),
    "upload_timeout": (408, "the upload stalled (`HANDSPLICE_UPLOAD_READ_TIMEOUT_S`) or took too long "
                            "(`HANDSPLICE_UPLOAD_TIMEOUT_S`)"),
    "job_not_succeeded": (409, "the job has no result (yet): see `job_status`"),
    "result_missing": (410, "the job succeeded but its result file is gone from storage"),
    "inputs_missing": (410, "the job's input files are gone from storage (canceled, or past retention)"),
    "upload_too_large": (413, "a file, or the whole request, is over `HANDSPLICE_MAX_UPLOAD_MB`"),
    "part_too_large": (413, "a JSON part is over `HANDSPLICE_MAX_FIELD_KB`"),
    "unsupported_media_type": (415, "the request is not multipart/form-data"),
    "missing_part": (422, "`body` or `hand` is missing"),
    "unknown_part": (422, "a part other than body, hand, constraints, options, metadata"),
    "duplicate_part": (422, "a part was sent twice"),
    "conflicting_parts": (422, "`from_job` together with `body` and `hand`"),
    "metadata_invalid": (422, "`metadata` is not a JSON object within the limits (depth 8, 64 keys per object, "
                              "strings of 1 KB, `HANDSPLICE_MAX_METADATA_BYTES`)"),
    "options_invalid": (422, "`options` is not valid SpliceOptions JSON"),
    "constraint_invalid": (422, "`constraints` is not valid Constraints JSON, or out of the clips' range"),
    "bvh_invalid": (422, "`body` or `hand` is not a readable motion file; `message` names file and line"),
    "joint_roles_not_found": (422, "forearm, hand or finger joints cannot be identified"),
    "limit_exceeded": (422, "a clip is over a work limit (duration, frames, frame time, joints, depth, header "
                            "bytes, band cells, memory); `limit` names the env var that raises it"),
    "request_invalid": (422, "a query parameter or header is invalid"),
    "tenant_active_limit": (429, "the tenant has `HANDSPLICE_TENANT_MAX_ACTIVE` jobs queued or running; retry "
                                 "after `Retry-After` seconds"),
    "tenant_storage_limit": (429, "the tenant's retained jobs hold `HANDSPLICE_TENANT_MAX_STORED_MB`; delete "
                                  "jobs or wait for retention"),
    "internal_error": (500, "a bug: quote `request_id` when reporting it"),
    "redis_unavailable": (503, "the job queue is unreachable; retry after `Retry-After` seconds"),
    "storage_unavailable": (503, "the blob store failed; retry after `Retry-After` seconds"),
    "auth_unavailable": (503, "the API keys file cannot be read"),
    "storage_full": (507, "the blob store is full; retry after `Retry-After` seconds"),
}
RETRY_AFTER = {"Retry-After": {"description": "Seconds to wait before retrying.", "schema": {"type": "integer"}}}
ALWAYS = ("internal_error",)


def responses(*codes: str) -> dict[int, dict[str, Any]]:
    """FastAPI `responses=` for these codes, one entry per status listing its codes (the content type
    and schema are set on every error response by app.openapi)."""
    out: dict[int, dict[str, Any]] = {}
    for code in dict.fromkeys(codes + ALWAYS):
        status, what = CODES[code]
        entry = out.setdefault(status, {"description": f"{title(status)}. `code`:"})
        entry["description"] += f"\n- `{code}`: {what}"
        if status in (429, 503, 507):
            entry["headers"] = RETRY_AFTER
    return out
