"""The container set-up refers only to things that exist: the commands the Dockerfile and
docker-compose.yml run, their health checks, and the files the image copies."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import tomllib

import pytest

from conftest import REPO

DOCKERFILE = (REPO / "Dockerfile").read_text()
COMPOSE = (REPO / "docker-compose.yml").read_text()


def exec_form(text: str, key: str) -> list[list[str]]:
    """Every `KEY [json array]` (Dockerfile) or `key: [json array]` (compose flow sequence)."""
    return [json.loads(m) for m in re.findall(rf"^\s*{key}:?\s+(\[.*\])\s*$", text, flags=re.M)]


def commands() -> list[list[str]]:
    found = exec_form(DOCKERFILE, "CMD") + exec_form(COMPOSE, "command") + exec_form(COMPOSE, "test")
    found += [json.loads(m) for m in re.findall(r"CMD (\[.*\])", DOCKERFILE.split("HEALTHCHECK", 1)[1])]
    assert len(found) >= 6
    return [c[1:] if c[0] == "CMD" else c for c in found]  # compose healthchecks: ["CMD", ...]


def run_help(cmd: list[str]) -> subprocess.CompletedProcess:
    """Run the command's entry point with --help, the way the image would find it."""
    if cmd[0] == "handsplice":
        target = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]["handsplice"]
        module, func = target.split(":")
        code = f"import sys; sys.argv = ['handsplice', *sys.argv[1:]]; from {module} import {func}; sys.exit({func}())"
        argv = [sys.executable, "-c", code, *[a for a in cmd[1:] if not a.startswith("--") and not a.isdigit()][:1]]
    elif cmd[:2] == ["python", "-m"]:
        argv = [sys.executable, "-m", cmd[2]]
    else:
        pytest.fail(f"unexpected command {cmd}")
    return subprocess.run(argv + ["--help"], cwd=REPO, capture_output=True, text=True, timeout=60)


def test_every_command_runs():
    for cmd in commands():
        if cmd[0] in ("redis-server", "redis-cli", "wget"):
            continue  # the official Redis and SeaweedFS images' own (tests/test_s3_store.py checks the latter)
        if cmd[:2] == ["python", "-c"]:
            paths = re.findall(r"http://127\.0\.0\.1:8000(/\w+)", cmd[2])
            from service.app import create_app

            routes = set(create_app().openapi()["paths"])
            assert paths and set(paths) <= routes, (cmd, paths)
            continue
        out = run_help(cmd)
        assert out.returncode == 0, (cmd, out.stdout, out.stderr)


def test_serve_and_worker_flags_match_the_cli():
    for cmd in commands():
        if cmd[:2] == ["handsplice", "serve"]:
            out = run_help(cmd).stdout
            for flag in (a for a in cmd[2:] if a.startswith("--")):
                assert flag in out, (flag, out)


def test_image_build_steps_refer_to_existing_code():
    for src in re.findall(r"^COPY (?!--from)(.+) \S+$", DOCKERFILE, flags=re.M):
        for path in src.split():
            assert (REPO / path).exists(), f"Dockerfile copies {path}, which is not in the repo"
    from worker.main import warm_up  # the RUN step that warms the numba cache

    assert "from worker.main import warm_up" in DOCKERFILE and callable(warm_up)
    assert re.search(r"^USER (?!root)\w+", DOCKERFILE, flags=re.M), "the image must not run as root"


def test_compose_scales_workers_and_shares_storage():
    worker = COMPOSE.split("\n  worker:\n", 1)[1].split("\nvolumes:", 1)[0]
    assert "container_name" not in worker and "ports:" not in worker  # --scale worker=N must work
    assert "jobs-data:/data" in worker and "jobs-data:/data" in COMPOSE.split("\n  api:\n", 1)[1]
    assert "--appendonly" in COMPOSE and "redis-data:/data" in COMPOSE


@pytest.mark.skipif(shutil.which("docker-compose") is None,
                    reason="docker-compose not installed (Debian: apt-get install docker-compose)")
def test_docker_compose_accepts_the_file():
    import os

    def config(**env):
        clean = {k: v for k, v in os.environ.items() if k != "REDIS_PASSWORD"}
        return subprocess.run(["docker-compose", "-f", str(REPO / "docker-compose.yml"), "config"],
                              capture_output=True, text=True, timeout=60, env={**clean, **env}, cwd="/")

    out = config(REDIS_PASSWORD="s3cret-for-the-test")
    assert out.returncode == 0, out.stderr
    assert "redis://:s3cret-for-the-test@redis:6379/0" in out.stdout and "--requirepass" in out.stdout
    refused = config()  # no password: compose refuses rather than start an open Redis
    assert refused.returncode != 0 and "REDIS_PASSWORD" in refused.stderr
