"""The FastAPI application. `create_app()` is the factory uvicorn and the runner use."""

from __future__ import annotations

import asyncio
import importlib
import logging
from contextlib import asynccontextmanager

import redis
from fastapi import Depends, FastAPI
from fastapi.concurrency import run_in_threadpool
from fastapi.openapi.utils import get_openapi
from fastapi.responses import RedirectResponse

import handsplice
from api_schema.constraints import Constraints
from api_schema.jobs import Problem
from api_schema.options import SpliceOptions
from api_schema.webhooks import Notify
from lifecycle.monitor import find_lost
from lifecycle.storage import make_store
from service import api, auth, errors, ui, webhooks_api
from service.middleware import RequestContext
from service.cleanup import run_cleanup
from service.settings import Settings, get_settings

log = logging.getLogger("handsplice.api")

DESCRIPTION = """Splice separately captured finger motion onto full-body motion capture.

POST a body clip and a hand clip to `/v1/jobs`, poll `/v1/jobs/{id}` until `succeeded`, then download
`/v1/jobs/{id}/result` (the body clip with fingers), `/alignment` and `/report`.

Every error answer is an RFC 9457 problem (`application/problem+json`) with a stable `code`, a
`message` (= `detail`) naming the part of the request at fault, and a `request_id`. Once the server's
keys file holds a key, `/v1` and `/metrics` need `Authorization: Bearer KEY` (`handsplice keys add`)."""


async def _monitor_loop(ctx: api.Ctx) -> None:
    while True:
        try:
            await run_in_threadpool(find_lost, ctx.settings, ctx.records)
        except Exception as e:  # Redis down: the next pass tries again
            log.warning("lost-attempt monitor: %s; retrying in %.1f s", e, ctx.settings.monitor_s)
        await asyncio.sleep(ctx.settings.monitor_s)


async def _cleanup_loop(ctx: api.Ctx) -> None:
    while True:
        try:
            await run_in_threadpool(run_cleanup, ctx.conn, ctx.records, ctx.store)
        except Exception:
            log.exception("cleanup failed; retrying in %s s", ctx.settings.cleanup_interval_s)
        await asyncio.sleep(ctx.settings.cleanup_interval_s)


def _problems_everywhere(schema: dict) -> None:
    """Every 4xx/5xx of every operation is a Problem in application/problem+json; FastAPI's own 422
    (HTTPValidationError) is replaced, since errors.install answers validation errors as problems."""
    problem = {errors.PROBLEM_JSON: {"schema": {"$ref": "#/components/schemas/Problem"}}}
    for path in schema.get("paths", {}).values():
        for op in path.values():
            for status, resp in op.get("responses", {}).items():
                schema_ref = str(resp.get("content", {}).get("application/json", {}).get("schema", {}).get("$ref", ""))
                own_model = schema_ref and not schema_ref.endswith(("/Problem", "/HTTPValidationError"))
                if status[0] in "45" and not own_model:  # /readyz's 503 is a Health, not a problem
                    resp["content"] = problem
    for name in ("HTTPValidationError", "ValidationError"):
        schema["components"]["schemas"].pop(name, None)


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        if not settings.redis_url:
            raise RuntimeError("REDIS_URL is not set: start the whole service with `handsplice serve` "
                               "(embedded Redis), or point REDIS_URL at a Redis")
        await run_in_threadpool(importlib.import_module, "handsplice.pipeline")  # not on the first POST
        conn = redis.Redis.from_url(settings.redis_url, health_check_interval=30)
        app.state.ctx = api.Ctx(settings, conn, make_store(settings))
        if not app.state.keyring.enabled:
            log.warning("no API keys (%s) and no HANDSPLICE_API_TOKEN: /v1 is open to anyone who can reach this "
                        "port; add one with `handsplice keys add TENANT`", app.state.keyring.path)
        tasks = [asyncio.create_task(_cleanup_loop(app.state.ctx)), asyncio.create_task(_monitor_loop(app.state.ctx))]
        try:
            yield
        finally:
            for task in tasks:
                task.cancel()
            conn.close()

    app = FastAPI(title="handsplice", version=handsplice.__version__, description=DESCRIPTION, lifespan=lifespan)
    app.state.keyring = auth.keyring_for(settings)
    errors.install(app)
    app.add_middleware(RequestContext)
    app.include_router(api.v1)
    app.include_router(webhooks_api.router, prefix="/v1", dependencies=[Depends(auth.principal)],
                       responses=auth.V1_ERRORS)
    app.include_router(api.probes)
    ui.mount(app)

    @app.get("/", include_in_schema=False)
    def root():
        return RedirectResponse("/docs")

    def openapi():
        if app.openapi_schema is None:
            schema = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
            components = schema.setdefault("components", {}).setdefault("schemas", {})
            for model in (Constraints, SpliceOptions, Notify, Problem):  # the JSON parts of the upload; errors
                js = model.model_json_schema(ref_template="#/components/schemas/{model}")
                components.update(js.pop("$defs", {}))
                components[model.__name__] = js
            _problems_everywhere(schema)
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi
    return app
