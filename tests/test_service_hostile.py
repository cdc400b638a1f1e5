"""Hostile input, sent for real: the cases of issue 8 (deep metadata, "[" * 100000, a record that
cannot be read, chunked and stalled uploads, odd methods), a hypothesis-fuzzed corpus of BVH headers
and constraints, and schemathesis over the OpenAPI document against the running service. Every
answer is a success or a JSON problem with a `code`; none is a server error."""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import REPO, free_port, service_env, stop, wait_until
from service.app import create_app
from service.keys import add_key
from service.settings import Settings

BODY = "body_cmu_19_09_conversation_explain_gestures_walk.bvh"
HAND = "hand_leap_jaanga_gesture-typing.bvh"


@pytest.fixture(scope="module")
def api(redis_url, tmp_path_factory, mocap_dir):
    """In-process app on a queue no worker listens to (jobs stay queued; nothing runs)."""
    settings = Settings(REDIS_URL=redis_url, data_dir=tmp_path_factory.mktemp("hostile"),
                        queue=f"hs-hostile-{uuid.uuid4().hex[:8]}", tenant_max_active=10_000)
    with TestClient(create_app(settings), raise_server_exceptions=False) as client:
        client.settings = settings
        client.body = (mocap_dir / BODY).read_bytes()
        client.hand = (mocap_dir / HAND).read_bytes()
        yield client


def post(c, body: bytes | None = None, hand: bytes | None = None, **fields):
    parts = [("body", ("body.bvh", c.body if body is None else body)), ("hand", ("hand.bvh", c.hand if hand is None else hand))]
    return c.post("/v1/jobs", files=parts + [(k, (None, v)) for k, v in fields.items()])


def assert_problem(r, status: int | None = None, code: str | None = None) -> dict:
    assert r.status_code < 500 or status == 500, r.text
    assert r.headers["content-type"].startswith("application/problem+json"), r.headers
    body = r.json()
    assert body["status"] == r.status_code and body["detail"] == body["message"] and body["code"], body
    assert body["type"] == f"urn:handsplice:problem:{body['code']}"
    assert body["request_id"] == r.headers["x-request-id"]
    if status is not None:
        assert r.status_code == status, body
    if code is not None:
        assert body["code"] == code, body
    return body


def cancel(c, r) -> None:
    if r.status_code == 202:
        c.delete(r.json()["links"]["self"])


# ---------------------------------------------------------------- the cases of issue 8

def nested(depth: int) -> str:
    return '{"a": ' * depth + "1" + "}" * depth


@pytest.mark.parametrize("metadata,limit", [
    (nested(200), "max_depth"),  # 1.2 KB, under the size limit: accepted before, then broke every listing
    (nested(9), "max_depth"),
    (json.dumps({f"k{i}": i for i in range(65)}), "max_keys"),
    (json.dumps({"note": "x" * 1025}), "max_string_bytes"),
    (json.dumps({"x" * 1025: 1}), "max_string_bytes"),
    (json.dumps({"a": [[[[[[[[[1]]]]]]]]]}), "max_depth"),
])
def test_metadata_over_its_limits_is_422_naming_the_limit(api, metadata, limit):
    body = assert_problem(post(api, metadata=metadata), 422, "metadata_invalid")
    assert body["part"] == "metadata" and body["limit"] == limit
    assert api.get("/v1/jobs").status_code == 200


def test_metadata_at_its_limits_is_accepted_and_listed(api):
    at_limit = {f"k{i}": "é" * 512 for i in range(63)} | {"deep": nested(6)}  # depth 8 with the value's
    r = post(api, metadata=json.dumps(at_limit))
    if r.status_code == 422:  # the 4 KB size limit comes first for this one: shrink it
        at_limit = {"k": "é" * 512, "deep": json.loads(nested(6))}
        r = post(api, metadata=json.dumps(at_limit))
    assert r.status_code == 202, r.text
    assert any(j["id"] == r.json()["id"] for j in api.get("/v1/jobs?limit=200").json()["jobs"])
    cancel(api, r)


@pytest.mark.parametrize("part,value", [
    ("constraints", "[" * 100000),
    ("options", "{" * 100000),
    ("metadata", "[" * 3000),
    ("metadata", '{"n": ' + "9" * 5000 + "}"),  # int() would refuse it with a ValueError
    ("metadata", '{"n": NaN}'),
    ("metadata", '{"n": 1e999}'),
    ("metadata", '{"s": "\\ud800"}'),  # a lone surrogate cannot be stored as UTF-8
    ("constraints", '{"pairs": [{"body_frame": 1e999, "hand_frame": 1}]}'),
    ("options", b"\xff\xfe\x00garbage"),
])
def test_hostile_json_parts_are_4xx_problems(api, part, value):
    r = post(api, **{part: value})
    body = assert_problem(r)
    assert 400 <= r.status_code < 500 and body["part"] == part, body
    assert api.get("/v1/jobs").status_code == 200


def test_an_unreadable_record_breaks_neither_the_listing_nor_the_service(api):
    r = post(api)
    assert r.status_code == 202, r.text
    job_id = r.json()["id"]
    api.app.state.ctx.conn.set(f"{api.settings.queue}:job:{job_id}", b'{"id": "' + job_id.encode() + b'", "status": 7')
    listing = api.get("/v1/jobs?limit=200")
    assert listing.status_code == 200 and all(j["id"] != job_id for j in listing.json()["jobs"])
    body = assert_problem(api.get(f"/v1/jobs/{job_id}"), 500, "internal_error")  # the catch-all: JSON, with an id
    assert body["request_id"] in body["message"]
    assert api.get("/healthz").status_code == 200


def test_405_names_every_allowed_method(api):
    r = api.request("PUT", "/v1/jobs/abc")
    assert_problem(r, 405, "method_not_allowed")
    allowed = [m.strip() for m in r.headers["allow"].split(",")]
    assert set(allowed) == {"GET", "DELETE"}
    assert set(m.strip() for m in api.request("PATCH", "/v1/jobs").headers["allow"].split(",")) == {"GET", "POST"}
    for m in allowed:
        assert api.request(m, "/v1/jobs/abc").status_code != 405


def test_unknown_paths_and_bad_queries_are_problems(api):
    assert_problem(api.get("/v2/nothing"), 404, "not_found")
    assert_problem(api.get("/v1/jobs?limit=100000"), 422, "request_invalid")
    assert_problem(api.get("/v1/jobs/" + "x" * 5000), 404, "job_not_found")


def test_a_header_with_no_motion_line_is_refused_cheaply(api):
    """Megabytes of joints and no MOTION: refused as bad input, in bounded time (see bench/)."""
    joints = "".join(f"JOINT j{i}\n{{\nOFFSET 0 0 0\nCHANNELS 3 Zrotation Xrotation Yrotation\n" for i in range(60000))
    junk = ("HIERARCHY\nROOT Hips\n{\nOFFSET 0 0 0\nCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation "
            "Yrotation\n" + joints).encode()
    t0 = time.perf_counter()
    r = post(api, body=junk)
    elapsed = time.perf_counter() - t0
    body = assert_problem(r)
    assert r.status_code in (413, 422) and body["part"] == "body", body
    print(f"{len(junk) / 2**20:.1f} MB header without MOTION refused in {elapsed:.2f} s ({body['code']})")


def test_frame_time_of_an_hour_is_refused_at_submission(api):
    text = api.body.decode()
    head, _, motion = text.partition("MOTION")
    lines = motion.strip().splitlines()
    short = head + "MOTION\nFrames: 40\nFrame Time: 3600\n" + "\n".join(lines[2:42]) + "\n"
    body = assert_problem(post(api, body=short.encode()), 422, "limit_exceeded")
    assert body["part"] == "body" and body["limit"].startswith("HANDSPLICE_MAX_")


# ---------------------------------------------------------------- fuzzed corpus (hypothesis)

TOKENS = ["HIERARCHY", "ROOT", "JOINT", "End Site", "{", "}", "OFFSET", "CHANNELS", "MOTION", "Frames:",
          "Frame Time:", "Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation",
          "Hips", "RightHand", "RightHandIndex1", "LeftForeArm", "0", "1", "3", "6", "-1", "1e308", "nan",
          "inf", "0.0083333", "3600", "99999999999", "\t", "\x00", "é", "\r"]


def _real_header(mocap: Path) -> list[str]:
    return (mocap / HAND).read_text().partition("MOTION")[0].splitlines()


@st.composite
def bvh_texts(draw, header: list[str]):
    """A real header mutated (lines dropped, duplicated, tokens swapped), or token soup."""
    if draw(st.booleans()):
        lines = list(header)
        for _ in range(draw(st.integers(1, 6))):
            i = draw(st.integers(0, len(lines) - 1))
            op = draw(st.sampled_from(["drop", "dup", "token", "number"]))
            if op == "drop":
                lines.pop(i)
            elif op == "dup":
                lines[i:i] = [lines[i]] * draw(st.integers(1, 50))
            elif op == "token":
                words = lines[i].split()
                words.insert(draw(st.integers(0, len(words))), draw(st.sampled_from(TOKENS)))
                lines[i] = " ".join(words)
            else:
                lines[i] = lines[i].rsplit(" ", 1)[0] + " " + draw(st.sampled_from(["nan", "-1", "1e308", "3600", "0"]))
        motion = draw(st.sampled_from(["", "MOTION\n", "MOTION\nFrames: 2\nFrame Time: 0.01\n0 0 0\n",
                                       "MOTION\nFrames: 100000000\nFrame Time: 3600\n", "MOTION\nFrames: -3\n"]))
        return "\n".join(lines) + "\n" + motion
    return " ".join(draw(st.lists(st.sampled_from(TOKENS), max_size=200)))


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-2**40, 2**40) | st.floats(allow_nan=False) | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=10), inner, max_size=5),
    max_leaves=30)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                 HealthCheck.too_slow])
@given(data=st.data())
def test_fuzzed_bvh_headers_never_break_the_api(api, mocap_dir, data):
    text = data.draw(bvh_texts(_real_header(mocap_dir)))
    which = data.draw(st.sampled_from(["body", "hand"]))
    r = post(api, **{which: text.encode("utf-8", "surrogatepass")})
    if r.status_code != 202:
        assert_problem(r)
    cancel(api, r)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                 HealthCheck.too_slow])
@given(part=st.sampled_from(["constraints", "options", "metadata"]),
       value=json_values.map(json.dumps) | st.text(max_size=200) | st.binary(max_size=200))
def test_fuzzed_json_parts_never_break_the_api(api, part, value):
    r = post(api, **{part: value})
    if r.status_code != 202:
        assert_problem(r)
    cancel(api, r)


# ---------------------------------------------------------------- uploads against a real server

@pytest.fixture(scope="module")
def small_api(redis_url, tmp_path_factory):
    """uvicorn with a 1 MB upload limit and a 1 s read timeout (no worker: nothing needs to run)."""
    root = tmp_path_factory.mktemp("small-api")
    env = service_env(redis_url, root / "data", f"hs-small-{uuid.uuid4().hex[:8]}", max_upload_mb=1,
                      upload_read_timeout_s=1)
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "uvicorn", "service.app:create_app", "--factory", "--host",
                             "127.0.0.1", "--port", str(port)], env=env, cwd=REPO,
                            stdout=open(root / "api.log", "wb"), stderr=subprocess.STDOUT)

    def up():
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=1):
                return True
        except OSError:
            assert proc.poll() is None, (root / "api.log").read_text()
            return False

    wait_until(up, 60, "the API")
    yield port, root / "data"
    stop(proc)


def raw_post(port: int, head_and_body_parts, pause_s: float = 0.0, read_timeout: float = 30) -> tuple[int, dict]:
    with socket.create_connection(("127.0.0.1", port), timeout=read_timeout) as s:
        for i, chunk in enumerate(head_and_body_parts):
            try:
                s.sendall(chunk)
            except (BrokenPipeError, ConnectionResetError):
                break
            if i == 0 and pause_s:
                time.sleep(pause_s)
        data = b""
        while b"\r\n\r\n" not in data or len(data) < data.index(b"\r\n\r\n") + 4 + _length(data):
            got = s.recv(65536)
            if not got:
                break
            data += got
    head, _, body = data.partition(b"\r\n\r\n")
    status = int(head.split(b" ", 2)[1])
    return status, json.loads(body[:_length(data)] if _length(data) else body)


def _length(data: bytes) -> int:
    head = data.partition(b"\r\n\r\n")[0].decode("latin-1").lower()
    for line in head.split("\r\n"):
        if line.startswith("content-length:"):
            return int(line.split(":")[1])
    return 0


def _chunk(b: bytes) -> bytes:
    return f"{len(b):x}\r\n".encode() + b + b"\r\n"


HEAD = (b"POST /v1/jobs HTTP/1.1\r\nHost: x\r\nContent-Type: multipart/form-data; boundary=B\r\n"
        b"Transfer-Encoding: chunked\r\n\r\n")


def test_chunked_upload_over_the_limit_is_413(small_api):
    port, data_dir = small_api
    part = _chunk(b'--B\r\nContent-Disposition: form-data; name="body"; filename="b.bvh"\r\n\r\n')
    status, body = raw_post(port, [HEAD + part] + [_chunk(b"x" * 65536)] * 40 + [b"0\r\n\r\n"])
    assert status == 413 and body["code"] == "upload_too_large" and body["part"] == "body", body
    wait_until(lambda: not any(p.is_file() for p in (data_dir / "blobs").rglob("*")), 10, "the partial blob to go")


def test_chunked_junk_outside_parts_is_bounded_too(small_api):
    port, _ = small_api
    epilogue = [_chunk(b"\r\n" + b"y" * 65536)] * 50  # preamble bytes belong to no part
    status, body = raw_post(port, [HEAD] + epilogue + [b"0\r\n\r\n"])
    assert status in (400, 413), body
    assert body["code"] in ("upload_too_large", "malformed_multipart")


def test_a_stalled_upload_is_408_not_a_hang(small_api):
    port, _ = small_api
    part = _chunk(b'--B\r\nContent-Disposition: form-data; name="body"; filename="b.bvh"\r\n\r\nHIER')
    t0 = time.monotonic()
    status, body = raw_post(port, [HEAD + part, _chunk(b"ARCHY")], pause_s=4)
    assert status == 408 and body["code"] == "upload_timeout", body
    assert body["limit"] == "HANDSPLICE_UPLOAD_READ_TIMEOUT_S"
    assert time.monotonic() - t0 < 15


# ---------------------------------------------------------------- logs

def test_logs_are_json_lines_with_the_request_id(redis_url, tmp_path):
    env = service_env(redis_url, tmp_path / "data", f"hs-logs-{uuid.uuid4().hex[:8]}")
    port = free_port()
    log = tmp_path / "serve.log"
    proc = subprocess.Popen([sys.executable, "-m", "service", "--port", str(port), "--workers", "0"], env=env,
                            cwd=REPO, stdout=subprocess.DEVNULL, stderr=open(log, "wb"))
    try:
        import httpx

        def answer():
            try:
                return httpx.get(f"http://127.0.0.1:{port}/v1/jobs/nope", headers={"X-Request-ID": "trace-42"},
                                 timeout=2)
            except httpx.HTTPError:
                return None

        r = wait_until(answer, 60, "the API")
        assert r.status_code == 404 and r.headers["x-request-id"] == "trace-42"
        wait_until(lambda: b"trace-42" in log.read_bytes(), 10, "the access log line")
    finally:
        stop(proc)
    records = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    assert records and all({"ts", "level", "logger", "msg"} <= set(r) for r in records)
    hit = [r for r in records if r.get("request_id") == "trace-42"]
    assert hit and hit[0]["status"] == 404 and hit[0]["path"] == "/v1/jobs/nope"


# ---------------------------------------------------------------- schemathesis over the OpenAPI

def test_schemathesis_finds_no_server_error(service, tmp_path):
    """Every operation of api_schema/openapi.json, fuzzed against the running API and worker, with an
    admin key (so that auth is on, as in production). Checks: all but positive_data_acceptance (a
    schema cannot say that `body` must be a BVH file, so schema-valid bytes are rightly refused)."""
    st_bin = shutil.which("schemathesis", path=str(Path(sys.executable).parent))
    assert st_bin, "schemathesis is in the test extra: pip install -e '.[test]'"
    keys_file = service.data_dir / "api_keys.json"
    key, _ = add_key(keys_file, "fuzz", admin=True)
    try:
        r = subprocess.run([st_bin, "run", str(REPO / "api_schema" / "openapi.json"), "--url", service.url,
                            "-H", f"Authorization: Bearer {key}", "--checks", "all",
                            "--exclude-checks", "positive_data_acceptance", "--max-examples", "25", "--seed", "8",
                            "--request-timeout", "30", "--no-color"],
                           capture_output=True, text=True, timeout=600, cwd=tmp_path)
    finally:
        keys_file.unlink()
    out = r.stdout + r.stderr
    print(out[-3000:])
    assert r.returncode == 0, out[-6000:]
    assert "Server error" not in out
