"""The webhook parts of API v1: the `notify` part of a submission, and GET /v1/jobs/{id}/deliveries.
Delivery itself is lifecycle/webhooks.py, in the webhook worker."""

from __future__ import annotations

from fastapi import APIRouter, Request
from pydantic import ValidationError

from api_schema.webhooks import DeliveryList, Notify
from lifecycle import webhooks
from service.auth import P
from service.errors import ApiError, pydantic_details, responses, summarize

router = APIRouter()


def notify_part(value) -> dict | None:
    """The parsed `notify` JSON part, checked: schema, a secret configured, an address that may be
    called (resolved now; checked again before every attempt). Blocking (DNS): call off the loop."""
    if value is None:
        return None
    try:
        return webhooks.check_notify(value)
    except ValidationError as e:
        errors = e.errors()
        raise ApiError(422, "notify_invalid", f"notify: {summarize(errors)}", part="notify",
                       details=pydantic_details(errors))
    except webhooks.UrlRefused as e:
        raise ApiError(422, "notify_url_refused", str(e), part="notify")
    except ValueError as e:
        raise ApiError(422, "notify_invalid", str(e), part="notify")


@router.get("/jobs/{job_id}/deliveries", response_model=DeliveryList, summary="Webhook deliveries of a job",
            responses=responses("job_not_found"))
def get_deliveries(job_id: str, request: Request, who: P) -> DeliveryList:
    """Every announcement of the job's end: its `webhook-id`, state, and each attempt with the
    address connected to, the receiver's status code and the start of its answer."""
    c = request.app.state.ctx
    rec = c.records.get(job_id) if len(job_id) <= 64 else None
    if rec is None or not who.may_see(rec.tenant):  # another tenant's job does not exist for this one
        raise ApiError(404, "job_not_found", f"no job {job_id!r} (never existed, deleted, or past retention)")
    return DeliveryList(job_id=job_id, notify=Notify.model_validate(rec.notify) if rec.notify else None,
                        deliveries=webhooks.deliveries(c.conn, c.settings, job_id))
