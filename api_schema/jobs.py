"""The job resource of API v1: what POST /v1/jobs answers and GET /v1/jobs/{id} returns."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from api_schema.constraints import Constraints
from api_schema.options import SpliceOptions
from api_schema.webhooks import Notify

JobState = Literal["queued", "running", "succeeded", "failed", "canceled"]
ACTIVE_STATES = ("queued", "running")
TERMINAL_STATES = ("succeeded", "failed", "canceled")


class JobError(BaseModel):
    code: str = Field(description="Machine-readable reason, e.g. bvh_invalid, constraint_invalid, timeout, internal_error.")
    message: str = Field(description="What went wrong and where (file, line, constraint).")


class InputFile(BaseModel):
    filename: str = Field(description="File name as uploaded.")
    size: int = Field(description="Bytes.")


class JobLinks(BaseModel):
    self: str
    result: str = Field(description="Spliced BVH (when succeeded).")
    alignment: str = Field(description="Alignment JSON (when succeeded).")
    report: str = Field(description="Report: costs, timings and plot links (when succeeded).")


class Job(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{
        "id": "3f2c9a0e8b4d4f5e9a1b2c3d4e5f6a7b", "status": "running", "stage": "pass1", "progress": 0.42,
        "created_at": "2025-01-01T12:00:00Z", "started_at": "2025-01-01T12:00:01Z", "finished_at": None,
        "expires_at": "2025-01-08T12:00:00Z", "attempts": 1, "error": None, "timings": {"read": 0.21},
        "body": {"filename": "take12_body.bvh", "size": 1834221}, "hand": {"filename": "take12_hands.bvh", "size": 4210334},
        "result_filename": "take12_body_spliced.bvh", "metadata": {"asset": "chr_hero", "shot": "sh010", "take": 12},
        "options": {"side": "both"}, "constraints": None,
        "links": {"self": "/v1/jobs/3f2c9a0e8b4d4f5e9a1b2c3d4e5f6a7b",
                  "result": "/v1/jobs/3f2c9a0e8b4d4f5e9a1b2c3d4e5f6a7b/result",
                  "alignment": "/v1/jobs/3f2c9a0e8b4d4f5e9a1b2c3d4e5f6a7b/alignment",
                  "report": "/v1/jobs/3f2c9a0e8b4d4f5e9a1b2c3d4e5f6a7b/report"},
    }]})

    id: str
    status: JobState
    stage: str | None = Field(None, description="Pipeline stage while running (read, features, pass1, pass2, splice, store).")
    progress: float | None = Field(None, ge=0, le=1, description="Fraction done while running; 1 when succeeded.")
    created_at: datetime
    started_at: datetime | None = None
    finished_at: datetime | None = None
    expires_at: datetime | None = Field(None, description="When inputs, results and this record are deleted.")
    attempts: int = Field(0, description="Times a worker started the job (more than 1 after transient failures).")
    error: JobError | None = Field(None, description="Set when status is failed.")
    timings: dict[str, float] = Field(default_factory=dict, description="Seconds per pipeline stage.")
    body: InputFile
    hand: InputFile
    result_filename: str = Field(description="File name the result downloads as (from the body clip's).")
    metadata: dict[str, Any] = Field(default_factory=dict, description="The caller's `metadata`, returned as given.")
    options: SpliceOptions | None = None
    constraints: Constraints | None = None
    parent_job: str | None = Field(None, description="The job this one was resubmitted from (`from_job`), reusing its inputs.")
    notify: Notify | None = Field(None, description="Webhook to call when the job ends (see /v1/jobs/{id}/deliveries).")
    links: JobLinks


class JobListLinks(BaseModel):
    self: str
    next: str | None = None
    prev: str | None = None


class JobList(BaseModel):
    jobs: list[Job] = Field(description="Newest first.")
    total: int = Field(description="Jobs matching the filter.")
    limit: int
    offset: int
    links: JobListLinks


class ReportPlot(BaseModel):
    name: str
    url: str
    content_type: str = "image/png"


class Report(BaseModel):
    job_id: str
    costs: Any = Field(None, description="Alignment costs of both passes, as in the alignment JSON.")
    timings: dict[str, float] = Field(default_factory=dict)
    plots: list[ReportPlot] = Field(description="Cost matrix with band, constraints and path; the warp curve.")


class Problem(BaseModel):
    """Every 4xx/5xx answer: RFC 9457 problem details (`application/problem+json`). Clients read `code`."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "type": "urn:handsplice:problem:bvh_invalid", "title": "Unprocessable Content", "status": 422,
        "detail": "hand 'take12_hands.bvh' line 14: expected CHANNELS, got 'OFFSET'",
        "code": "bvh_invalid", "message": "hand 'take12_hands.bvh' line 14: expected CHANNELS, got 'OFFSET'",
        "part": "hand", "request_id": "5b0e4c1f9d2a4e7f"}]})

    type: str = Field(description="URI naming the problem type: `urn:handsplice:problem:<code>`.")
    title: str = Field(description="Short summary of the problem type (the HTTP status phrase).")
    status: int = Field(description="HTTP status code of this answer.")
    detail: str = Field(description="Human-readable: which part, and why (the same text as `message`).")
    code: str = Field(description="Machine-readable, stable, snake_case.")
    message: str = Field(description="Same as `detail` (kept for clients of the first API version).")
    part: str | None = Field(None, description="Request part at fault: body, hand, constraints, options, metadata, "
                                               "query, header.")
    limit: str | None = Field(None, description="On limit refusals: the limit exceeded (its env var).")
    job_status: JobState | None = Field(None, description="Job status, on 409 for results of an unfinished job.")
    request_id: str | None = Field(None, description="Also in the X-Request-ID header and in the service's logs.")
    details: list[dict[str, Any]] | None = Field(None, description="Field-level validation errors, when there are several.")


ErrorBody = Problem  # the name before problem details


class Health(BaseModel):
    status: Literal["ok", "unavailable"]
    checks: dict[str, str] | None = Field(None, description="What each check found (admin key, or no keys set).")
    workers: int | None = None
