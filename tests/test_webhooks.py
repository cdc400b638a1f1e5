"""Webhooks, end to end: `handsplice serve` (API, a splice worker and its own webhook worker, on a
real Redis) announces job ends to a real local HTTP receiver (allow-listed 127.0.0.1), which checks
the Standard Webhooks signatures with the `standardwebhooks` reference library."""

from __future__ import annotations

import base64
import json
import signal
import subprocess
import sys
import threading
import time
import uuid
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import httpx
import pytest
from standardwebhooks.webhooks import Webhook, WebhookVerificationError

from conftest import REPO, free_port, service_env, wait_until
from handsplice.client import Client, InputRejected
from test_service_e2e import long_body

BODY = "body_cmu_19_09_conversation_explain_gestures_walk.bvh"
HAND = "hand_leap_jaanga_gesture-typing.bvh"
OPTIONS = {"side": "right", "endpoints": "open"}
SECRET = "whsec_" + base64.b64encode(b"handsplice-test-secret-0123456789").decode()
TIMEOUT_S = 30  # per attempt (10 s by default); a short one is tested on its own


class Receiver(BaseHTTPRequestHandler):
    """Answers each path with its scripted answers in turn (then 200): a status, "hold" (answer 200
    once `release` is set) or a number of seconds to sleep first. Records every request."""

    script: dict[str, list] = {}
    seen: list[dict] = []
    open_requests: set[str] = set()
    release = threading.Event()
    lock = threading.Lock()

    def do_POST(self):
        body = self.rfile.read(int(self.headers.get("content-length") or 0))
        with self.lock:
            type(self).seen.append({"path": self.path, "headers": {k.lower(): v for k, v in self.headers.items()},
                                    "body": body, "at": time.monotonic()})
            answers = type(self).script.get(self.path, [])
            answer = answers.pop(0) if answers else 200
            type(self).open_requests.add(self.path)
        try:
            if answer == "hold":
                self.release.wait(60)
                answer = 200
            elif isinstance(answer, float):
                time.sleep(answer)
                answer = 200
            self.send_response(answer)
            self.send_header("Content-Length", "2")
            self.end_headers()
            self.wfile.write(b"ok")
        except OSError:
            pass  # the service gave up on us
        finally:
            with self.lock:
                type(self).open_requests.discard(self.path)

    def log_message(self, *a):
        pass

    @classmethod
    def requests(cls, path: str) -> list[dict]:
        with cls.lock:
            return [r for r in cls.seen if r["path"] == path]


@pytest.fixture(scope="module")
def receiver():
    server = ThreadingHTTPServer(("127.0.0.1", 0), Receiver)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}"
    server.shutdown()
    server.server_close()


@pytest.fixture(scope="module")
def hooked(redis_url, tmp_path_factory):
    """`handsplice serve --workers 1` on the test Redis: API, one splice worker, one webhook worker."""
    root = tmp_path_factory.mktemp("hooked")
    env = service_env(redis_url, root / "data", f"hs-hooks-{uuid.uuid4().hex[:8]}", retries=0,
                      webhook_secret=SECRET, webhook_allow_hosts="127.0.0.1", webhook_backoff_s="[2]",
                      webhook_retry_for_s=60, webhook_timeout_s=TIMEOUT_S)
    port = free_port()
    log = open(root / "serve.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "handsplice.cli", "serve", "--port", str(port), "--workers", "1"],
                            env=env, cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"

    def ready():
        if proc.poll() is not None:
            raise AssertionError("serve died:\n" + (root / "serve.log").read_text()[-3000:])
        try:
            return httpx.get(f"{url}/readyz", timeout=2).status_code == 200
        except httpx.HTTPError:
            return False

    try:
        wait_until(ready, 90, "handsplice serve to be ready")
        yield url
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(40)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        assert "webhook worker" in (root / "serve.log").read_text()


def _submit(hs: Client, mocap, notify: dict, **kw):
    return hs.submit(mocap / kw.pop("body", BODY), mocap / HAND, options=OPTIONS, notify=notify, **kw)


def _deliveries(hs: Client, job_id: str, n: int, state: str, timeout: float = 90) -> list[dict]:
    def settled():
        d = hs.deliveries(job_id)["deliveries"]
        return d if len(d) == n and all(x["state"] == state for x in d) else None

    return wait_until(settled, timeout, f"{n} delivery(ies) of job {job_id} to be {state}", interval=0.1)


def test_signed_delivery_retried_after_a_500_with_the_same_id(hooked, receiver, mocap_dir):
    Receiver.script["/flaky"] = [500]
    with Client(hooked) as hs:
        job = _submit(hs, mocap_dir, {"url": f"{receiver}/flaky"}, metadata={"shot": "sh030"})
        assert job.notify is not None and job.notify.events == ["succeeded", "failed", "canceled"]
        assert hs.wait(job.id, timeout=120).status == "succeeded"
        (delivery,) = _deliveries(hs, job.id, 1, "delivered")
        shown = hs.http.get(f"/v1/jobs/{job.id}").json()

    first, second = Receiver.requests("/flaky")
    assert first["headers"]["webhook-id"] == second["headers"]["webhook-id"] == delivery["webhook_id"]
    # the 2 s backoff; RQ schedules in whole seconds, so the retry may come up to a second early
    assert second["at"] - first["at"] >= 1.0
    verifier = Webhook(SECRET)
    for r in (first, second):
        assert r["headers"]["content-type"] == "application/json"
        payload = verifier.verify(r["body"], r["headers"])  # raises unless the signature is right
        assert payload == {**shown, "type": "job.succeeded"}  # the job as GET shows it, plus type
    with pytest.raises(WebhookVerificationError):
        verifier.verify(second["body"].replace(b"sh030", b"sh031"), second["headers"])
    with pytest.raises(WebhookVerificationError):
        Webhook("whsec_" + base64.b64encode(b"another-secret-of-32-bytes-long!").decode()).verify(
            second["body"], second["headers"])

    assert delivery["type"] == "job.succeeded" and delivery["url"] == f"{receiver}/flaky"
    a1, a2 = delivery["attempts"]
    assert (a1["status_code"], a1["error"], a2["status_code"], a2["error"]) == (500, "answered 500", 200, None)
    assert a1["address"] == a2["address"] == "127.0.0.1" and a2["answer"] == "ok"


def test_only_the_events_asked_for_and_failed_and_canceled_ends(hooked, receiver, mocap_dir, tmp_path):
    lines = (mocap_dir / BODY).read_bytes().split(b"\n")
    k = next(i for i, line in enumerate(lines) if line.startswith(b"Frame Time")) + 50
    lines[k] = b" ".join(lines[k].split()[:5])  # only the worker's full read sees this
    (tmp_path / "cut.bvh").write_bytes(b"\n".join(lines))
    only_failed = {"url": f"{receiver}/failures", "events": ["failed"]}
    with Client(hooked) as hs:
        fine = _submit(hs, mocap_dir, only_failed)
        broken = hs.submit(tmp_path / "cut.bvh", mocap_dir / HAND, options=OPTIONS, notify=only_failed)
        long = hs.submit(("long.bvh", long_body(mocap_dir)), mocap_dir / HAND, options=OPTIONS,
                         notify={"url": f"{receiver}/canceled"})
        assert hs.wait(fine.id, timeout=120).status == "succeeded"
        assert hs.wait(broken.id, timeout=120).status == "failed"
        (failed,) = _deliveries(hs, broken.id, 1, "delivered")
        assert hs.cancel(long.id).status == "canceled"
        (canceled,) = _deliveries(hs, long.id, 1, "delivered")
        time.sleep(1.5)
        assert hs.deliveries(fine.id)["deliveries"] == []  # succeeded was not asked for
    (r,) = Receiver.requests("/failures")
    body = json.loads(r["body"])
    assert body["type"] == failed["type"] == "job.failed" and body["id"] == broken.id
    assert body["error"]["code"] == "bvh_invalid"
    (r,) = Receiver.requests("/canceled")
    assert json.loads(r["body"])["type"] == canceled["type"] == "job.canceled"
    Webhook(SECRET).verify(r["body"], r["headers"])


def test_a_resubmission_from_the_qc_page_notifies_whoever_the_first_job_notified(hooked, receiver, mocap_dir):
    """from_job without a notify part keeps the parent's webhook; with one, uses its own."""
    with Client(hooked) as hs:
        first = _submit(hs, mocap_dir, {"url": f"{receiver}/pipeline", "events": ["succeeded"]})
        assert hs.wait(first.id, timeout=120).status == "succeeded"
        fixed = hs.http.post("/v1/jobs", files={"from_job": (None, first.id)})
        assert fixed.status_code == 202, fixed.text
        fixed = fixed.json()
        assert fixed["notify"] == {"url": f"{receiver}/pipeline", "events": ["succeeded"]}
        assert hs.wait(fixed["id"], timeout=120).status == "succeeded"
        (delivery,) = _deliveries(hs, fixed["id"], 1, "delivered")
        elsewhere = hs.http.post("/v1/jobs", files={"from_job": (None, first.id),
                                                    "notify": (None, f'{{"url": "{receiver}/other"}}')})
        assert elsewhere.status_code == 202 and elsewhere.json()["notify"]["url"] == f"{receiver}/other"
        hs.cancel(elsewhere.json()["id"])
    bodies = [json.loads(r["body"]) for r in Receiver.requests("/pipeline")]
    assert sorted(b["id"] for b in bodies) == sorted([first.id, fixed["id"]])
    assert next(b for b in bodies if b["id"] == fixed["id"])["parent_job"] == first.id


def test_a_slow_receiver_does_not_hold_the_splice_worker(hooked, receiver, mocap_dir):
    """The receiver holds the first delivery open; meanwhile the one splice worker takes and
    finishes another job. Released, the delivery completes."""
    Receiver.release.clear()
    Receiver.script["/hold"] = ["hold"]
    try:
        with Client(hooked) as hs:
            job = _submit(hs, mocap_dir, {"url": f"{receiver}/hold"})
            assert hs.wait(job.id, timeout=120).status == "succeeded"
            wait_until(lambda: "/hold" in Receiver.open_requests, 30, "the delivery to reach the receiver", 0.05)
            other = _submit(hs, mocap_dir, {"url": f"{receiver}/other"})
            assert hs.wait(other.id, timeout=120).status == "succeeded"
            assert "/hold" in Receiver.open_requests  # spliced while the delivery was still waiting
            assert hs.deliveries(job.id)["deliveries"][0]["attempts"] == []
            Receiver.release.set()
            (delivery,) = _deliveries(hs, job.id, 1, "delivered")
    finally:
        Receiver.release.set()
    (attempt,) = delivery["attempts"]
    assert attempt["status_code"] == 200 and attempt["duration_s"] > 0


def test_an_attempt_gives_up_after_its_timeout(receiver):
    from lifecycle.webhooks import WebhookSettings, _attempt, secret_key

    Receiver.script["/sleepy"] = [3.0]
    attempt, may_retry = _attempt(f"{receiver}/sleepy", "msg_3", b"{}", secret_key(SECRET),
                                  WebhookSettings(allow_hosts="127.0.0.1", timeout_s=1))
    assert attempt.status_code is None and attempt.error == "no answer within 1 s" and may_retry
    assert 1 <= attempt.duration_s < 2.5


@pytest.mark.parametrize("url", [
    "http://10.1.2.3/hook", "http://192.168.0.10:8080/hook", "http://172.16.5.4/hook",
    "http://169.254.169.254/latest/meta-data/", "http://[::1]:9000/hook", "http://[fd00::1]/hook",
    "http://localhost:9000/hook",  # a name that resolves to loopback: checked after DNS
    "http://0.0.0.0/hook", "http://100.64.0.1/hook", "ftp://example.com/hook", "http://user:pw@example.com/",
])
def test_private_and_odd_addresses_are_refused_at_submission(hooked, mocap_dir, url):
    with Client(hooked) as hs:
        with pytest.raises(InputRejected) as e:
            _submit(hs, mocap_dir, {"url": url})
    assert e.value.code == "notify_url_refused" and e.value.part == "notify" and e.value.status == 422


def test_notify_schema_errors_are_refused(hooked, mocap_dir):
    with Client(hooked) as hs:
        for notify in ({"url": "https://example.com/hook", "events": ["done"]}, {"events": ["failed"]},
                       {"url": "https://example.com/hook", "events": []}, ["https://example.com/hook"]):
            with pytest.raises(InputRejected) as e:
                _submit(hs, mocap_dir, notify)
            assert e.value.code == "notify_invalid" and e.value.part == "notify", notify


def test_the_address_is_checked_again_at_delivery_and_the_checked_one_is_used(receiver):
    """The worker's own check: a host that resolves to loopback is refused before any byte is sent
    unless allow-listed by name; an allowed one is reached at the address that was checked."""
    from lifecycle.webhooks import WebhookSettings, _attempt, secret_key

    key, port = secret_key(SECRET), receiver.rsplit(":", 1)[1]
    before = len(Receiver.requests("/direct"))
    attempt, may_retry = _attempt(f"http://localhost:{port}/direct", "msg_1", b"{}", key,
                                  WebhookSettings(allow_hosts="127.0.0.1", timeout_s=TIMEOUT_S))
    assert attempt.status_code is None and "loopback" in attempt.error and not may_retry
    assert len(Receiver.requests("/direct")) == before
    attempt, _ = _attempt(f"http://localhost:{port}/direct", "msg_2", b"{}", key,
                          WebhookSettings(allow_hosts="localhost", timeout_s=TIMEOUT_S))
    assert attempt.status_code == 200 and attempt.address in ("127.0.0.1", "::1")
    (r,) = Receiver.requests("/direct")[before:]
    assert r["headers"]["host"] == f"localhost:{port}" and r["headers"]["webhook-id"] == "msg_2"
    Webhook(SECRET).verify(r["body"], r["headers"])


def test_notify_is_refused_when_the_service_has_no_secret_or_a_malformed_one():
    from lifecycle.webhooks import WebhookSettings, check_notify

    with pytest.raises(ValueError, match="HANDSPLICE_WEBHOOK_SECRET"):
        check_notify({"url": "https://example.com/hook"}, WebhookSettings(_env_file=None, secret=None))
    with pytest.raises(ValueError, match="whsec_"):
        check_notify({"url": "https://example.com/hook"}, WebhookSettings(secret="plain-secret"))
