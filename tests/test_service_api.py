"""API v1 as a client meets it: every 4xx answer, listing, cancel of a queued job, the OpenAPI
document, and memory during a large streamed upload. Real Redis throughout."""

from __future__ import annotations

import json
import socket
import time
import uuid
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient

from conftest import peak_rss_growth_mb
from service.app import create_app
from service.openapi import PATH as OPENAPI_PATH
from service.openapi import document
from service.settings import Settings

BODY = "body_cmu_19_09_conversation_explain_gestures_walk.bvh"
HAND = "hand_leap_jaanga_gesture-typing.bvh"


def files(mocap: Path, body: str = BODY, hand: str = HAND, **fields) -> list:
    parts = [("body", (body, (mocap / body).read_bytes())), ("hand", (hand, (mocap / hand).read_bytes()))]
    return parts + [(k, (None, v if isinstance(v, str) else json.dumps(v))) for k, v in fields.items()]


@pytest.fixture(scope="module")
def idle(redis_url, tmp_path_factory):
    """The app in-process on a queue no worker listens to: jobs stay queued."""
    settings = Settings(REDIS_URL=redis_url, data_dir=tmp_path_factory.mktemp("idle"),
                        queue=f"hs-idle-{uuid.uuid4().hex[:8]}", max_upload_mb=0.5, max_metadata_bytes=64,
                        max_field_kb=1)
    with TestClient(create_app(settings)) as client:
        client.settings = settings
        yield client


def assert_error(r: httpx.Response, status: int, code: str, part: str | None = None) -> dict:
    assert r.status_code == status, r.text
    body = r.json()
    assert body["code"] == code, body
    assert body["message"]
    if part is not None:
        assert body.get("part") == part, body
    return body


# ---------------------------------------------------------------- 4xx on submit

def test_not_multipart_is_415(service):
    with service.client() as c:
        r = c.post("/v1/jobs", json={"body": "x"})
    assert_error(r, 415, "unsupported_media_type")
    assert "curl -F body=@" in r.json()["message"]


def test_multipart_without_boundary_is_400(service):
    with service.client() as c:
        r = c.post("/v1/jobs", content=b"--x\r\n", headers={"Content-Type": "multipart/form-data"})
    assert_error(r, 400, "malformed_multipart")


def test_truncated_multipart_is_400(service, mocap_dir):
    data = (b'--XYZ\r\nContent-Disposition: form-data; name="body"; filename="b.bvh"\r\n\r\n'
            + (mocap_dir / BODY).read_bytes()[:5000])
    with service.client() as c:
        r = c.post("/v1/jobs", content=data, headers={"Content-Type": "multipart/form-data; boundary=XYZ"})
    assert_error(r, 400, "malformed_multipart")


@pytest.mark.parametrize("missing", ["body", "hand"])
def test_missing_part_is_422(service, mocap_dir, missing):
    parts = [p for p in files(mocap_dir) if p[0] != missing]
    with service.client() as c:
        r = c.post("/v1/jobs", files=parts)
    assert_error(r, 422, "missing_part", missing)


def test_unknown_and_duplicate_parts_are_422(service, mocap_dir):
    with service.client() as c:
        r = c.post("/v1/jobs", files=files(mocap_dir) + [("hands", ("h.bvh", b"x"))])
        assert_error(r, 422, "unknown_part", "hands")
        r = c.post("/v1/jobs", files=files(mocap_dir) + [("hand", ("h.bvh", b"x"))])
        assert_error(r, 422, "duplicate_part", "hand")


@pytest.mark.parametrize("part,value,code", [
    ("options", "{side: left}", "options_invalid"),
    ("options", {"side": "middle"}, "options_invalid"),
    ("options", {"band_pass1": 3}, "options_invalid"),
    ("constraints", "[1, 2", "constraint_invalid"),
    ("constraints", {"pairs": [{"body_frame": 10}]}, "constraint_invalid"),
    ("constraints", {"pairs": [{"body_frame": 100000, "hand_frame": 3}]}, "constraint_invalid"),
    ("metadata", "not json", "metadata_invalid"),
    ("metadata", [1, 2], "metadata_invalid"),
])
def test_bad_json_parts_are_422_naming_the_part(service, mocap_dir, part, value, code):
    with service.client() as c:
        r = c.post("/v1/jobs", files=files(mocap_dir, **{part: value}))
    body = assert_error(r, 422, code, part)
    assert part in body["message"]


def test_invalid_bvh_is_422_naming_part_and_file(service, mocap_dir):
    bad = b"HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n"
    with service.client() as c:
        r = c.post("/v1/jobs", files=[("body", ("body.bvh", (mocap_dir / BODY).read_bytes())),
                                      ("hand", ("take7_hand.bvh", bad))])
    body = assert_error(r, 422, "bvh_invalid", "hand")
    assert "take7_hand.bvh" in body["message"]
    assert "/blobs/" not in body["message"]  # our storage paths never leak


def test_binary_garbage_is_422(service, mocap_dir):
    junk = bytes(range(256)) * 64
    with service.client() as c:
        r = c.post("/v1/jobs", files=[("body", ("body.bvh", (mocap_dir / BODY).read_bytes())), ("hand", ("h.fbx", junk))])
    assert_error(r, 422, "bvh_invalid", "hand")


def test_clip_without_hand_joints_is_422(service, mocap_dir):
    legs = (b"HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
            b" JOINT LeftUpLeg\n {\n  OFFSET 1 0 0\n  CHANNELS 3 Zrotation Xrotation Yrotation\n"
            b"  End Site\n  {\n   OFFSET 0 -1 0\n  }\n }\n}\nMOTION\nFrames: 2\nFrame Time: 0.1\n"
            b"0 0 0 0 0 0 0 0 0\n0 0 0 0 0 0 1 1 1\n")
    with service.client() as c:
        r = c.post("/v1/jobs", files=[("body", ("legs.bvh", legs)), ("hand", (HAND, (mocap_dir / HAND).read_bytes()))])
    assert_error(r, 422, "joint_roles_not_found")


def test_declared_size_over_limit_is_413_before_upload(service):
    host, port = service.url.removeprefix("http://").split(":")
    with socket.create_connection((host, int(port)), timeout=10) as s:
        s.sendall(b"POST /v1/jobs HTTP/1.1\r\nHost: x\r\nContent-Type: multipart/form-data; boundary=B\r\n"
                  b"Content-Length: 100000000000\r\n\r\n")
        answer = b""
        while b"}" not in answer:
            chunk = s.recv(65536)
            if not chunk:
                break
            answer += chunk
    head, _, body = answer.decode().partition("\r\n\r\n")
    assert head.startswith("HTTP/1.1 413"), head
    assert json.loads(body)["code"] == "upload_too_large"


def test_file_over_limit_is_413_and_leaves_nothing(idle, mocap_dir):
    big = b"HIERARCHY\n" + b"x" * (idle.settings.max_upload_bytes + 1)
    r = idle.post("/v1/jobs", files=[("body", ("big.bvh", big)), ("hand", (HAND, (mocap_dir / HAND).read_bytes()))])
    assert_error(r, 413, "upload_too_large", "body")
    blobs = idle.settings.data_dir / "blobs"
    assert not any(blobs.iterdir())


def test_json_part_over_limit_is_413(idle, mocap_dir):
    pairs = [{"body_frame": k, "hand_frame": k} for k in range(100)]
    r = idle.post("/v1/jobs", files=files(mocap_dir, constraints={"pairs": pairs}))
    assert_error(r, 413, "part_too_large", "constraints")


def test_metadata_over_limit_is_422(idle, mocap_dir):
    r = idle.post("/v1/jobs", files=files(mocap_dir, metadata={"note": "y" * 100}))
    assert_error(r, 422, "metadata_invalid", "metadata")


def test_token_required_when_configured(redis_url, tmp_path, mocap_dir):
    settings = Settings(REDIS_URL=redis_url, data_dir=tmp_path, queue=f"hs-auth-{uuid.uuid4().hex[:8]}", api_token="s3cret")
    with TestClient(create_app(settings)) as c:
        r = c.get("/v1/jobs")
        assert_error(r, 401, "unauthorized")
        assert r.headers["WWW-Authenticate"] == "Bearer"
        assert_error(c.get("/v1/jobs", headers={"Authorization": "Bearer nope"}), 401, "unauthorized")
        assert c.get("/v1/jobs", headers={"Authorization": "Bearer s3cret"}).status_code == 200
        assert c.get("/healthz").status_code == 200  # probes stay open


# ---------------------------------------------------------------- 4xx on reading

def test_unknown_job_is_404_everywhere(service):
    with service.client() as c:
        for path in ("", "/result", "/alignment", "/report", "/report/warp.png"):
            assert_error(c.get(f"/v1/jobs/{'0' * 32}{path}"), 404, "job_not_found")
        assert_error(c.delete(f"/v1/jobs/{'0' * 32}"), 404, "job_not_found")
        assert_error(c.get("/v2/things"), 404, "not_found")
        assert_error(c.put("/v1/jobs"), 405, "method_not_allowed")


def test_bad_query_is_422(service):
    with service.client() as c:
        assert_error(c.get("/v1/jobs", params={"status": "done"}), 422, "request_invalid", "query")
        assert_error(c.get("/v1/jobs", params={"limit": 0}), 422, "request_invalid", "query")
        assert_error(c.get("/v1/jobs", params={"offset": -1}), 422, "request_invalid", "query")


def test_queued_job_results_are_409_then_cancel_then_delete(idle, mocap_dir):
    r = idle.post("/v1/jobs", files=files(mocap_dir, metadata={"asset": "chr_hero", "take": 3}))
    assert r.status_code == 202, r.text
    job = r.json()
    assert r.headers["Location"] == f"/v1/jobs/{job['id']}" == job["links"]["self"]
    assert job["status"] == "queued" and job["metadata"] == {"asset": "chr_hero", "take": 3}
    assert job["result_filename"] == "body_cmu_19_09_conversation_explain_gestures_walk_spliced.bvh"
    for link in ("result", "alignment", "report"):
        body = assert_error(idle.get(job["links"][link]), 409, "job_not_succeeded")
        assert body["job_status"] == "queued" and body["status"] == 409
    blobs = idle.settings.data_dir / "blobs" / job["id"]
    assert blobs.is_dir()

    r = idle.delete(job["links"]["self"])
    assert r.status_code == 200 and r.json()["status"] == "canceled"
    assert not blobs.exists()
    assert idle.get(job["links"]["self"]).json()["status"] == "canceled"
    assert assert_error(idle.get(job["links"]["result"]), 409, "job_not_succeeded")["job_status"] == "canceled"
    from rq.job import Job as RQJob

    from lifecycle.jobs import rq_id

    ctx = idle.app.state.ctx
    attempt = ctx.records.get(job["id"]).attempt
    assert RQJob.fetch(rq_id(job["id"], attempt), connection=ctx.conn).get_status() == "canceled"

    assert idle.delete(job["links"]["self"]).status_code == 204  # a finished job: gone for good
    assert_error(idle.get(job["links"]["self"]), 404, "job_not_found")


def test_list_newest_first_paged_and_filtered(idle, mocap_dir):
    ids = [idle.post("/v1/jobs", files=files(mocap_dir, metadata={"n": i})).json()["id"] for i in range(3)]
    idle.delete(f"/v1/jobs/{ids[1]}")
    page = idle.get("/v1/jobs", params={"limit": 2}).json()
    assert [j["id"] for j in page["jobs"]] == [ids[2], ids[1]]
    assert page["total"] >= 3 and page["links"]["next"] == "/v1/jobs?limit=2&offset=2" and page["links"]["prev"] is None
    nxt = idle.get(page["links"]["next"]).json()
    assert nxt["jobs"][0]["id"] == ids[0] and nxt["links"]["prev"] == "/v1/jobs?limit=2&offset=0"
    canceled = idle.get("/v1/jobs", params={"status": "canceled"}).json()
    assert ids[1] in [j["id"] for j in canceled["jobs"]]
    assert all(j["status"] == "canceled" for j in canceled["jobs"])
    queued = [j["id"] for j in idle.get("/v1/jobs", params={"status": "queued", "limit": 200}).json()["jobs"]]
    assert ids[0] in queued and ids[2] in queued and ids[1] not in queued


def test_idempotency_key_makes_retries_safe(idle, mocap_dir):
    key = {"Idempotency-Key": f"asset-chr_hero-sh010-take12-{uuid.uuid4().hex}"}
    first = idle.post("/v1/jobs", files=files(mocap_dir), headers=key)
    again = idle.post("/v1/jobs", files=files(mocap_dir), headers=key)
    assert first.status_code == 202 and again.status_code == 200
    assert again.json()["id"] == first.json()["id"] and again.headers["Location"] == first.headers["Location"]
    other = idle.post("/v1/jobs", files=files(mocap_dir), headers={"Idempotency-Key": uuid.uuid4().hex})
    assert other.status_code == 202 and other.json()["id"] != first.json()["id"]
    idle.delete(first.headers["Location"])  # canceled: still the job for this key
    assert idle.post("/v1/jobs", files=files(mocap_dir), headers=key).json()["id"] == first.json()["id"]
    idle.delete(first.headers["Location"])  # deleted for good: the key starts a new job
    fresh = idle.post("/v1/jobs", files=files(mocap_dir), headers=key)
    assert fresh.status_code == 202 and fresh.json()["id"] != first.json()["id"]
    assert_error(idle.post("/v1/jobs", files=files(mocap_dir), headers={"Idempotency-Key": "k" * 201}),
                 422, "request_invalid", "header")


def test_readyz_reports_missing_worker(idle):
    r = idle.get("/readyz")
    assert r.status_code == 503
    assert r.json()["checks"]["workers"] != "ok" and r.json()["checks"]["redis"] == "ok"


def test_health_and_ready_with_worker(service):
    with service.client() as c:
        assert c.get("/healthz").json()["status"] == "ok"
        r = c.get("/readyz")
        assert r.status_code == 200 and r.json()["workers"] >= 1


# ---------------------------------------------------------------- contract and resources

def test_openapi_json_is_current():
    assert OPENAPI_PATH.read_text() == document(), "api_schema/openapi.json is stale: run `make openapi`"


def test_openapi_documents_the_multipart_parts_and_errors(service):
    with service.client() as c:
        spec = c.get("/openapi.json").json()
    post = spec["paths"]["/v1/jobs"]["post"]
    props = post["requestBody"]["content"]["multipart/form-data"]["schema"]["properties"]
    assert set(props) == {"body", "hand", "constraints", "options", "metadata", "from_job", "notify"}
    assert {"202", "413", "415", "422"} <= set(post["responses"])
    assert "Constraints" in spec["components"]["schemas"] and "SpliceOptions" in spec["components"]["schemas"]


def test_100mb_upload_streams_without_buffering(service, mocap_dir, tmp_path):
    """The body part goes to disk as it arrives: the API's memory must not grow with it."""
    header = (mocap_dir / BODY).read_bytes().split(b"MOTION")[0]
    big = tmp_path / "big.bvh"
    with open(big, "wb") as f:
        f.write(header + b"MOTION\nFrames: 1\nFrame Time: 0.01\n")
        line = b"0 " * 200 + b"\n"
        f.write(line * (100 * 2**20 // len(line)))
    def upload():
        with service.client() as c, open(big, "rb") as f:
            return c.post("/v1/jobs", files={"body": ("big.bvh", f), "hand": ("h.bvh", b"not a bvh")})

    grew, r = peak_rss_growth_mb(service.api.pid, upload)
    assert_error(r, 422, "bvh_invalid", "hand")
    assert grew < 40, f"API memory grew by {grew:.0f} MB during a 100 MB upload"
