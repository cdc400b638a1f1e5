"""The Python client and `handsplice submit` / `handsplice batch`, against the real running service
(API and worker processes, real Redis, real clips); the client's handling of busy answers and of
RFC 9457 error bodies against a real local HTTP server that answers as a busy or newer service would."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

from conftest import REPO, wait_until
from handsplice.client import Client, Conflict, InputRejected, NotFound, WaitTimeout
from test_service_e2e import long_body

BODY = "body_cmu_19_09_conversation_explain_gestures_walk.bvh"  # 233 frames at 120 fps
HAND = "hand_leap_jaanga_gesture-typing.bvh"  # right hand, Leap Motion
WAVE = "body_bandai_dataset-2_wave-right-hand_normal_001.bvh"  # 187 frames at 30 fps
OPTIONS = {"side": "right", "endpoints": "open"}


def handsplice(*args: str, env: dict | None = None, timeout: float = 180) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "handsplice.cli", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout, env={**os.environ, **(env or {})})


def on_a_terminal(*args: str, timeout: float = 180) -> tuple[int, str]:
    """Run the CLI with stdout and stderr on a pseudo-terminal; what the terminal showed."""
    import fcntl
    import pty
    import struct
    import termios

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))  # a terminal has a size
    proc = subprocess.Popen([sys.executable, "-m", "handsplice.cli", *args], cwd=REPO, stdin=slave,
                            stdout=slave, stderr=slave, env={**os.environ, "COLUMNS": "120"})
    os.close(slave)
    out = b""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            chunk = os.read(master, 65536)
        except OSError:  # EIO: the child closed the terminal
            break
        if not chunk:
            break
        out += chunk
    os.close(master)
    return proc.wait(timeout=30), out.decode("utf-8", "replace")


# ---------------------------------------------------------------- the client against the service

def test_client_submit_wait_download_and_list(service, mocap_dir, tmp_path):
    with Client(service.url) as hs:
        job = hs.submit(mocap_dir / BODY, mocap_dir / HAND, options=OPTIONS, metadata={"shot": "sh010", "take": 3},
                        idempotency_key=f"client-test-{tmp_path.name}")
        assert job.status in ("queued", "running") and job.metadata == {"shot": "sh010", "take": 3}
        again = hs.submit(mocap_dir / BODY, mocap_dir / HAND, options=OPTIONS, metadata={"shot": "sh010", "take": 3},
                          idempotency_key=f"client-test-{tmp_path.name}")
        assert again.id == job.id  # the same key: the same job, not a second one

        with pytest.raises(Conflict) as unfinished:
            hs.download_result(job.id, tmp_path / "early.bvh")
        assert unfinished.value.code == "job_not_succeeded" and not (tmp_path / "early.bvh").exists()

        seen = []
        done = hs.wait(job.id, timeout=120, on_poll=seen.append)
        assert done.status == "succeeded" and done.progress == 1.0, done
        assert seen[-1].status == "succeeded"
        out = hs.download_result(job.id, tmp_path / "out.bvh")
        assert out == tmp_path / "out.bvh"
        assert out.read_bytes() == hs.http.get(f"/v1/jobs/{job.id}/result").content
        named = hs.download_result(job.id, tmp_path)  # a folder: the server's file name
        assert named.name == done.result_filename and named.read_bytes() == out.read_bytes()
        alignment = hs.alignment(job.id)
        assert len(alignment["hand_frame_for_body_frame"]) == 233

        other = hs.submit(("take2.bvh", (mocap_dir / WAVE).read_bytes()), mocap_dir / HAND, options={"side": "right"})
        assert hs.wait(other.id, timeout=120).status == "succeeded"
        everything = list(hs.jobs(page_size=1))  # one job per page: every page is followed
        ids = [j.id for j in everything]
        assert len(ids) == len(set(ids)) == hs.http.get("/v1/jobs").json()["total"]
        assert ids.index(other.id) < ids.index(job.id)  # newest first
        assert all(j.status == "succeeded" for j in hs.jobs(status="succeeded", page_size=2))

        assert hs.cancel(other.id) is None  # finished: deleted
        with pytest.raises(NotFound) as gone:
            hs.get(other.id)
        assert gone.value.code == "job_not_found" and gone.value.status == 404


def test_client_raises_the_servers_code_for_refused_input(service, mocap_dir):
    with Client(service.url) as hs:
        with pytest.raises(InputRejected) as bad:
            hs.submit(mocap_dir / BODY, mocap_dir / HAND, options={"side": "middle"})
        assert bad.value.code == "options_invalid" and bad.value.part == "options" and bad.value.status == 422
        with pytest.raises(InputRejected) as bad:
            hs.submit(mocap_dir / BODY, ("hand.bvh", b"HIERARCHY\nROOT oops {\n"), options=OPTIONS)
        assert bad.value.code == "bvh_invalid" and "hand.bvh" in bad.value.message


def test_client_cancels_a_running_job_and_wait_times_out(service, mocap_dir):
    with Client(service.url) as hs:
        job = hs.submit(("long_body.bvh", long_body(mocap_dir)), mocap_dir / "hand_manipnet_cube_med2_rightHand.bvh",
                        options=OPTIONS)
        with pytest.raises(WaitTimeout) as late:
            hs.wait(job.id, timeout=0.3)
        assert late.value.job.id == job.id and late.value.job.status in ("queued", "running")
        canceled = hs.cancel(job.id)
        assert canceled is not None and canceled.status == "canceled"
        assert hs.wait(job.id, timeout=10).status == "canceled"


# ---------------------------------------------------------------- busy and newer services

class _Scripted(BaseHTTPRequestHandler):
    """Answers each request with the next scripted (status, headers, body); records what came."""

    script: list = []
    seen: list = []

    def _answer(self):
        length = int(self.headers.get("content-length") or 0)
        self.rfile.read(length)
        type(self).seen.append((self.command, self.path, dict(self.headers), time.monotonic()))
        status, headers, body = type(self).script.pop(0)
        data = json.dumps(body).encode()
        self.send_response(status)
        for k, v in {"Content-Type": "application/json", **headers}.items():
            self.send_header(k, v)
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    do_GET = do_POST = do_DELETE = _answer

    def log_message(self, *a):
        pass


@pytest.fixture()
def scripted():
    server = ThreadingHTTPServer(("127.0.0.1", 0), _Scripted)
    _Scripted.script, _Scripted.seen = [], []
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}", _Scripted
    server.shutdown()
    server.server_close()


def _job(status: str, **extra) -> dict:
    base = "/v1/jobs/abc"
    return {"id": "abc", "status": status, "created_at": "2026-01-01T00:00:00Z", "body": {"filename": "b.bvh", "size": 1},
            "hand": {"filename": "h.bvh", "size": 1}, "result_filename": "b_spliced.bvh", "tenant": "studio-a",
            "links": {"self": base, "result": f"{base}/result", "alignment": f"{base}/alignment",
                      "report": f"{base}/report"}, **extra}


def test_wait_honours_retry_after_and_busy_answers(scripted):
    url, server = scripted
    server.script = [(200, {"Retry-After": "1"}, _job("queued")),
                     (503, {"Retry-After": "1"}, {"code": "redis_unavailable", "message": "the job queue is unreachable"}),
                     (200, {}, _job("succeeded", progress=1.0))]
    with Client(url, api_key="k-123") as hs:
        job = hs.wait("abc", timeout=30, poll_s=0.01)
    assert job.status == "succeeded"
    times = [t for *_, t in server.seen]
    assert len(times) == 3 and times[1] - times[0] >= 0.95 and times[2] - times[1] >= 0.95
    assert all(h.get("Authorization") == "Bearer k-123" for _, _, h, _ in server.seen)


def test_problem_details_errors_carry_the_code(scripted):
    url, server = scripted
    problem = {"type": "https://handsplice.dev/errors/limit_exceeded", "title": "Limit exceeded", "status": 422,
               "detail": "body: 900000 frames, more than HANDSPLICE_MAX_FRAMES=500000", "code": "limit_exceeded",
               "part": "body"}
    server.script = [(422, {"Content-Type": "application/problem+json"}, problem),
                     (409, {"Content-Type": "application/problem+json"},
                      {"status": 409, "detail": "job abc has no result: it is running", "code": "job_not_succeeded"})]
    with Client(url) as hs:
        with pytest.raises(InputRejected) as e:
            hs.submit(("b.bvh", b"x"), ("h.bvh", b"y"), idempotency_key="k")  # 422 is final: no retry
        assert (e.value.code, e.value.part, e.value.message) == ("limit_exceeded", "body", problem["detail"])
        with pytest.raises(Conflict) as e:
            hs.alignment("abc")
        assert e.value.code == "job_not_succeeded" and "running" in e.value.message
    assert len(server.seen) == 2


def test_submit_with_an_idempotency_key_is_retried_when_busy(scripted, tmp_path):
    url, server = scripted
    server.script = [(503, {"Retry-After": "0"}, {"code": "redis_unavailable", "message": "busy"}),
                     (202, {}, _job("queued"))]
    (tmp_path / "b.bvh").write_bytes(b"body bytes")
    with Client(url) as hs:
        job = hs.submit(tmp_path / "b.bvh", ("h.bvh", b"hand bytes"), idempotency_key="take-1")
    assert job.id == "abc" and [s[0] for s in server.seen] == ["POST", "POST"]
    assert all(h["Idempotency-Key"] == "take-1" for _, _, h, _ in server.seen)


def test_cli_reads_the_key_from_the_environment_and_exits_1_on_service_errors(scripted, mocap_dir):
    url, server = scripted
    server.script = [(202, {}, _job("queued")), (401, {}, {"code": "unauthorized", "message": "wrong API key"})]
    r = handsplice("submit", str(mocap_dir / BODY), str(mocap_dir / HAND), "--url", url,
                   env={"HANDSPLICE_API_KEY": "from-env"})
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["id"] == "abc"
    assert server.seen[0][2]["Authorization"] == "Bearer from-env"
    r = handsplice("submit", str(mocap_dir / BODY), str(mocap_dir / HAND), "--url", url, "--api-key", "bad")
    assert r.returncode == 1 and r.stderr.strip().splitlines() == ["handsplice: unauthorized: wrong API key (HTTP 401)"]


# ---------------------------------------------------------------- handsplice submit

def test_submit_wait_writes_the_same_bytes_as_splice(service, mocap_dir, tmp_path):
    body, hand = str(mocap_dir / WAVE), str(mocap_dir / HAND)
    cons = tmp_path / "c.json"
    cons.write_text(json.dumps({"pairs": [{"body_frame": 100, "hand_frame": 150, "tolerance": 2}]}))
    r = handsplice("submit", body, hand, "--url", service.url, "--options", json.dumps(OPTIONS),
                   "--constraints", str(cons), "--metadata", '{"shot": "sh020"}', "--wait",
                   "-o", str(tmp_path / "remote.bvh"), "--alignment", str(tmp_path / "remote.json"))
    assert r.returncode == 0, r.stderr
    job = json.loads(r.stdout)
    assert job["status"] == "succeeded" and job["metadata"] == {"shot": "sh020"}
    local = handsplice("splice", body, hand, "-o", str(tmp_path / "local.bvh"), "--side", "right",
                       "--endpoints", "open", "--constraints", str(cons), "--alignment", str(tmp_path / "local.json"))
    assert local.returncode == 0, local.stderr
    assert "%|" not in local.stderr and "\r" not in local.stderr  # not a terminal: no progress bar
    assert (tmp_path / "remote.bvh").read_bytes() == (tmp_path / "local.bvh").read_bytes()
    remote_warp = json.loads((tmp_path / "remote.json").read_text())["hand_frame_for_body_frame"]
    assert remote_warp == json.loads((tmp_path / "local.json").read_text())["hand_frame_for_body_frame"]
    assert abs(remote_warp[100] - 150) <= 2


def test_submit_exit_codes(service, mocap_dir, tmp_path):
    body, hand = str(mocap_dir / BODY), str(mocap_dir / HAND)
    r = handsplice("submit", body, hand, "--url", service.url, "--options", '{"side": "middle"}')
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert r.stderr.startswith("handsplice: options_invalid: options")

    # Refused only by the worker (a motion row cut short): a failed job with an input code is 2 too.
    lines = (mocap_dir / BODY).read_bytes().split(b"\n")
    k = next(i for i, line in enumerate(lines) if line.startswith(b"Frame Time")) + 50
    lines[k] = b" ".join(lines[k].split()[:5])
    (tmp_path / "cut.bvh").write_bytes(b"\n".join(lines))
    r = handsplice("submit", str(tmp_path / "cut.bvh"), hand, "--url", service.url, "--options", json.dumps(OPTIONS),
                   "-o", str(tmp_path / "never.bvh"))
    assert r.returncode == 2, r.stderr
    assert "bvh_invalid" in r.stderr and "cut.bvh" in r.stderr and not (tmp_path / "never.bvh").exists()

    r = handsplice("submit", body, hand, "--url", service.url, "--options", "{not json")
    assert r.returncode == 2 and "--options" in r.stderr
    r = handsplice("submit", body, str(tmp_path / "missing.bvh"), "--url", service.url)
    assert r.returncode == 2 and "missing.bvh" in r.stderr

    from conftest import free_port

    r = handsplice("submit", body, hand, "--url", f"http://127.0.0.1:{free_port()}")
    assert r.returncode == 1 and "cannot reach the service" in r.stderr


# ---------------------------------------------------------------- handsplice batch

def _manifest(tmp_path: Path, mocap: Path, rows: list[dict]) -> Path:
    path = tmp_path / "takes" / "manifest.csv"
    path.parent.mkdir(exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["take", "body", "hand", "constraints", "options", "metadata"])
        w.writeheader()
        for row in rows:
            w.writerow(row)
    return path


def _summary(out: Path) -> dict[str, dict]:
    with open(out / "summary.csv", newline="") as f:
        return {row["take"]: row for row in csv.DictReader(f)}


def test_batch_downloads_summarises_and_reruns_without_new_jobs(service, mocap_dir, tmp_path):
    (tmp_path / "takes").mkdir()
    (tmp_path / "takes" / "pin.json").write_text(json.dumps({"pairs": [{"body_frame": 100, "hand_frame": 160}]}))
    manifest = _manifest(tmp_path, mocap_dir, [
        {"take": "sh010_1", "body": str(mocap_dir / WAVE), "hand": str(mocap_dir / HAND),
         "options": json.dumps({"side": "right"}), "metadata": json.dumps({"shot": "sh010", "take": 1})},
        {"take": "sh010_2", "body": str(mocap_dir / WAVE), "hand": str(mocap_dir / HAND), "constraints": "pin.json",
         "options": json.dumps({"side": "right"})},
        {"take": "sh020_1", "body": str(mocap_dir / BODY), "hand": str(mocap_dir / HAND),
         "options": json.dumps({"side": "middle"})},  # refused by the service: options_invalid
    ])
    out = tmp_path / "out"
    r = handsplice("batch", str(manifest), "--url", service.url, "-o", str(out), "--poll", "0.2")
    assert r.returncode == 1, r.stderr  # one take refused
    summary = _summary(out)
    assert list(summary) == ["sh010_1", "sh010_2", "sh020_1"]
    assert [summary[t]["status"] for t in summary] == ["succeeded", "succeeded", "rejected"]
    assert summary["sh020_1"]["error_code"] == "options_invalid" and not summary["sh020_1"]["job_id"]
    assert "\x1b" not in r.stderr and "|" not in r.stderr  # not a terminal: no bar, one line per take
    with Client(service.url) as hs:
        for take in ("sh010_1", "sh010_2"):
            row = summary[take]
            assert float(row["pass1_cost"]) >= 0 and float(row["pass2_cost"]) >= 0
            assert (out / row["result"]).read_bytes() == hs.http.get(f"/v1/jobs/{row['job_id']}/result").content
            alignment = json.loads((out / row["alignment"]).read_text())
            assert row["low_confidence"] == " ".join(f"{a}-{b}" for a, b in alignment.get("low_confidence") or [])
        assert hs.get(summary["sh010_1"]["job_id"]).metadata == {"shot": "sh010", "take": 1}
        pinned = json.loads((out / "sh010_2_alignment.json").read_text())["hand_frame_for_body_frame"][100]
        assert abs(pinned - 160) <= 0.5
        total = hs.http.get("/v1/jobs").json()["total"]

        before = {p.name: p.stat().st_mtime_ns for p in out.glob("*.bvh")}
        r = handsplice("batch", str(manifest), "--url", service.url, "-o", str(out), "--poll", "0.2")
        assert r.returncode == 1 and "2 take(s) already done" in r.stderr
        again = _summary(out)
        assert {t: (again[t]["status"], again[t]["job_id"]) for t in again} == \
            {t: (summary[t]["status"], summary[t]["job_id"]) for t in summary}
        assert {p.name: p.stat().st_mtime_ns for p in out.glob("*.bvh")} == before  # not downloaded again
        assert hs.http.get("/v1/jobs").json()["total"] == total  # no job made twice


def test_batch_killed_midway_resumes_with_the_same_jobs(service, mocap_dir, tmp_path):
    """SIGKILL the batch once its first job exists; the rerun finishes every take with the jobs the
    first run made (same idempotency keys), and the summary says so."""
    rows = [{"take": f"t{i}", "body": str(mocap_dir / WAVE), "hand": str(mocap_dir / HAND),
             "options": json.dumps({"side": "right"}), "metadata": json.dumps({"take": i})} for i in range(3)]
    rows[0] = {**rows[0], "body": "long.bvh", "options": json.dumps(OPTIONS)}
    manifest = _manifest(tmp_path, mocap_dir, rows)
    (manifest.parent / "long.bvh").write_bytes(long_body(mocap_dir, repeats=2))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "handsplice.cli", "batch", str(manifest), "--url", service.url,
                             "-o", str(out), "--poll", "0.2"], cwd=REPO, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    state = out / ".handsplice-batch.json"

    def first_job():
        try:
            takes = json.loads(state.read_text())["takes"]
        except (OSError, ValueError):
            return None
        return takes.get("t0", {}).get("job_id")

    first = wait_until(first_job, 120, "the batch to submit its first take", interval=0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    r = handsplice("batch", str(manifest), "--url", service.url, "-o", str(out), "--poll", "0.2")
    assert r.returncode == 0, r.stderr
    summary = _summary(out)
    assert summary["t0"]["job_id"] == first
    assert all(row["status"] == "succeeded" for row in summary.values()), summary
    assert len({row["job_id"] for row in summary.values()}) == 3
    assert all((out / f"{t}.bvh").is_file() for t in summary)


def test_batch_refuses_a_bad_manifest_before_sending_anything(service, mocap_dir, tmp_path):
    manifest = _manifest(tmp_path, mocap_dir, [
        {"body": str(mocap_dir / WAVE), "hand": str(mocap_dir / HAND)},
        {"body": str(mocap_dir / WAVE), "hand": str(mocap_dir / HAND), "options": "{side: right"}])
    r = handsplice("batch", str(manifest), "--url", service.url, "-o", str(tmp_path / "out"))
    assert r.returncode == 2 and "line 3" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out" / "summary.csv").exists()


def test_batch_shows_a_progress_bar_on_a_terminal(service, mocap_dir, tmp_path):
    manifest = _manifest(tmp_path, mocap_dir, [
        {"take": "a", "body": str(mocap_dir / WAVE), "hand": str(mocap_dir / HAND), "options": '{"side": "right"}'}])
    code, shown = on_a_terminal("batch", str(manifest), "--url", service.url, "-o", str(tmp_path / "out"),
                                "--poll", "0.2")
    assert code == 0, shown
    assert "batch: 1/1|" in shown and "a: succeeded" in shown


# ---------------------------------------------------------------- the splice progress bar

def test_splice_shows_stage_and_percent_on_a_terminal_only(mocap_dir, tmp_path):
    (tmp_path / "long.bvh").write_bytes(long_body(mocap_dir, repeats=2))
    args = ["splice", str(tmp_path / "long.bvh"), str(mocap_dir / "hand_manipnet_cube_med2_rightHand.bvh"),
            "-o", str(tmp_path / "out.bvh"), "--side", "right", "--endpoints", "open"]
    code, shown = on_a_terminal(*args)
    assert code == 0, shown
    assert "splice align:" in shown and "%|" in shown, shown
    piped = handsplice(*args)
    assert piped.returncode == 0 and piped.stdout == "" and piped.stderr == "", piped.stderr
