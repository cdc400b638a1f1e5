"""`handsplice serve` with no REDIS_URL: embedded Redis, API and workers start, serve a job,
clean up on the retention schedule, and all stop on SIGTERM or Ctrl-C (SIGINT) leaving no process."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time

import httpx
import psutil

from conftest import REPO, free_port, service_env, wait_until


def start(tmp_path, workers: int = 1, **extra):
    """`serve` with its output (API, workers, Redis) going to a file: a pipe nobody reads fills up
    and blocks every process that logs, which is a test artefact, not the product."""
    env = {k: v for k, v in service_env("", tmp_path / "data", "handsplice", **extra).items() if k != "REDIS_URL"}
    port = free_port()
    log = tmp_path / "serve.log"
    proc = subprocess.Popen([sys.executable, "-m", "service", "--port", str(port), "--workers", str(workers)],
                            env=env, cwd=REPO, stdout=open(log, "wb"), stderr=subprocess.STDOUT)
    proc.log = log
    deadline = time.monotonic() + 90
    while "stop with Ctrl-C" not in (banner := log.read_text(errors="replace")):
        assert proc.poll() is None, banner
        assert time.monotonic() < deadline, f"no banner in 90 s:\n{banner}"
        time.sleep(0.2)
    assert f"listening on http://127.0.0.1:{port}" in banner
    redis_pid = int(re.search(r"redis-server pid (\d+)", banner).group(1))
    return proc, f"http://127.0.0.1:{port}", redis_pid


def family(proc, redis_pid) -> list[psutil.Process]:
    return [psutil.Process(proc.pid), *psutil.Process(proc.pid).children(recursive=True), psutil.Process(redis_pid)]


def assert_all_gone(procs, proc, timeout=40):
    proc.wait(timeout)
    assert proc.returncode == 0, proc.log.read_text(errors="replace")[-3000:]
    _, alive = psutil.wait_procs(procs, timeout=5)
    assert not alive, f"left running: {[(p.pid, p.cmdline()) for p in alive]}"


def test_embedded_serves_a_job_cleans_up_and_stops_on_sigterm(tmp_path, mocap_dir):
    proc, url, redis_pid = start(tmp_path, retention_s=2, cleanup_interval_s=0.5)
    try:
        wait_until(lambda: httpx.get(f"{url}/readyz").status_code == 200, 90, "readyz")
        procs = family(proc, redis_pid)
        assert len(procs) >= 4  # serve, worker, its scheduler, redis-server
        body, hand = "body_bandai_dataset-2_wave-right-hand_normal_001.bvh", "hand_leap_jaanga_gesture-typing.bvh"
        r = httpx.post(f"{url}/v1/jobs", files={"body": (body, (mocap_dir / body).read_bytes()),
                                                "hand": (hand, (mocap_dir / hand).read_bytes()),
                                                "options": (None, '{"side": "right"}')})
        assert r.status_code == 202, r.text
        job = url + r.json()["links"]["self"]
        wait_until(lambda: httpx.get(job).json()["status"] == "succeeded", 120, "the job")
        # Retention 2 s, cleanup every 0.5 s: the API's own loop deletes it.
        wait_until(lambda: httpx.get(job).status_code == 404, 15, "retention cleanup")
        assert not (tmp_path / "data" / "blobs" / r.json()["id"]).exists()
    finally:
        proc.send_signal(signal.SIGTERM)
    assert_all_gone(procs, proc)
    assert (tmp_path / "data" / "redis" / "handsplice.rdb").exists()  # Redis persisted on the way out


def test_ctrl_c_stops_everything_even_mid_job(tmp_path, mocap_dir):
    from test_service_e2e import long_body

    proc, url, redis_pid = start(tmp_path, shutdown_grace_s=1)
    try:
        wait_until(lambda: httpx.get(f"{url}/readyz").status_code == 200, 90, "readyz")
        procs = family(proc, redis_pid)
        hand = "hand_manipnet_cube_med2_rightHand.bvh"
        r = httpx.post(f"{url}/v1/jobs", files={"body": ("long.bvh", long_body(mocap_dir, repeats=8)),
                                                "hand": (hand, (mocap_dir / hand).read_bytes()),
                                                "options": (None, '{"side": "right", "endpoints": "open"}')},
                       timeout=60)
        job = url + r.json()["links"]["self"]
        wait_until(lambda: httpx.get(job).json()["status"] == "running", 60, "the job to start", 0.05)
        procs = family(proc, redis_pid)  # now with the work horse
    finally:
        proc.send_signal(signal.SIGINT)
    assert_all_gone(procs, proc)


def worker_processes(proc) -> tuple[psutil.Process | None, list[psutil.Process]]:
    """serve's splice-worker parent (`-m worker -n N`) and the workers it forked (living ones)."""
    def living(ps):
        out = []
        for p in ps:
            try:
                if p.status() != psutil.STATUS_ZOMBIE:
                    out.append((p, p.cmdline()))
            except psutil.Error:  # gone, or a zombie, between listing and asking
                pass
        return out

    parent = next((p for p, cmd in living(psutil.Process(proc.pid).children()) if "worker" in cmd and "-n" in cmd), None)
    try:
        return parent, [c for c, _ in living(parent.children())] if parent else []
    except psutil.Error:
        return None, []


def test_a_worker_that_dies_is_started_again(tmp_path, mocap_dir):
    """SIGKILL one of `serve -n 2`'s workers, then the worker parent itself: each time the service
    is back to two workers (none of the dead parent's left over) and still splices."""
    from test_service_e2e import OPTIONS, submit, wait_done

    proc, url, redis_pid = start(tmp_path, workers=2)
    try:
        wait_until(lambda: httpx.get(f"{url}/readyz").status_code == 200, 90, "readyz")
        parent, kids = worker_processes(proc)
        assert parent is not None and len(kids) == 2
        kids[0].kill()
        def respawned():
            now = [k.pid for k in worker_processes(proc)[1]]
            return len(now) == 2 and kids[0].pid not in now

        wait_until(respawned, 30, "a new worker beside the survivor")
        assert parent.is_running() and kids[1].is_running()

        parent.kill()
        def replaced():
            new_parent, new_kids = worker_processes(proc)
            return new_parent is not None and new_parent.pid != parent.pid and len(new_kids) == 2

        wait_until(replaced, 120, "a new worker parent with two workers")
        psutil.wait_procs([kids[1]], timeout=30)  # the dead parent's worker stops (warm) on its own
        assert not kids[1].is_running()
        with httpx.Client(base_url=url, timeout=60) as c:
            job, _ = wait_done(c, submit(c, mocap_dir, options=OPTIONS))
            assert job["status"] == "succeeded", job
        procs = family(proc, redis_pid)
    finally:
        proc.send_signal(signal.SIGTERM)
    assert_all_gone(procs, proc)


def test_embedded_redis_is_append_only_and_survives_a_kill(tmp_path):
    """A job answered 202 is in the append-only file: killing the embedded Redis (no shutdown,
    no snapshot) loses nothing older than a second."""
    import os

    from service.runner import EmbeddedRedis

    dbfile = tmp_path / "redis" / "handsplice.rdb"
    first = EmbeddedRedis(dbfile)
    try:
        conf = first.client.config_get("append*")
        assert conf["appendonly"] == "yes" and conf["appendfsync"] == "everysec"
        first.client.set("handsplice:job:x", "queued")
        time.sleep(1.5)  # appendfsync everysec
        os.kill(first.pid, signal.SIGKILL)
    finally:
        first.stop()
    second = EmbeddedRedis(dbfile)
    try:
        assert second.client.get("handsplice:job:x") == b"queued"
    finally:
        second.stop()
