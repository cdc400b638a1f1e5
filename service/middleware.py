"""The outermost layer of every request (pure ASGI, so streamed bodies pass untouched): gives it a
request id (X-Request-ID in and out, in logs and error bodies), times it for /metrics and the
access log, and answers any unexpected exception with a JSON problem instead of a text/plain 500."""

from __future__ import annotations

import logging
import re
import time
import uuid

from service import metrics
from service.errors import ApiError, error_response
from lifecycle.logs import request_id

log = logging.getLogger("handsplice.api")
access = logging.getLogger("handsplice.access")

_GOOD_ID = re.compile(r"[A-Za-z0-9._:-]{1,64}")


class RequestContext:
    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        given = next((v.decode("latin-1") for k, v in scope.get("headers", ()) if k == b"x-request-id"), "")
        rid = given if _GOOD_ID.fullmatch(given) else uuid.uuid4().hex[:16]
        token = request_id.set(rid)
        started, status = time.perf_counter(), [500, False]  # status, response started

        async def send_with_id(message):
            if message["type"] == "http.response.start":
                status[0], status[1] = message["status"], True
                message["headers"] = [*message.get("headers", ()), (b"x-request-id", rid.encode())]
            await send(message)

        try:
            await self.app(scope, receive, send_with_id)
        except Exception:
            log.exception("unexpected error on %s %s", scope.get("method"), scope.get("path"))
            if not status[1]:
                response = error_response(ApiError(500, "internal_error", f"unexpected server error; quote request "
                                                   f"id {rid} when reporting it"))
                await response(scope, receive, send_with_id)
        finally:
            elapsed = time.perf_counter() - started
            route = scope.get("route")
            path = getattr(route, "path", None) or "unmatched"
            metrics.observe_request(scope.get("method", ""), path, status[0], elapsed)
            access.info("%s %s %s %.1f ms", scope.get("method"), scope.get("path"), status[0], elapsed * 1000,
                        extra={"method": scope.get("method"), "path": scope.get("path"), "status": status[0],
                               "duration_ms": round(elapsed * 1000, 2)})
            request_id.reset(token)
