"""The QC page (/ui/): static HTML and ES modules, three.js vendored beside them (no CDN, works
offline). The page holds no data of its own: it calls /v1 like any client, with the API key the
person types in (so the page itself needs no auth)."""

from __future__ import annotations

import base64
import hashlib
import re
from pathlib import Path

from fastapi import APIRouter, FastAPI
from fastapi.responses import FileResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles

STATIC = Path(__file__).parent / "static"
router = APIRouter(include_in_schema=False)


def _inline_script_hashes(*pages: str) -> str:
    """CSP sources for the pages' inline scripts (the import map), so no other inline script runs."""
    found = set()
    for page in pages:
        for script in re.findall(r"<script[^>]*>(.*?)</script>", (STATIC / page).read_text(), re.S):
            if script.strip():
                found.add(base64.b64encode(hashlib.sha256(script.encode()).digest()).decode())
    return " ".join(f"'sha256-{h}'" for h in sorted(found))


CSP = ("default-src 'self'; script-src 'self' " + _inline_script_hashes("index.html", "job.html")
       + "; style-src 'self'; img-src 'self' data: blob:; connect-src 'self'; object-src 'none'; base-uri 'none'; "
       "frame-ancestors 'none'")
HEADERS = {"Content-Security-Policy": CSP, "X-Content-Type-Options": "nosniff", "Cache-Control": "no-cache"}


@router.get("/ui")
def ui_root():
    return RedirectResponse("/ui/")


@router.get("/ui/")
def job_list():
    return FileResponse(STATIC / "index.html", headers=HEADERS)


@router.get("/ui/jobs/{job_id}")
def job_page(job_id: str):
    return FileResponse(STATIC / "job.html", headers=HEADERS)


def mount(app: FastAPI) -> None:
    app.include_router(router)
    app.mount("/ui/static", StaticFiles(directory=STATIC), name="ui-static")
