"""API keys and tenants as a studio meets them: keys made with the real `handsplice keys` CLI, one
tenant never seeing another's jobs, per-tenant idempotency and quotas, revocation without restart,
open docs and a terse /readyz. Real Redis, app in-process on a queue no worker listens to."""

from __future__ import annotations

import os
import subprocess
import sys
import uuid
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.settings import Settings

REPO = Path(__file__).resolve().parents[1]
BODY = "body_cmu_19_09_conversation_explain_gestures_walk.bvh"
HAND = "hand_leap_jaanga_gesture-typing.bvh"


def keys_cli(keys_file: Path, *args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith("HANDSPLICE_")}
    env["HANDSPLICE_API_KEYS_FILE"] = str(keys_file)
    return subprocess.run([sys.executable, "-m", "handsplice.cli", "keys", *args], env=env, cwd=REPO,
                          capture_output=True, text=True, timeout=60)


def add_key(keys_file: Path, tenant: str, *flags: str) -> str:
    r = keys_cli(keys_file, "add", tenant, *flags)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert len(lines) == 1 and lines[0].startswith("hs_"), r.stdout  # the key, alone on stdout
    return lines[0]


def auth(key: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {key}"}


@pytest.fixture(scope="module")
def studio(redis_url, tmp_path_factory, mocap_dir):
    root = tmp_path_factory.mktemp("tenants")
    keys_file = root / "keys" / "api_keys.json"
    keys = {"a": add_key(keys_file, "studio_a"), "b": add_key(keys_file, "studio_b"),
            "admin": add_key(keys_file, "ops", "--admin")}
    settings = Settings(REDIS_URL=redis_url, data_dir=root / "data", queue=f"hs-ten-{uuid.uuid4().hex[:8]}",
                        api_keys_file=keys_file, tenant_max_active=3)
    with TestClient(create_app(settings), raise_server_exceptions=False) as client:
        client.keys, client.keys_file, client.settings = keys, keys_file, settings
        client.clip = [("body", (BODY, (mocap_dir / BODY).read_bytes())), ("hand", (HAND, (mocap_dir / HAND).read_bytes()))]
        yield client


def submit(c, key: str, **headers):
    return c.post("/v1/jobs", files=c.clip, headers={**auth(key), **headers})


def test_key_file_stores_only_hashes(studio):
    text = studio.keys_file.read_text()
    assert all(k not in text for k in studio.keys.values())
    assert oct(studio.keys_file.stat().st_mode & 0o777) == "0o600"
    listed = keys_cli(studio.keys_file, "list").stdout
    assert "studio_a" in listed and "ops\tadmin" in listed and "hs_" in listed


def test_v1_needs_a_key_docs_do_not(studio):
    r = studio.get("/v1/jobs")
    assert r.status_code == 401 and r.json()["code"] == "unauthorized"
    assert r.headers["content-type"].startswith("application/problem+json")
    assert r.headers["www-authenticate"] == "Bearer"
    r = studio.get("/v1/jobs", headers=auth("hs_00000000_not-a-key"))
    assert r.status_code == 401 and r.json()["code"] == "unauthorized"
    assert studio.get("/docs").status_code == 200
    assert studio.get("/openapi.json").status_code == 200
    assert studio.get("/healthz").status_code == 200


def test_readyz_without_key_says_only_ok_or_unavailable(studio):
    r = studio.get("/readyz")
    assert r.json() == {"status": "unavailable"}  # no worker listens on this queue
    full = studio.get("/readyz", headers=auth(studio.keys["admin"])).json()
    assert full["checks"]["redis"] == "ok" and full["workers"] == 0


def test_tenants_see_only_their_jobs_admin_sees_all(studio):
    ra, rb = submit(studio, studio.keys["a"]), submit(studio, studio.keys["b"])
    assert ra.status_code == 202 and rb.status_code == 202, (ra.text, rb.text)
    ja, jb = ra.json()["id"], rb.json()["id"]
    a, b, admin = (auth(studio.keys[k]) for k in ("a", "b", "admin"))

    assert studio.get(f"/v1/jobs/{ja}", headers=a).status_code == 200
    for path in (f"/v1/jobs/{ja}", f"/v1/jobs/{ja}/result", f"/v1/jobs/{ja}/report"):
        r = studio.get(path, headers=b)
        assert r.status_code == 404 and r.json()["code"] == "job_not_found", path
    r = studio.delete(f"/v1/jobs/{ja}", headers=b)
    assert r.status_code == 404
    assert studio.get(f"/v1/jobs/{ja}", headers=a).json()["status"] == "queued"  # untouched

    ids_b = {j["id"] for j in studio.get("/v1/jobs?limit=200", headers=b).json()["jobs"]}
    assert jb in ids_b and ja not in ids_b
    listing_b = studio.get("/v1/jobs?status=queued", headers=b).json()
    assert all(j["id"] != ja for j in listing_b["jobs"]) and listing_b["total"] == len(ids_b)
    ids_admin = {j["id"] for j in studio.get("/v1/jobs?limit=200", headers=admin).json()["jobs"]}
    assert {ja, jb} <= ids_admin
    assert studio.get(f"/v1/jobs/{jb}", headers=admin).status_code == 200
    for job_id, key in ((ja, a), (jb, b)):
        assert studio.delete(f"/v1/jobs/{job_id}", headers=key).json()["status"] == "canceled"


def test_idempotency_keys_are_per_tenant(studio):
    key = f"take-{uuid.uuid4().hex}"
    first = submit(studio, studio.keys["a"], **{"Idempotency-Key": key})
    again = submit(studio, studio.keys["a"], **{"Idempotency-Key": key})
    other = submit(studio, studio.keys["b"], **{"Idempotency-Key": key})
    assert first.status_code == 202 and again.status_code == 200 and other.status_code == 202
    assert again.json()["id"] == first.json()["id"] != other.json()["id"]
    for r, k in ((first, "a"), (other, "b")):
        studio.delete(f"/v1/jobs/{r.json()['id']}", headers=auth(studio.keys[k]))


def test_active_jobs_quota_is_429_with_retry_after(studio):
    mine = [submit(studio, studio.keys["b"]) for _ in range(3)]
    assert [r.status_code for r in mine] == [202] * 3
    r = submit(studio, studio.keys["b"])
    assert r.status_code == 429, r.text
    body = r.json()
    assert body["code"] == "tenant_active_limit" and body["limit"] == "HANDSPLICE_TENANT_MAX_ACTIVE"
    assert int(r.headers["retry-after"]) > 0
    assert submit(studio, studio.keys["a"]).status_code == 202  # another tenant is not held back
    studio.delete(f"/v1/jobs/{mine[0].json()['id']}", headers=auth(studio.keys["b"]))
    assert submit(studio, studio.keys["b"]).status_code == 202  # a slot freed by canceling


def test_revoked_key_is_403_without_restart(studio):
    key = add_key(studio.keys_file, "temp")  # added while the app runs: read again on change
    assert studio.get("/v1/jobs", headers=auth(key)).status_code == 200
    prefix = key.split("_")[0] + "_" + key.split("_")[1]
    r = keys_cli(studio.keys_file, "revoke", prefix)
    assert r.returncode == 0, r.stderr
    r = studio.get("/v1/jobs", headers=auth(key))
    assert r.status_code == 403 and r.json()["code"] == "key_revoked"
    assert keys_cli(studio.keys_file, "revoke", "hs_").returncode == 2  # ambiguous prefix


def test_metrics_need_an_admin_key(studio):
    assert studio.get("/metrics").status_code == 401
    assert studio.get("/metrics", headers=auth(studio.keys["a"])).status_code == 403
    r = studio.get("/metrics", headers=auth(studio.keys["admin"]))
    assert r.status_code == 200 and 'handsplice_jobs{state="queued"}' in r.text


def test_storage_quota(redis_url, tmp_path, mocap_dir):
    keys_file = tmp_path / "keys.json"
    key = add_key(keys_file, "tiny")
    settings = Settings(REDIS_URL=redis_url, data_dir=tmp_path / "data", queue=f"hs-ten-{uuid.uuid4().hex[:8]}",
                        api_keys_file=keys_file, tenant_max_stored_mb=0.4)
    with TestClient(create_app(settings)) as c:
        c.clip = [("body", (BODY, (mocap_dir / BODY).read_bytes())), ("hand", (HAND, (mocap_dir / HAND).read_bytes()))]
        first = submit(c, key)  # 264 KB of 400
        assert first.status_code == 202, first.text
        r = submit(c, key)
        assert r.status_code == 429 and r.json()["code"] == "tenant_storage_limit", r.text
        assert r.json()["limit"] == "HANDSPLICE_TENANT_MAX_STORED_MB"
        blobs = tmp_path / "data" / "blobs"
        assert [p.name for p in blobs.iterdir()] == [first.json()["id"]]  # nothing kept of the refused upload
        assert c.delete(first.json()["links"]["self"], headers=auth(key)).status_code == 200  # canceled: kept
        assert c.delete(first.json()["links"]["self"], headers=auth(key)).status_code == 204  # deleted: freed
        assert submit(c, key).status_code == 202


def test_legacy_token_still_works_as_admin(redis_url, tmp_path):
    settings = Settings(REDIS_URL=redis_url, data_dir=tmp_path, queue=f"hs-ten-{uuid.uuid4().hex[:8]}",
                        api_token="s3cret")
    with TestClient(create_app(settings)) as c:
        assert c.get("/v1/jobs").status_code == 401
        assert c.get("/v1/jobs", headers=auth("s3cret")).status_code == 200
        assert c.get("/metrics", headers=auth("s3cret")).status_code == 200
