"""/metrics as an operator scrapes it: jobs by state, queue depth, failures by code from a real
worker, and the job counters written in the same transaction as the state change."""

from __future__ import annotations

import re
import uuid

import redis

from conftest import wait_until
from lifecycle import metrics as job_metrics
from lifecycle.records import JobRecord, Records

BODY = "body_cmu_19_09_conversation_explain_gestures_walk.bvh"
HAND = "hand_leap_jaanga_gesture-typing.bvh"


def sample(text: str, name: str, **labels) -> float:
    want = ",".join(f'{k}="{v}"' for k, v in labels.items())
    m = re.search(rf"^{re.escape(name)}{re.escape('{' + want + '}') if want else ''} (\S+)$", text, re.M)
    return float(m.group(1)) if m else 0.0


def test_a_failed_job_shows_in_metrics(service, mocap_dir, tmp_path):
    lines = (mocap_dir / BODY).read_bytes().split(b"\n")
    k = next(i for i, line in enumerate(lines) if line.startswith(b"Frame Time")) + 30
    lines[k] = b" ".join(lines[k].split()[:5])  # a motion row cut short: only the worker sees it
    with service.client() as c:
        before = c.get("/metrics").text
        r = c.post("/v1/jobs", files=[("body", ("cut.bvh", b"\n".join(lines))),
                                      ("hand", (HAND, (mocap_dir / HAND).read_bytes()))])
        assert r.status_code == 202, r.text
        wait_until(lambda: c.get(r.json()["links"]["self"]).json()["status"] == "failed", 120, "the job to fail")
        after = c.get("/metrics")
    assert after.status_code == 200 and after.headers["content-type"].startswith("text/plain")
    text = after.text
    code = "bvh_invalid"
    assert sample(text, "handsplice_job_failures_total", code=code) == sample(before, "handsplice_job_failures_total",
                                                                               code=code) + 1
    assert sample(text, "handsplice_jobs", state="failed") >= 1
    assert "handsplice_queue_depth " in text
    assert sample(text, "handsplice_http_request_duration_seconds_count", method="POST", route="/v1/jobs",
                  status="202") >= 1
    assert sample(text, "handsplice_upload_bytes_total", part="hand") >= (mocap_dir / HAND).stat().st_size


def test_stage_durations_and_retries_are_counted_with_the_state_change(redis_url):
    conn = redis.Redis.from_url(redis_url)
    ns = f"hs-metrics-{uuid.uuid4().hex[:8]}"
    records = Records(conn, ns, 3600)
    rec = JobRecord(id=uuid.uuid4().hex, body={"filename": "b.bvh", "size": 1}, hand={"filename": "h.bvh", "size": 1},
                    result_filename="b_spliced.bvh")
    records.create(rec)
    records.transition(rec.id, "running", ("queued",))
    records.transition(rec.id, "queued", ("running",))  # a retry
    records.transition(rec.id, "running", ("queued",))
    records.transition(rec.id, "succeeded", ("running",), timings={"pass1": 0.3, "pass2": 7.0})
    got = job_metrics.read(conn, ns)
    assert got.retries == 1
    assert got.stages["pass1"].sum == 0.3 and got.stages["pass2"].sum == 7.0
    pass2 = dict(got.stages["pass2"].buckets)
    assert pass2["5.0"] == 0 and pass2["10.0"] == 1 and pass2["+Inf"] == 1
    assert records.count_by_state()["succeeded"] == 1
