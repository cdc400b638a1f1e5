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

from service.logs import request_id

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


def allowed_methods(app, scope) -> list[str]:
    """Every method some route serves at this path (Starlette's 405 names only the first route's)."""
    methods: set[str] = set()
    for route in app.router.routes:
        match, _ = route.matches({**scope, "method": "GET"}) if hasattr(route, "matches") else (Match.NONE, {})
        if match != Match.NONE and getattr(route, "methods", None):
            methods |= set(route.methods)
    return sorted(methods)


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
