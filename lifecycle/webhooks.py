"""Webhooks: a job's end announced to the URL its `notify` part named, signed (Standard Webhooks),
retried with backoff, from a queue of their own so a slow receiver never holds a splice worker.

- `job_ended` runs in whichever process moved the job to its end (records' end hook): it records a
  delivery (id, body: the job as GET /v1/jobs/{id} shows it plus `type`) and queues its first attempt.
- `deliver` runs in the webhook worker (`handsplice worker --webhooks`): one attempt, 10 s at most;
  on failure the next attempt is scheduled, until HANDSPLICE_WEBHOOK_RETRY_FOR_S has passed.
- Server-side request forgery: the URL's host is resolved and every address must be public (no
  loopback, private, link-local/metadata, reserved), at submission and again before each attempt,
  and the attempt connects to the address that was checked (no second DNS answer). Hosts listed in
  HANDSPLICE_WEBHOOK_ALLOW_HOSTS skip the address check."""

from __future__ import annotations

import base64
import hashlib
import hmac
import ipaddress
import json
import logging
import socket
import time
import uuid
from datetime import datetime, timedelta, timezone
from functools import lru_cache
from urllib.parse import urlsplit

import httpx
import redis
from pydantic import Field, SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict
from rq import Queue

from api_schema.webhooks import Delivery, DeliveryAttempt, Notify
from lifecycle.records import JobRecord, Records
from lifecycle.settings import LifecycleSettings

log = logging.getLogger("handsplice.webhooks")

ANSWER_CHARS = 1000
DELIVER = "lifecycle.webhooks.deliver"


class WebhookSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="HANDSPLICE_WEBHOOK_", extra="ignore")

    secret: SecretStr | None = Field(None, description="Signing secret, `whsec_<base64>`. Unset: `notify` is refused.")
    retry_for_s: float = Field(24 * 3600, gt=0, description="How long a failing delivery is retried.")
    allow_hosts: str = Field("", description="Comma-separated hosts exempt from the address check (e.g. 127.0.0.1).")
    timeout_s: float = Field(10.0, gt=0, description="Per attempt: connect, send and answer within this.")
    backoff_s: list[float] = Field([5, 30, 120, 600, 1800, 3600],
                                   description="Wait before retry 1, 2, 3… (JSON list; the last repeats).")

    @property
    def allowed(self) -> set[str]:
        return {h.strip().lower().strip("[]") for h in self.allow_hosts.replace(" ", ",").split(",") if h.strip()}


@lru_cache
def get_webhook_settings() -> WebhookSettings:
    return WebhookSettings()


def queue_name(settings: LifecycleSettings) -> str:
    return f"{settings.queue}-webhooks"


# ------------------------------------------------------------------ signing

def secret_key(secret: str) -> bytes:
    """The HMAC key of a `whsec_<base64>` secret."""
    if not secret.startswith("whsec_"):
        raise ValueError("HANDSPLICE_WEBHOOK_SECRET must look like whsec_<base64>")
    try:
        encoded = secret.removeprefix("whsec_")
        key = base64.b64decode(encoded + "=" * (-len(encoded) % 4), validate=True)  # padding optional
    except ValueError:
        raise ValueError("HANDSPLICE_WEBHOOK_SECRET: the part after whsec_ is not base64") from None
    if len(key) < 16:
        raise ValueError("HANDSPLICE_WEBHOOK_SECRET: use at least 16 random bytes")
    return key


def signature(key: bytes, webhook_id: str, timestamp: int, body: bytes) -> str:
    """`v1,<base64 HMAC-SHA256 of "id.timestamp.body">` (Standard Webhooks)."""
    mac = hmac.new(key, f"{webhook_id}.{timestamp}.".encode() + body, hashlib.sha256).digest()
    return "v1," + base64.b64encode(mac).decode()


# ------------------------------------------------------------------ the address check

class UrlRefused(ValueError):
    """The URL may not be called. `final`: retrying cannot help (unlike a failed DNS lookup)."""

    def __init__(self, message: str, final: bool = True):
        super().__init__(message)
        self.final = final


def _why_not_public(ip: ipaddress.IPv4Address | ipaddress.IPv6Address) -> str | None:
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped:
        ip = ip.ipv4_mapped
    for test, what in (("is_loopback", "a loopback"), ("is_link_local", "a link-local (cloud metadata)"),
                       ("is_private", "a private"), ("is_multicast", "a multicast"), ("is_unspecified", "an unspecified"),
                       ("is_reserved", "a reserved")):
        if getattr(ip, test):
            return what
    return None if ip.is_global else "a non-public"


def resolve(url: str, allow_hosts: set[str]) -> tuple[str, int, list[str]]:
    """(host, port, addresses to connect to) for a URL that may be called; UrlRefused otherwise."""
    parts = urlsplit(url)
    if parts.scheme not in ("http", "https"):
        raise UrlRefused(f"notify.url: scheme must be http or https, not {parts.scheme or 'none'!r}")
    if parts.username or parts.password:
        raise UrlRefused("notify.url: credentials in the URL are not allowed")
    host = (parts.hostname or "").lower()
    if not host:
        raise UrlRefused("notify.url: no host")
    try:
        port = parts.port or (443 if parts.scheme == "https" else 80)
    except ValueError:
        raise UrlRefused("notify.url: the port is not a number from 0 to 65535") from None
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError) as e:
        raise UrlRefused(f"notify.url: cannot resolve {host!r}: {e}", final=False) from None
    addresses = list(dict.fromkeys(info[4][0] for info in infos))
    if host not in allow_hosts:
        for a in addresses:
            why = _why_not_public(ipaddress.ip_address(a.split("%")[0]))
            if why:
                raise UrlRefused(f"notify.url: {host!r} is {why} address ({a}); list it in "
                                 "HANDSPLICE_WEBHOOK_ALLOW_HOSTS to allow it")
    return host, port, addresses


def check_notify(value: dict, webhook_settings: WebhookSettings | None = None) -> dict:
    """The `notify` part, checked at submission: schema, a configured secret, an allowed address.
    Raises ValueError (UrlRefused for the address) with a message naming what is wrong."""
    ws = webhook_settings or get_webhook_settings()
    notify = Notify.model_validate(value)
    if ws.secret is None:
        raise ValueError("notify: this service has no HANDSPLICE_WEBHOOK_SECRET, so it sends no webhooks")
    secret_key(ws.secret.get_secret_value())  # a malformed secret is found now, not at the first delivery
    resolve(notify.url, ws.allowed)
    return notify.model_dump(mode="json")


# ------------------------------------------------------------------ deliveries

def _key(namespace: str, job_id: str) -> str:
    return f"{namespace}:deliveries:{job_id}"


def _load(conn: redis.Redis, settings: LifecycleSettings, job_id: str, webhook_id: str) -> tuple[Delivery, bytes] | None:
    raw = conn.hget(_key(settings.queue, job_id), webhook_id)
    if not raw:
        return None
    doc = json.loads(raw)
    return Delivery.model_validate(doc["delivery"]), doc["body"].encode()


def _save(conn: redis.Redis, settings: LifecycleSettings, job_id: str, delivery: Delivery, body: bytes,
          ttl_s: float) -> None:
    doc = json.dumps({"delivery": delivery.model_dump(mode="json"), "body": body.decode()})
    with conn.pipeline() as p:
        p.hset(_key(settings.queue, job_id), delivery.webhook_id, doc)
        p.expire(_key(settings.queue, job_id), int(ttl_s))
        p.execute()


def deliveries(conn: redis.Redis, settings: LifecycleSettings, job_id: str) -> list[Delivery]:
    """Every delivery of the job, oldest first."""
    raws = conn.hvals(_key(settings.queue, job_id))
    out = [Delivery.model_validate(json.loads(r)["delivery"]) for r in raws]
    return sorted(out, key=lambda d: d.created_at)


def forget(conn: redis.Redis, namespace: str, job_id: str) -> None:
    conn.delete(_key(namespace, job_id))


def _ttl(settings: LifecycleSettings, ws: WebhookSettings) -> float:
    return settings.retention_s + ws.retry_for_s + 3600


def job_ended(settings: LifecycleSettings, conn: redis.Redis, rec: JobRecord) -> str | None:
    """Record and queue the announcement of `rec`'s end, if its `notify` asks for it; the id."""
    if not rec.notify or rec.status not in rec.notify.get("events", ()):
        return None
    from lifecycle.jobs import job_view

    ws = get_webhook_settings()
    view = job_view(conn, Records(conn, settings.queue, settings.retention_s), rec)
    body = json.dumps({**view.model_dump(mode="json"), "type": f"job.{rec.status}"}, separators=(",", ":")).encode()
    delivery = Delivery(webhook_id=f"msg_{uuid.uuid4().hex}", type=f"job.{rec.status}", url=rec.notify["url"],
                        state="pending", created_at=datetime.now(timezone.utc))
    _save(conn, settings, rec.id, delivery, body, _ttl(settings, ws))
    _queue(settings, conn, ws).enqueue(DELIVER, rec.id, delivery.webhook_id, **_rq_options(ws))
    log.info("job %s: %s queued for %s (%s)", rec.id, delivery.type, delivery.url, delivery.webhook_id)
    return delivery.webhook_id


def _queue(settings: LifecycleSettings, conn: redis.Redis, ws: WebhookSettings) -> Queue:
    return Queue(queue_name(settings), connection=conn)


def _rq_options(ws: WebhookSettings) -> dict:
    # RQ's own timeout is a backstop only: an attempt ends by itself after timeout_s.
    return {"job_timeout": int(ws.timeout_s * 3 + 30), "result_ttl": 600, "failure_ttl": 24 * 3600}


def _attempt(url: str, webhook_id: str, body: bytes, key: bytes, ws: WebhookSettings) -> tuple[DeliveryAttempt, bool]:
    """One POST to the address the check resolved (HTTPS still verifies the certificate of the
    URL's host name); a 2xx answer within timeout_s is success. With: whether a retry may help."""
    started, t0 = datetime.now(timezone.utc), time.monotonic()

    def done(retry: bool = True, **kw) -> tuple[DeliveryAttempt, bool]:
        return DeliveryAttempt(at=started, duration_s=round(time.monotonic() - t0, 3), **kw), retry

    try:
        host, port, addresses = resolve(url, ws.allowed)
    except UrlRefused as e:  # an address that became private is refused for good; a DNS failure is retried
        return done(retry=not e.final, error=str(e))
    parts = urlsplit(url)
    default_port = 443 if parts.scheme == "https" else 80
    timestamp = int(time.time())
    headers = {"content-type": "application/json", "user-agent": "handsplice-webhooks",
               "host": host if port == default_port else f"{host}:{port}",
               "webhook-id": webhook_id, "webhook-timestamp": str(timestamp),
               "webhook-signature": signature(key, webhook_id, timestamp, body)}
    deadline = t0 + ws.timeout_s
    with httpx.Client(timeout=ws.timeout_s, follow_redirects=False, trust_env=False) as http:
        for i, address in enumerate(addresses):  # only checked addresses; the next one if one refuses
            literal = f"[{address}]" if ":" in address else address
            request = http.build_request("POST", parts._replace(netloc=f"{literal}:{port}").geturl(), content=body,
                                         headers=headers, extensions={"sni_hostname": host})
            try:
                r = http.send(request, stream=True)
                try:
                    answer = b""
                    for chunk in r.iter_bytes():
                        answer += chunk
                        if len(answer) >= 4 * ANSWER_CHARS or time.monotonic() > deadline:
                            break
                finally:
                    r.close()
                break
            except httpx.ConnectError as e:
                if i + 1 < len(addresses) and time.monotonic() < deadline:
                    continue
                return done(address=address, error=f"cannot connect: {e}")
            except httpx.TimeoutException:
                return done(address=address, error=f"no answer within {ws.timeout_s:g} s")
            except httpx.HTTPError as e:
                return done(address=address, error=f"{type(e).__name__}: {e}")
    if time.monotonic() > deadline and not 200 <= r.status_code < 300:
        return done(address=address, status_code=r.status_code, error=f"no answer within {ws.timeout_s:g} s")
    text = answer.decode("utf-8", "replace")[:ANSWER_CHARS]
    error = None if 200 <= r.status_code < 300 else f"answered {r.status_code}"
    return done(address=address, status_code=r.status_code, answer=text, error=error)


def deliver(job_id: str, webhook_id: str) -> str:
    """RQ task: one attempt of one delivery, and the next one scheduled if it failed."""
    from rq import get_current_job

    from lifecycle.settings import get_settings

    settings, ws = get_settings(), get_webhook_settings()
    conn = get_current_job().connection
    found = _load(conn, settings, job_id, webhook_id)
    if found is None:
        return "gone"
    delivery, body = found
    if delivery.state != "pending":
        return delivery.state
    if ws.secret is None:
        attempt, may_retry = DeliveryAttempt(at=datetime.now(timezone.utc), duration_s=0.0,
                                             error="HANDSPLICE_WEBHOOK_SECRET is not set on the webhook worker"), True
    else:
        attempt, may_retry = _attempt(delivery.url, webhook_id, body, secret_key(ws.secret.get_secret_value()), ws)
    delivery.attempts.append(attempt)
    delivery.next_attempt_at = None
    if attempt.error is None:
        delivery.state = "delivered"
    else:
        n = len(delivery.attempts)
        wait = ws.backoff_s[min(n - 1, len(ws.backoff_s) - 1)]
        age = (datetime.now(timezone.utc) - delivery.created_at).total_seconds()
        if not may_retry or age + wait > ws.retry_for_s:
            delivery.state = "failed"
        else:
            delivery.next_attempt_at = datetime.now(timezone.utc) + timedelta(seconds=wait)
    _save(conn, settings, job_id, delivery, body, _ttl(settings, ws))
    if delivery.next_attempt_at is not None:
        _queue(settings, conn, ws).enqueue_in(timedelta(seconds=wait), DELIVER, job_id, webhook_id, **_rq_options(ws))
    log.info("job %s: %s attempt %d to %s: %s", job_id, webhook_id, len(delivery.attempts), delivery.url,
             attempt.error or attempt.status_code)
    return delivery.state
