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
from api_schema.jobs import ErrorBody
from api_schema.options import SpliceOptions
from api_schema.webhooks import Notify
from service import api, errors, ui, webhooks_api
from service.cleanup import run_cleanup
from service.settings import Settings, get_settings
from lifecycle.storage import make_store

log = logging.getLogger("handsplice.api")

DESCRIPTION = """Splice separately captured finger motion onto full-body motion capture.

POST a body clip and a hand clip to `/v1/jobs`, poll `/v1/jobs/{id}` until `succeeded`, then download
`/v1/jobs/{id}/result` (the body clip with fingers), `/alignment` and `/report`. Every error answer has a
stable `code` and a `message` that names the part of the request at fault."""


async def _cleanup_loop(ctx: api.Ctx) -> None:
    while True:
        try:
            await run_in_threadpool(run_cleanup, ctx.conn, ctx.records, ctx.store)
        except Exception:
            log.exception("cleanup failed; retrying in %s s", ctx.settings.cleanup_interval_s)
        await asyncio.sleep(ctx.settings.cleanup_interval_s)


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
        task = asyncio.create_task(_cleanup_loop(app.state.ctx))
        try:
            yield
        finally:
            task.cancel()
            conn.close()

    app = FastAPI(title="handsplice", version=handsplice.__version__, description=DESCRIPTION, lifespan=lifespan)
    errors.install(app)
    app.include_router(api.v1)
    app.include_router(webhooks_api.router, prefix="/v1", dependencies=[Depends(api.authorize)],
                       responses={401: {"model": ErrorBody}})
    app.include_router(api.probes)
    ui.mount(app)

    @app.get("/", include_in_schema=False)
    def root():
        return RedirectResponse("/docs")

    def openapi():
        if app.openapi_schema is None:
            schema = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
            components = schema.setdefault("components", {}).setdefault("schemas", {})
            for model in (Constraints, SpliceOptions, Notify):  # the JSON parts of the multipart upload
                js = model.model_json_schema(ref_template="#/components/schemas/{model}")
                components.update(js.pop("$defs", {}))
                components[model.__name__] = js
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi
    return app
