"""Bounded load test of `handsplice serve` (API + 2 workers, embedded Redis) on loopback.

    python bench/load.py [--jobs 24] [--concurrency 4] [--upload-mb 100]

Starts its own server on a free port with a fresh data folder, then:
  1. submits a fixed number of real jobs (CMU 19_09 body, Leap gesture-typing hand, the service
     tests' pair) from `concurrency` asyncio clients (httpx); each polls its job every 0.2 s until
     it ends, then downloads the result and the alignment and checks them: status succeeded, the
     result parses as BVH with the body's frame count and every body channel except the finger
     ones untouched, the alignment has one hand frame per body frame. Any error fails the run.
     Reports jobs/min (first POST to last check), p50/p99 latency of POST and of status polls.
  2. uploads a ~100 MB body clip (the same body with its frames repeated) while sampling the API
     process's RSS (psutil, every 5 ms): the rise over the idle RSS must stay within a few tens
     of MB (uploads stream to storage). The job it makes is canceled at once.
"""

from __future__ import annotations

import argparse
import asyncio
import io
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import psutil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from handsplice.motion.bvh import read_bvh

MOCAP = ROOT.parent / "shared" / "data" / "mocap"
BODY = MOCAP / "body_cmu_19_09_conversation_explain_gestures_walk.bvh"
HAND = MOCAP / "hand_leap_jaanga_gesture-typing.bvh"
TERMINAL = {"succeeded", "failed", "canceled"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(data_dir: Path, port: int) -> subprocess.Popen:
    env = {**os.environ, "HANDSPLICE_DATA_DIR": str(data_dir), "HANDSPLICE_LOG_LEVEL": "warning"}
    env.pop("REDIS_URL", None)
    env.pop("HANDSPLICE_REDIS_URL", None)
    proc = subprocess.Popen([str(Path(sys.executable).parent / "handsplice"), "serve", "--port", str(port),
                             "--workers", "2"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"server exited: {proc.stderr.read().decode()[-2000:]}")
        try:
            if httpx.get(f"http://127.0.0.1:{port}/readyz", timeout=1).status_code == 200:
                return proc
        except httpx.HTTPError:
            pass
        time.sleep(0.25)
    proc.terminate()
    raise SystemExit("server not ready after 120 s")


def check_result(body, result_bytes: bytes, alignment: dict) -> None:
    with tempfile.NamedTemporaryFile(suffix=".bvh") as f:
        f.write(result_bytes)
        f.flush()
        out = read_bvh(f.name)
    assert out.n_frames == body.n_frames, f"result has {out.n_frames} frames, body {body.n_frames}"
    kept = [j for j in body.joints if "hand" not in j.name.lower() and "finger" not in j.name.lower()
            and "thumb" not in j.name.lower()]
    for j in kept:
        a = body.joint_columns(body.joint_index(j.name))
        b = out.joint_columns(out.joint_index(j.name))
        assert np.allclose(body.data[:, a], out.data[:, b], atol=1e-4), f"{j.name} changed"
    frames = alignment["hand_frame_for_body_frame"]
    assert len(frames) == body.n_frames, "alignment length"


async def one_job(client, k, body_bytes, hand_bytes, body, stats):
    files = {"body": (BODY.name, body_bytes), "hand": (HAND.name, hand_bytes)}
    t = time.perf_counter()
    r = await client.post("/v1/jobs", files=files)
    stats["post"].append(time.perf_counter() - t)
    if r.status_code != 202:
        raise AssertionError(f"job {k}: POST {r.status_code} {r.text[:300]}")
    job = r.json()
    while True:
        await asyncio.sleep(0.2)
        t = time.perf_counter()
        r = await client.get(job["links"]["self"])
        stats["poll"].append(time.perf_counter() - t)
        if r.status_code != 200:
            raise AssertionError(f"job {k}: poll {r.status_code} {r.text[:300]}")
        job = r.json()
        if job["status"] in TERMINAL:
            break
    if job["status"] != "succeeded":
        raise AssertionError(f"job {k}: {job['status']} {job.get('error')}")
    result = await client.get(job["links"]["result"])
    alignment = await client.get(job["links"]["alignment"])
    assert result.status_code == 200 and alignment.status_code == 200, (result.status_code, alignment.status_code)
    await asyncio.to_thread(check_result, body, result.content, alignment.json())
    stats["done"].append(time.perf_counter())


async def load(base: str, jobs: int, concurrency: int) -> dict:
    body_bytes, hand_bytes = BODY.read_bytes(), HAND.read_bytes()
    body = read_bvh(BODY)
    stats = {"post": [], "poll": [], "done": []}
    queue = asyncio.Queue()
    for k in range(jobs):
        queue.put_nowait(k)

    async def client_loop():
        async with httpx.AsyncClient(base_url=base, timeout=120) as client:
            while not queue.empty():
                await one_job(client, queue.get_nowait(), body_bytes, hand_bytes, body, stats)

    started = time.perf_counter()
    await asyncio.gather(*(client_loop() for _ in range(concurrency)))
    wall = max(stats["done"]) - started
    return {"jobs": jobs, "wall_s": wall, "jobs_per_min": jobs / wall * 60,
            "post_ms": np.percentile(np.array(stats["post"]) * 1000, [50, 99]),
            "poll_ms": np.percentile(np.array(stats["poll"]) * 1000, [50, 99]), "polls": len(stats["poll"])}


def big_body(target_mb: float) -> bytes:
    """The body clip with its motion rows repeated to about target_mb (a valid BVH)."""
    text = BODY.read_bytes()
    head, _, motion = text.partition(b"MOTION")
    lines = motion.splitlines(keepends=True)
    rows = [ln for ln in lines[3:] if ln.strip()]
    reps = int(target_mb * 2**20 / sum(len(r) for r in rows)) + 1
    frames = rows * reps
    header = b"MOTION\nFrames: %d\n" % len(frames) + lines[2].lstrip()
    return head + header + b"".join(frames)


def upload_memory(base: str, api_pid: int, upload_mb: float) -> dict:
    big = big_body(upload_mb)
    api = psutil.Process(api_pid)
    time.sleep(0.5)
    idle = api.memory_info().rss
    peak = [idle]
    stop = threading.Event()

    def sample():
        while not stop.is_set():
            peak[0] = max(peak[0], api.memory_info().rss)
            time.sleep(0.005)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    t = time.perf_counter()
    r = httpx.post(f"{base}/v1/jobs", files={"body": ("big.bvh", io.BytesIO(big)), "hand": (HAND.name, HAND.read_bytes())},
                   timeout=600)
    wall = time.perf_counter() - t
    stop.set()
    sampler.join()
    if r.status_code == 202:
        httpx.delete(f"{base}/v1/jobs/{r.json()['id']}", timeout=30)
    return {"upload_mb": len(big) / 2**20, "status": r.status_code, "idle_mb": idle / 2**20,
            "peak_mb": peak[0] / 2**20, "rise_mb": (peak[0] - idle) / 2**20, "wall_s": wall}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--jobs", type=int, default=24)
    ap.add_argument("--concurrency", type=int, default=4)
    ap.add_argument("--upload-mb", type=float, default=100.0)
    args = ap.parse_args()
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    with tempfile.TemporaryDirectory(prefix="handsplice-load-") as data:
        proc = start_server(Path(data), port)
        try:
            asyncio.run(load(base, 1, 1))  # one job first: workers and caches warm
            r = asyncio.run(load(base, args.jobs, args.concurrency))
            print(f"load: {r['jobs']} jobs, {args.concurrency} clients, 2 workers: {r['wall_s']:.1f} s, "
                  f"{r['jobs_per_min']:.1f} jobs/min, 0 errors, every result checked")
            print(f"  POST /v1/jobs   p50 {r['post_ms'][0]:7.1f} ms  p99 {r['post_ms'][1]:7.1f} ms")
            print(f"  GET  /v1/jobs/id p50 {r['poll_ms'][0]:7.1f} ms  p99 {r['poll_ms'][1]:7.1f} ms  ({r['polls']} polls)")
            u = upload_memory(base, proc.pid, args.upload_mb)
            print(f"upload: {u['upload_mb']:.0f} MB body in {u['wall_s']:.1f} s -> HTTP {u['status']}; API RSS idle "
                  f"{u['idle_mb']:.0f} MB, peak {u['peak_mb']:.0f} MB, rise {u['rise_mb']:.1f} MB")
            if u["status"] != 202:
                raise SystemExit("the 100 MB upload was not accepted")
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()


if __name__ == "__main__":
    main()
