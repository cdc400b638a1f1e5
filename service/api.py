"""Routes of API v1. Thin: parse, check, hand over to jobs/records/storage, present."""

from __future__ import annotations

import hashlib
import re
import uuid
from typing import Annotated, Literal

import redis
from fastapi import APIRouter, Depends, Header, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse, PlainTextResponse, StreamingResponse
from pydantic import ValidationError
from rq import Worker

from api_schema.constraints import Constraints
from api_schema.jobs import Health, Job, JobList, JobListLinks, JobState, Report, ReportPlot
from api_schema.options import SpliceOptions
from handsplice.errors import ConstraintError, HandspliceError, LimitExceeded, OptionsError
from handsplice.motion import formats
from lifecycle import jobs
from lifecycle.records import JobRecord
from lifecycle.storage import iter_blob, local_file
from service import json_parts, metrics
from service.auth import V1_ERRORS, P, principal
from service.keys import Principal
from service.errors import ApiError, pydantic_details, responses, storage_error, summarize
from service.uploads import receive
from service.webhooks_api import notify_part


class Ctx:
    """What the handlers need, built once per app (see app.lifespan)."""

    def __init__(self, settings, conn: redis.Redis, store):
        self.settings, self.conn, self.store = settings, conn, store
        self.records = jobs.records_for(settings, conn)


def ctx(request: Request) -> Ctx:
    return request.app.state.ctx


C = Annotated[Ctx, Depends(ctx)]
v1 = APIRouter(prefix="/v1", dependencies=[Depends(principal)], responses=V1_ERRORS)
probes = APIRouter()


# ---------------------------------------------------------------- presenting

def present(c: Ctx, rec: JobRecord) -> Job:
    return jobs.job_view(c.conn, c.records, rec)


def safe_filename(name: str, fallback: str) -> str:
    """ASCII letters, digits and ._- only: safe in a Content-Disposition header."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._") or fallback


def result_filename(body_filename: str, fmt: str = "bvh") -> str:
    stem = body_filename.rsplit(".", 1)[0] if "." in body_filename else body_filename
    return formats.result_name(safe_filename(stem, "body"), fmt)


# ---------------------------------------------------------------- submitting

def _model_part(upload, name: str, model, code: str) -> dict | None:
    value = json_parts.parse(upload.fields.get(name) or b"", name, code, json_parts.DOCUMENT)
    if value is None:
        return None
    try:
        return model.model_validate(value).model_dump(mode="json", exclude_unset=True)
    except ValidationError as e:
        errors = e.errors()
        raise ApiError(422, code, f"{name}: {summarize(errors)}", part=name, details=pydantic_details(errors))


def _metadata(upload, settings) -> dict:
    raw = upload.fields.get("metadata") or b""
    if len(raw) > settings.max_metadata_bytes:
        raise ApiError(422, "metadata_invalid", f"metadata: {len(raw)} bytes, more than the "
                       f"{settings.max_metadata_bytes} allowed", part="metadata", limit="HANDSPLICE_MAX_METADATA_BYTES")
    value = json_parts.parse(raw, "metadata", "metadata_invalid", json_parts.METADATA)
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ApiError(422, "metadata_invalid", "metadata: must be a JSON object, e.g. {\"asset\": \"chr_hero\"}",
                       part="metadata")
    return value


def _bad_input(e: HandspliceError, labels: dict[str, str]) -> ApiError:
    """A pipeline error, in the caller's terms: part names and file names, not our paths."""
    text, part = str(e), None
    for path, (label, name) in labels.items():
        if path in text:
            text, part = text.replace(path, label), part or name
    if isinstance(e, LimitExceeded):  # where: "body clip", "hand clip" or "alignment" (both clips)
        for label, name in labels.values():
            if e.where == f"{name} clip":
                text, part = text.replace(e.where, label, 1), name
        return ApiError(422, e.code, text, part=part, limit=e.env)
    if part is None:
        part = "constraints" if isinstance(e, ConstraintError) else "options" if isinstance(e, OptionsError) else None
    return ApiError(422, e.code, text, part=part)


def _idempotency(c: Ctx, key: str | None, who: Principal) -> str | None:
    """Keys are per tenant: B reusing A's key makes B's own job."""
    scoped = f"{who.tenant or ''}\n{key}"
    return f"{c.settings.queue}:idem:{hashlib.sha256(scoped.encode()).hexdigest()}" if key else None


def _tenant_limits(c: Ctx, who: Principal, incoming_bytes: int = 0) -> None:
    """Per-tenant quotas, for keyed tenants (the open service and the legacy token have no tenant)."""
    if who.tenant is None:
        return
    s = c.settings
    active = c.records.count_active(who.tenant)
    if active >= s.tenant_max_active:
        raise ApiError(429, "tenant_active_limit", f"{active} jobs queued or running, the most one tenant may have "
                       f"(HANDSPLICE_TENANT_MAX_ACTIVE={s.tenant_max_active}); retry when one has finished",
                       limit="HANDSPLICE_TENANT_MAX_ACTIVE", headers={"Retry-After": "30"})
    stored = c.records.stored_bytes(who.tenant) + incoming_bytes
    cap = int(s.tenant_max_stored_mb * 2**20)
    if stored > cap:
        raise ApiError(429, "tenant_storage_limit", f"the tenant's retained jobs would hold {stored / 2**20:.1f} MB, "
                       f"more than HANDSPLICE_TENANT_MAX_STORED_MB={s.tenant_max_stored_mb:g}; delete finished jobs "
                       "or wait for retention", limit="HANDSPLICE_TENANT_MAX_STORED_MB", headers={"Retry-After": "600"})


def _reuse_inputs(c: Ctx, job_id: str, upload, who: Principal) -> JobRecord | None:
    """`from_job=ID` instead of the body and hand parts: that job's stored inputs become this job's,
    copied inside the store (nothing is uploaded again). Returns the parent job, or None."""
    raw = upload.fields.get("from_job")
    if raw is None:
        return None
    if upload.files:
        raise ApiError(422, "conflicting_parts", "send either from_job or the body and hand parts, not both",
                       part="from_job")
    parent_id = raw.decode("utf-8", "replace").strip()
    parent = c.records.get(parent_id) if parent_id and len(parent_id) <= 64 else None
    if parent is None or not who.may_see(parent.tenant):
        raise ApiError(404, "job_not_found", f"from_job: no job {parent_id!r} (never existed, deleted, or past "
                       "retention)", part="from_job")
    try:
        for key in (jobs.BODY_KEY, jobs.HAND_KEY):
            with c.store.open(key.format(id=parent.id)) as src:
                c.store.put(key.format(id=job_id), src)
    except FileNotFoundError:
        raise ApiError(410, "inputs_missing", f"from_job: the inputs of job {parent.id} are gone from storage "
                       f"(it is {parent.status}); upload body and hand instead", part="from_job")
    upload.files.update(body=parent.body, hand=parent.hand)
    return parent


def _check_and_enqueue(c: Ctx, job_id: str, upload, constraints, options, metadata, idem: str | None,
                       who: Principal, parent: JobRecord | None = None, notify: dict | None = None) -> JobRecord:
    from handsplice.limits import check_files
    from handsplice.pipeline import check_inputs

    body_key, hand_key = jobs.BODY_KEY.format(id=job_id), jobs.HAND_KEY.format(id=job_id)
    body, hand = upload.files["body"], upload.files["hand"]
    _tenant_limits(c, who, body.size + hand.size)
    with local_file(c.store, body_key) as bp, local_file(c.store, hand_key) as hp:
        labels = {str(bp): (f"body '{body.filename}'", "body"), str(hp): (f"hand '{hand.filename}'", "hand")}
        try:
            check_files(bp, hp, options)  # the core's work estimate: headers and row counts only, bounded
            out_format = check_inputs(bp, hp, constraints, options)
        except HandspliceError as e:
            raise _bad_input(e, labels)
    rec = JobRecord(id=job_id, body=body, hand=hand, result_filename=result_filename(body.filename, out_format),
                    metadata=metadata, options=options, constraints=constraints,
                    parent_job=parent.id if parent else None, notify=notify, tenant=who.tenant)
    return jobs.enqueue(c.settings, c.conn, c.records, rec, idempotency_key=idem)


MULTIPART_DOC = {
    "requestBody": {"required": True, "content": {"multipart/form-data": {
        "schema": {"type": "object", "properties": {
            "body": {"type": "string", "format": "binary", "description": "Full-body clip (BVH). Required unless from_job."},
            "hand": {"type": "string", "format": "binary", "description": "Hand clip (BVH): fingers, wrist, forearm. Required unless from_job."},
            "constraints": {"type": "string", "description": "JSON, schema Constraints: frame pairs and regions.",
                            "example": '{"pairs": [{"body_frame": 120, "hand_frame": 250}]}'},
            "options": {"type": "string", "description": "JSON, schema SpliceOptions: side, wrist, joint map, bands, endpoints.",
                        "example": '{"side": "right", "wrist": "blend"}'},
            "metadata": {"type": "string", "description": "JSON object you own (asset id, shot, take), returned with the job.",
                         "example": '{"asset": "chr_hero", "shot": "sh010", "take": 12}'},
            "from_job": {"type": "string", "description": "Instead of body and hand: the id of an earlier job whose stored "
                         "inputs to reuse (nothing is uploaded again). Parts left out (constraints, options, metadata, notify) "
                         "are that job's; the new job's parent_job names it."},
            "notify": {"type": "string", "description": "JSON, schema Notify: a webhook called when the job ends.",
                       "example": '{"url": "https://ci.example.com/hooks/handsplice", "events": ["succeeded", "failed"]}'},
        }},
        "encoding": {"constraints": {"contentType": "application/json"}, "options": {"contentType": "application/json"},
                     "metadata": {"contentType": "application/json"},
                     "notify": {"contentType": "application/json"}},
    }}},
}


LOCATION = {"Location": {"description": "The job: `/v1/jobs/{id}`.", "schema": {"type": "string"}}}
SUBMIT_ERRORS = responses(
    "malformed_multipart", "upload_timeout", "upload_too_large", "part_too_large", "unsupported_media_type",
    "missing_part", "unknown_part", "duplicate_part", "conflicting_parts", "job_not_found", "inputs_missing",
    "metadata_invalid", "options_invalid", "constraint_invalid",
    "bvh_invalid", "joint_roles_not_found", "limit_exceeded", "tenant_active_limit", "tenant_storage_limit",
    "storage_unavailable", "storage_full")
JOB_ERRORS = responses("job_not_found")
RESULT_ERRORS = responses("job_not_found", "job_not_succeeded", "result_missing")


@v1.post("/jobs", status_code=202, response_model=Job, openapi_extra=MULTIPART_DOC,
         responses={**SUBMIT_ERRORS, 202: {"description": "Queued.", "headers": LOCATION},
                    200: {"model": Job, "headers": LOCATION,
                          "description": "Repeat of an earlier request (same Idempotency-Key)."}},
         summary="Submit a body clip and a hand clip to splice")
async def submit(request: Request, response: Response, c: C, who: P, idempotency_key: Annotated[str | None, Header(
        alias="Idempotency-Key", min_length=1, max_length=200,
        description="Retry-safe submission: a repeat with the same key returns the first job (200) "
                    "instead of creating another.")] = None) -> Job:
    """Checks at once what is cheap to check (sizes, BVH headers, joint roles, constraint ranges) and
    answers 4xx with a `code` and a `message` naming the part; otherwise queues the job."""
    idem = _idempotency(c, idempotency_key, who)
    rec = await run_in_threadpool(jobs.earlier, c.records, idem)
    if rec is None:
        await run_in_threadpool(_tenant_limits, c, who)  # before reading 400 MB we would refuse anyway
        job_id = uuid.uuid4().hex
        keys = {"body": jobs.BODY_KEY.format(id=job_id), "hand": jobs.HAND_KEY.format(id=job_id)}
        try:
            upload = await receive(request, c.store, keys, c.settings)
            constraints = _model_part(upload, "constraints", Constraints, "constraint_invalid")
            options = _model_part(upload, "options", SpliceOptions, "options_invalid")
            metadata = _metadata(upload, c.settings)
            parent = await run_in_threadpool(_reuse_inputs, c, job_id, upload, who)
            if parent is not None:  # a resubmission: what it leaves out is the parent's
                constraints = constraints if "constraints" in upload.fields else parent.constraints
                options = options if "options" in upload.fields else parent.options
                metadata = metadata if "metadata" in upload.fields else parent.metadata
            notify = await run_in_threadpool(notify_part, json_parts.parse(upload.fields.get("notify") or b"", "notify",
                                                                            "notify_invalid", json_parts.DOCUMENT))
            if parent is not None and "notify" not in upload.fields:
                notify = parent.notify  # the pipeline that asked to hear about the take hears of its fix too
            rec = await run_in_threadpool(_check_and_enqueue, c, job_id, upload, constraints, options, metadata, idem,
                                          who, parent, notify)
        except jobs.Duplicate as d:
            await run_in_threadpool(c.store.delete, job_id)
            rec, response.status_code = d.rec, 200
        except OSError as e:  # the blob store, while checking
            await run_in_threadpool(c.store.delete, job_id)
            raise storage_error(e, "reading the uploaded files back") from None
        except BaseException:
            await run_in_threadpool(c.store.delete, job_id)
            raise
    else:
        response.status_code = 200  # the same request again: the job it created
    response.headers["Location"] = f"/v1/jobs/{rec.id}"
    return present(c, rec)


# ---------------------------------------------------------------- reading

def _get(c: Ctx, job_id: str, who: Principal) -> JobRecord:
    rec = c.records.get(job_id) if len(job_id) <= 64 else None
    if rec is None or not who.may_see(rec.tenant):  # another tenant's job does not exist for this one
        raise ApiError(404, "job_not_found", f"no job {job_id[:64]!r} (never existed, deleted, or past retention)")
    return rec


@v1.get("/jobs", response_model=JobList, responses=responses(), summary="List jobs, newest first")
def list_jobs(c: C, who: P, status: JobState | None = None, limit: Annotated[int, Query(ge=1, le=200)] = 50,
              offset: Annotated[int, Query(ge=0, le=10**9)] = 0) -> JobList:
    """A tenant's key lists that tenant's jobs; an admin key (or the open service) lists all."""
    recs, total = c.records.list(status, offset, limit, tenant=who.tenant, all_tenants=who.admin)

    def page(o: int) -> str:
        q = f"?limit={limit}&offset={o}" + (f"&status={status}" if status else "")
        return f"/v1/jobs{q}"

    return JobList(jobs=[present(c, r) for r in recs], total=total, limit=limit, offset=offset,
                   links=JobListLinks(self=page(offset), next=page(offset + limit) if offset + limit < total else None,
                                      prev=page(max(offset - limit, 0)) if offset > 0 else None))


@v1.get("/jobs/{job_id}", response_model=Job, responses=JOB_ERRORS, summary="Status of a job")
def get_job(job_id: str, c: C, who: P) -> Job:
    return present(c, _get(c, job_id, who))


@v1.delete("/jobs/{job_id}", response_model=Job, responses={**JOB_ERRORS, 204: {"description": "Finished job deleted."}},
           summary="Cancel a queued or running job, or delete a finished one")
def delete_job(job_id: str, c: C, who: P):
    """Queued or running: the job is canceled (a running one is stopped), its files are deleted, and
    the answer is the job, now `canceled` (its record stays until retention ends). Already finished:
    files and record are deleted, 204."""
    _get(c, job_id, who)
    outcome = jobs.cancel_or_delete(c.settings, c.conn, c.records, c.store, job_id)
    if outcome is None:  # deleted meanwhile
        _get(c, job_id, who)
    what, rec = outcome
    return present(c, rec) if what == "canceled" else Response(status_code=204)


def _finished(c: Ctx, job_id: str, who: Principal) -> JobRecord:
    rec = _get(c, job_id, who)
    if rec.status != "succeeded":
        why = {"failed": f"it failed ({rec.error.code}: {rec.error.message})" if rec.error else "it failed",
               "canceled": "it was canceled"}.get(rec.status, f"it is {rec.status}")
        raise ApiError(409, "job_not_succeeded", f"job {job_id} has no result: {why}", job_status=rec.status)
    return rec


def _download(c: Ctx, key: str, media_type: str, filename: str | None, job_id: str,
              missing: tuple[str, str] = ("result_missing", "the result file")) -> StreamingResponse:
    try:
        size = c.store.size(key)
    except FileNotFoundError:
        code, what = missing
        raise ApiError(410, code, f"job {job_id}: {what} is gone from storage")
    headers = {"Content-Length": str(size)}
    if filename:
        headers["Content-Disposition"] = f'attachment; filename="{filename}"'
    return StreamingResponse(iter_blob(c.store, key), media_type=media_type, headers=headers)


FILE = {"description": "The file.", "content": {"application/octet-stream": {}}}


@v1.get("/jobs/{job_id}/result", responses={**RESULT_ERRORS, 200: FILE}, response_class=StreamingResponse,
        summary="Download the spliced BVH")
def get_result(job_id: str, c: C, who: P):
    rec = _finished(c, job_id, who)
    return _download(c, jobs.result_key(rec), formats.media_type(rec.result_filename), rec.result_filename, job_id)


@v1.get("/jobs/{job_id}/inputs/{part}", responses={**responses("job_not_found", "inputs_missing"), 200: FILE}, response_class=StreamingResponse,
        summary="Download an input as it was uploaded (body or hand clip)")
def get_input(job_id: str, part: Literal["body", "hand"], c: C, who: P):
    """Any job whose files are still stored (not canceled, not past retention), in any state."""
    rec = _get(c, job_id, who)
    key = (jobs.BODY_KEY if part == "body" else jobs.HAND_KEY).format(id=job_id)
    name = safe_filename(getattr(rec, part).filename, f"{part}.bvh")
    return _download(c, key, "application/octet-stream", name, job_id, missing=("inputs_missing", f"the {part} input"))


@v1.get("/jobs/{job_id}/preview/{part}", responses={**RESULT_ERRORS, 200: {"description": "BVH text.",
        "content": {"text/plain": {}}}}, response_class=StreamingResponse,
        summary="The result or the hand clip as BVH, for viewers (the QC page)")
def get_preview(job_id: str, part: Literal["result", "hand"], c: C, who: P):
    """The file itself where it is BVH; a BVH copy written by the worker where it is FBX or USD
    (joint names, rest offsets and every frame's channels as the splice read or wrote them)."""
    rec = _finished(c, job_id, who)
    keys = jobs.preview_keys(rec, part)
    key = next((k for k in keys if c.store.exists(k)), keys[-1])
    return _download(c, key, "text/plain; charset=utf-8", None, job_id, missing=("result_missing", f"the {part} preview"))


@v1.get("/jobs/{job_id}/alignment", responses={**RESULT_ERRORS, 200: {"description": "Alignment JSON (as the CLI's --alignment).",
        "content": {"application/json": {}}}}, response_class=StreamingResponse, summary="Download the alignment")
def get_alignment(job_id: str, c: C, who: P):
    rec = _finished(c, job_id, who)
    name = rec.result_filename.rsplit("_spliced.", 1)[0] + "_alignment.json"
    return _download(c, jobs.alignment_key(rec), "application/json", name, job_id)


@v1.get("/jobs/{job_id}/report", response_model=Report, responses=RESULT_ERRORS, summary="Costs, timings and plot links")
def get_report(job_id: str, c: C, who: P) -> Report:
    rec = _finished(c, job_id, who)
    return Report(job_id=job_id, costs=rec.costs, timings=rec.timings,
                  plots=[ReportPlot(name=n, url=f"/v1/jobs/{job_id}/report/{n}") for n in rec.report_files])


@v1.get("/jobs/{job_id}/report/{name}", responses={**responses("job_not_found", "job_not_succeeded", "result_missing",
                                                              "plot_not_found"), 200: {"description": "PNG plot.", "content": {"image/png": {}}}},
        response_class=StreamingResponse, summary="One plot of the report (PNG)")
def get_plot(job_id: str, name: str, c: C, who: P):
    rec = _finished(c, job_id, who)
    if name not in rec.report_files:
        raise ApiError(404, "plot_not_found", f"job {job_id} has no plot {name!r}; it has {', '.join(rec.report_files)}")
    return _download(c, jobs.report_key(rec, name), "image/png", None, job_id)


# ---------------------------------------------------------------- probes

@probes.get("/healthz", response_model=Health, summary="The API process is up")
def healthz() -> Health:
    return Health(status="ok")


@probes.get("/readyz", response_model=Health, responses={503: {"model": Health}},
            summary="Redis and storage reachable, and at least one worker listening")
def readyz(request: Request, c: C):
    """Open to probes: without an admin key (when keys are set) the answer is only ok/unavailable;
    with one, also what each check found."""
    checks, workers = {}, None
    try:
        c.conn.ping()
        checks["redis"] = "ok"
        workers = Worker.count(connection=c.conn, queue=jobs.queue_for(c.settings, c.conn))
        checks["workers"] = "ok" if workers else "no worker is listening on the queue"
    except redis.RedisError as e:
        checks["redis"] = f"unreachable: {e}"
    try:
        c.store.check()
        checks["storage"] = "ok"
    except OSError as e:
        checks["storage"] = f"not writable: {e}"
    ok = all(v == "ok" for v in checks.values()) and "workers" in checks
    who = request.app.state.keyring.identify(request.headers.get("authorization"))
    if isinstance(who, Principal) and who.admin:
        body = Health(status="ok" if ok else "unavailable", checks=checks, workers=workers)
    else:
        body = Health(status="ok" if ok else "unavailable")
    return JSONResponse(body.model_dump(exclude_none=True), status_code=200 if ok else 503)


def admin(who: P) -> Principal:
    if not who.admin:
        raise ApiError(403, "admin_only", "this endpoint needs an admin key (`handsplice keys add TENANT --admin`)")
    return who


@probes.get("/metrics", summary="Prometheus metrics (an admin key once keys are set)",
            response_class=PlainTextResponse, dependencies=[Depends(admin)],
            responses={200: {"content": {metrics.CONTENT_TYPE: {}}, "description": "Prometheus text format."},
                       **responses("unauthorized", "key_revoked", "admin_only", "redis_unavailable")})
def get_metrics(c: C):
    return Response(metrics.exposition(c), media_type=metrics.CONTENT_TYPE)
