"""API errors: every 4xx/5xx answer is an ErrorBody with a stable `code` and a `message` that
names the part of the request at fault."""

from __future__ import annotations

import logging
from typing import Any

import redis
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

log = logging.getLogger("handsplice.api")


class ApiError(Exception):
    def __init__(self, status: int, code: str, message: str, *, part: str | None = None,
                 details: list[dict[str, Any]] | None = None, job_status: str | None = None,
                 headers: dict[str, str] | None = None):
        super().__init__(message)
        self.status, self.code, self.message, self.part = status, code, message, part
        self.details, self.job_status, self.headers = details, job_status, headers

    def body(self) -> dict[str, Any]:
        out: dict[str, Any] = {"code": self.code, "message": self.message}
        if self.part:
            out["part"] = self.part
        if self.job_status:
            out["status"] = self.job_status
        if self.details:
            out["details"] = self.details
        return out


def error_response(e: ApiError) -> JSONResponse:
    return JSONResponse(e.body(), status_code=e.status, headers=e.headers)


def pydantic_details(errors: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Keep what a caller can act on: where and why (drop input echoes and doc URLs)."""
    return [{"loc": list(e.get("loc", ())), "msg": e.get("msg", ""), "type": e.get("type", "")} for e in errors]


def summarize(errors: list[dict[str, Any]]) -> str:
    parts = []
    for e in errors[:3]:
        loc = ".".join(str(x) for x in e.get("loc", ()))
        parts.append(f"{loc}: {e.get('msg', '')}" if loc else e.get("msg", ""))
    more = f" (and {len(errors) - 3} more)" if len(errors) > 3 else ""
    return "; ".join(parts) + more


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
        if e.status_code == 404:
            msg = f"no such endpoint: {request.method} {request.url.path} (see /docs)"
        return error_response(ApiError(e.status_code, code, msg, headers=getattr(e, "headers", None)))

    @app.exception_handler(redis.RedisError)
    async def _redis(request: Request, e: redis.RedisError):
        log.error("redis error on %s %s: %s", request.method, request.url.path, e)
        return error_response(ApiError(503, "redis_unavailable", f"the job queue is unreachable: {e}",
                                       headers={"Retry-After": "5"}))
