"""Webhooks of API v1: the `notify` part of a submission and what GET /v1/jobs/{id}/deliveries shows.

Deliveries follow Standard Webhooks (https://www.standardwebhooks.com): headers `webhook-id`,
`webhook-timestamp`, `webhook-signature: v1,<base64 HMAC-SHA256 of "id.timestamp.body">`."""

from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

Event = Literal["succeeded", "failed", "canceled"]
EVENTS: tuple[str, ...] = ("succeeded", "failed", "canceled")


class Notify(BaseModel):
    model_config = ConfigDict(extra="forbid", json_schema_extra={
        "examples": [{"url": "https://ci.example.com/hooks/handsplice", "events": ["succeeded", "failed"]}]})

    url: str = Field(min_length=1, max_length=2048,
                     description="http(s) URL to POST to. Loopback, private, link-local and metadata addresses are "
                                 "refused unless the host is in HANDSPLICE_WEBHOOK_ALLOW_HOSTS.")
    events: list[Event] = Field(default_factory=lambda: list(EVENTS), min_length=1,
                                description="Which ends of the job to announce (default: all three).")


class DeliveryAttempt(BaseModel):
    at: datetime = Field(description="When the attempt started.")
    address: str | None = Field(None, description="The IP address connected to (checked after DNS resolution).")
    status_code: int | None = Field(None, description="The receiver's HTTP status; null when there was no answer.")
    answer: str | None = Field(None, description="The start of the receiver's answer body (up to 1000 characters).")
    error: str | None = Field(None, description="Why there was no usable answer (timeout, refused address, ...).")
    duration_s: float


class Delivery(BaseModel):
    webhook_id: str = Field(description="The `webhook-id` header: the same on every attempt of this delivery.")
    type: str = Field(description="job.succeeded, job.failed or job.canceled.")
    url: str
    state: Literal["pending", "delivered", "failed"] = Field(
        description="pending: will be (re)tried; delivered: a 2xx answer; failed: retries exhausted or refused.")
    created_at: datetime
    next_attempt_at: datetime | None = None
    attempts: list[DeliveryAttempt] = Field(default_factory=list)


class DeliveryList(BaseModel):
    job_id: str
    notify: Notify | None = None
    deliveries: list[Delivery]
