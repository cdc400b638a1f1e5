"""The QC page (/ui/) in a real browser: Debian's Chromium driven by Playwright, against the real
API and a real worker process. Every page must load with no console error and with no request
leaving 127.0.0.1 (three.js is served by the service itself)."""

from __future__ import annotations

import io
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np
import pytest

from conftest import free_port, stop, wait_until
from test_service_e2e import HAND, submit, wait_done

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--use-gl=swiftshader", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]
WAVE = "body_bandai_dataset-2_wave-right-hand_normal_001.bvh"  # 187 frames at 30 fps
OPTIONS = {"side": "right"}
SCREENSHOT = os.environ.get("HANDSPLICE_UI_SCREENSHOT")  # set to write the README's picture


@pytest.fixture(scope="session")
def chromium() -> Path:
    """Debian's chromium; installed here when missing and we are root (Playwright's own browser
    download is not used: it needs the internet)."""
    if not CHROMIUM.exists():
        if os.geteuid() != 0 or not shutil.which("apt-get"):
            pytest.skip(f"{CHROMIUM} is missing and installing it needs root and apt-get (apt-get install -y chromium)")
        install = ["apt-get", "install", "-y", "--no-install-recommends", "chromium"]
        if subprocess.run(install, capture_output=True, timeout=900).returncode != 0:
            subprocess.run(["apt-get", "update"], capture_output=True, timeout=600)
            subprocess.run(install, capture_output=True, timeout=900)
        if not CHROMIUM.exists():
            pytest.skip(f"could not install chromium with {' '.join(install)}")
    return CHROMIUM


@pytest.fixture(scope="session")
def browser(chromium):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(chromium), args=CHROMIUM_ARGS)
        yield b
        b.close()


class Watched:
    """A page whose console errors, uncaught exceptions and non-local requests are recorded
    (and non-local requests refused, so the page must work offline)."""

    def __init__(self, browser, allowed_console: str | None = None):
        self.context = browser.new_context(viewport={"width": 1280, "height": 1100})
        self.page = self.context.new_page()
        self.errors: list[str] = []
        self.outside: list[str] = []
        self.requests: list[str] = []
        allowed = re.compile(allowed_console) if allowed_console else None

        def console(msg):
            if msg.type == "error" and not (allowed and allowed.search(msg.text)):
                self.errors.append(f"console: {msg.text}")

        def route(r):
            self.requests.append(r.request.url)
            host = urlsplit(r.request.url).hostname
            if r.request.url.startswith("data:") or host == "127.0.0.1":
                r.continue_()
            else:
                self.outside.append(r.request.url)
                r.abort()

        self.page.on("console", console)
        self.page.on("pageerror", lambda e: self.errors.append(f"page error: {e}"))
        self.page.route("**/*", route)

    def check(self):
        assert not self.errors, self.errors
        assert not self.outside, f"requests left 127.0.0.1: {self.outside}"

    def close(self):
        self.context.close()


@pytest.fixture
def watched(browser):
    pages = []

    def make(**kw) -> Watched:
        pages.append(Watched(browser, **kw))
        return pages[-1]

    yield make
    for w in pages:
        w.close()


@pytest.fixture(scope="module")
def wave_job(service, mocap_dir) -> dict:
    with service.client() as c:
        job, _ = wait_done(c, submit(c, mocap_dir, body=WAVE, options=OPTIONS, metadata={"shot": "sq010", "take": 3}))
    assert job["status"] == "succeeded", job
    return job


def pixels(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)


def drawn_pixels(img: np.ndarray) -> int:
    """Pixels that differ from the view's background (its most common colour)."""
    flat = img.reshape(-1, 3)
    colors, counts = np.unique(flat, axis=0, return_counts=True)
    background = colors[counts.argmax()]
    return int((np.abs(flat - background).sum(axis=1) > 30).sum())


def open_job(w: Watched, service, job_id: str):
    w.page.goto(f"{service.url}/ui/jobs/{job_id}")
    w.page.wait_for_function("() => window.handspliceViewer && window.handspliceViewer.ready === true", timeout=60_000)
    return w.page


def set_frame(page, n: int):
    page.evaluate("n => window.handspliceViewer.setFrame(n)", n)
    page.evaluate("() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")


def test_job_list_newest_first_filtered_by_status(service, mocap_dir, wave_job, watched):
    raw = (mocap_dir / WAVE).read_bytes().split(b"\n")
    k = next(i for i, line in enumerate(raw) if line.startswith(b"Frame Time")) + 20
    raw[k] = b" ".join(raw[k].split()[:4])  # a motion row cut short: the worker finds it
    with service.client() as c:
        failed, _ = wait_done(c, submit(c, mocap_dir, body="broken_take.bvh", body_bytes=b"\n".join(raw), options=OPTIONS))
    assert failed["status"] == "failed"

    w = watched()
    page = w.page
    page.goto(f"{service.url}/ui/")
    page.wait_for_selector(f'tr[data-id="{failed["id"]}"]')
    ids = page.eval_on_selector_all("#jobs tbody tr", "rows => rows.map(r => r.dataset.id)")
    assert ids.index(failed["id"]) < ids.index(wave_job["id"]), "newest first"
    row = page.locator(f'tr[data-id="{wave_job["id"]}"]')
    text = row.inner_text()
    assert WAVE in text and HAND in text and "shot=sq010" in text and "take=3" in text and "succeeded" in text
    assert "ago" in text
    bad = page.locator(f'tr[data-id="{failed["id"]}"]').inner_text()
    assert "bvh_invalid" in bad and "broken_take.bvh" in bad

    page.select_option("select[name=status]", "failed")
    page.wait_for_function(f'() => !document.querySelector(\'tr[data-id="{wave_job["id"]}"]\')')
    statuses = page.eval_on_selector_all("#jobs tbody tr", "rows => rows.map(r => r.dataset.status)")
    assert statuses and set(statuses) == {"failed"}
    assert "status=failed" in page.url
    page.click(f'tr[data-id="{failed["id"]}"] a')
    page.wait_for_url(f"**/ui/jobs/{failed['id']}")
    page.wait_for_selector("#error:not([hidden])")
    assert "bvh_invalid" in page.inner_text("#error")
    w.check()


def test_job_page_draws_both_clips_and_follows_the_frame(service, wave_job, watched):
    w = watched()
    page = open_job(w, service, wave_job["id"])
    v = "window.handspliceViewer"
    assert page.evaluate(f"{v}.frame") == 0 and page.evaluate(f"{v}.frames") == 187

    before = {view: pixels(page.locator(f"#{view}").screenshot()) for view in ("body-view", "hand-view")}
    for view, img in before.items():
        assert drawn_pixels(img) > 500, f"{view} looks blank"
    assert drawn_pixels(pixels(page.locator("#warp").screenshot())) > 2000, "warp curve not drawn"

    set_frame(page, 120)
    assert page.evaluate(f"{v}.frame") == 120
    with service.client() as c:
        alignment = c.get(wave_job["links"]["alignment"]).json()
    assert abs(page.evaluate(f"{v}.handFrame") - alignment["hand_frame_for_body_frame"][120]) < 1e-6
    after = {view: pixels(page.locator(f"#{view}").screenshot()) for view in before}
    for view in before:
        changed = (np.abs(after[view] - before[view]).sum(axis=2) > 30).sum()
        assert changed > 100, f"{view} did not change with the frame ({changed} pixels)"

    page.click("#step-forward")
    assert page.evaluate(f"{v}.frame") == 121
    page.press("body", "ArrowLeft")
    assert page.evaluate(f"{v}.frame") == 120
    page.fill("#timeline", "40")  # the scrubbable timeline
    page.dispatch_event("#timeline", "input")
    assert page.evaluate(f"{v}.frame") == 40

    page.click("#play")
    wait_until(lambda: page.evaluate(f"{v}.frame") > 45, 10, "playback to advance")
    page.click("#play")
    stopped = page.evaluate(f"{v}.frame")
    page.wait_for_timeout(300)
    assert page.evaluate(f"{v}.frame") == stopped, "pause did not stop playback"

    # A click in the plot picks a body frame and the hand frame that should match it. (The plot's
    # margins are warp.js's M: left 56, right 12, top 12, bottom 48; the band is its first 12 px.)
    box = page.locator("#warp").bounding_box()
    page.mouse.click(box["x"] + 56 + (box["width"] - 68) / 2, box["y"] + 12 + (box["height"] - 60) / 2)
    assert abs(page.evaluate(f"{v}.frame") - 93) <= 1
    assert abs(page.evaluate(f"{v}.handFrame") - 158.5) <= 1
    assert not page.is_checked("#follow")

    # A click on the confidence band under the plot jumps there, following the warp again.
    page.mouse.click(box["x"] + 56 + (box["width"] - 68) / 4, box["y"] + box["height"] - 48 + 9)
    assert abs(page.evaluate(f"{v}.frame") - 46) <= 1 and page.is_checked("#follow")
    assert page.evaluate(f"{v}.handFrame") == alignment["hand_frame_for_body_frame"][page.evaluate(f"{v}.frame")]

    # A region from two corners on the warp, shown in the list, removable.
    page.check("#follow")
    set_frame(page, 20)
    page.click("#region-start")
    set_frame(page, 60)
    page.click("#region-end")
    page.click("#add-region")
    [region] = page.evaluate(f"{v}.regions")
    assert region["body"] == [20, 60] and region["added"]
    assert region["hand"] == [round(alignment["hand_frame_for_body_frame"][20]), round(alignment["hand_frame_for_body_frame"][60])]
    assert "region (new)" in page.inner_text("#constraints")
    page.click("#constraints button.remove")
    assert page.evaluate(f"{v}.regions") == []

    zoomed_before = pixels(page.locator("#body-view").screenshot())
    page.click("#view-hand")
    zoomed = pixels(page.locator("#body-view").screenshot())
    assert (np.abs(zoomed - zoomed_before).sum(axis=2) > 30).sum() > 1000, "zoom on the hand changed nothing"
    w.check()


def test_fbx_hand_with_a_warp_per_hand_plays_and_draws_both_curves(service, mocap_dir, watched):
    """An FBX hand clip (both hands, one warp each): the viewer plays the worker's BVH copy of it,
    and the plot draws each hand's warp in its own colour."""
    pytest.importorskip("bpy", reason="FBX needs the fbx extra (Blender as a module)")
    options = {"side": "both", "per_side_warp": True, "endpoints": "open", "hand_take": "Idle"}
    with service.client() as c:
        job, _ = wait_done(c, submit(c, mocap_dir, body=WAVE, hand="body_quaternius_animated_human_2017.fbx",
                                     options=options), timeout=300)
        assert job["status"] == "succeeded", job
        preview = c.get(f"/v1/jobs/{job['id']}/preview/hand")
        alignment = c.get(job["links"]["alignment"]).json()
    assert preview.status_code == 200 and preview.text.startswith("HIERARCHY")
    assert sorted(alignment["warps"]) == ["left", "right"]
    w = watched()
    page = open_job(w, service, job["id"])
    assert drawn_pixels(pixels(page.locator("#hand-view").screenshot())) > 500, "FBX hand clip not drawn"
    plot = pixels(page.locator("#warp").screenshot())
    for name, rgb in (("first hand", (0x7f, 0xd1, 0xff)), ("second hand", (0x9d, 0xff, 0x8a))):
        near = (np.abs(plot - np.array(rgb)).sum(axis=2) < 40).sum()
        assert near > 200, f"the {name}'s warp curve is not drawn ({near} pixels of its colour)"
    w.check()


def test_pin_and_resubmit_makes_a_linked_job_that_honours_it(service, mocap_dir, wave_job, watched):
    with service.client() as c:
        free = c.get(wave_job["links"]["alignment"]).json()["hand_frame_for_body_frame"][100]
    target = int(round(free)) + 25  # somewhere the aligner would not go by itself
    w = watched()
    page = open_job(w, service, wave_job["id"])
    v = "window.handspliceViewer"
    set_frame(page, 100)
    for _ in range(3):  # step the hand clip by hand, then type the rest
        page.click("#hand-forward")
    assert page.evaluate(f"{v}.handFrame") == round(free) + 3
    page.fill("#hand-frame", str(target))
    page.press("#hand-frame", "Enter")
    assert page.evaluate(f"{v}.handFrame") == target
    assert page.input_value("#pin-form input[name=body]") == "100"
    assert page.input_value("#pin-form input[name=hand]") == str(target)
    page.click("#add-pin")
    assert page.evaluate(f"{v}.pins") == [{"body_frame": 100, "hand_frame": target, "tolerance": 0, "added": True}]
    if SCREENSHOT:
        page.screenshot(path=SCREENSHOT, full_page=True)

    page.click("#resubmit")
    page.wait_for_url(re.compile(r"/ui/jobs/(?!%s)[0-9a-f]{32}$" % wave_job["id"]), timeout=20_000)
    new_id = page.url.rsplit("/", 1)[1]
    page.wait_for_function(f"() => {v}.ready === true", timeout=120_000)
    assert page.evaluate(f"{v}.pins") == [{"body_frame": 100, "hand_frame": target, "tolerance": 0, "added": False}]
    assert "resubmitted from" in page.inner_text("#summary")
    w.check()

    with service.client() as c:
        job = c.get(f"/v1/jobs/{new_id}").json()
        assert job["status"] == "succeeded" and job["parent_job"] == wave_job["id"]
        assert job["options"] == wave_job["options"] and job["metadata"] == wave_job["metadata"]
        assert job["body"] == wave_job["body"] and job["hand"] == wave_job["hand"]
        pinned = c.get(job["links"]["alignment"]).json()["hand_frame_for_body_frame"][100]
        assert abs(pinned - target) <= 0.5, (free, target, pinned)
        for part, name in (("body", WAVE), ("hand", HAND)):
            assert c.get(f"/v1/jobs/{new_id}/inputs/{part}").content == (mocap_dir / name).read_bytes()


def test_unknown_job_shows_code_and_message(service, watched):
    w = watched(allowed_console=r"status of 404")
    w.page.goto(f"{service.url}/ui/jobs/{'0' * 32}")
    w.page.wait_for_selector("#error:not([hidden])")
    text = w.page.inner_text("#error")
    assert text.startswith("job_not_found") and "0" * 32 in text and "Traceback" not in text
    w.check()


@pytest.fixture(scope="module")
def locked_service(service):
    """A second API on the same queue and store, requiring an API token."""
    env = {**service.env, "HANDSPLICE_API_TOKEN": "s3cret-token"}
    port = free_port()
    api = subprocess.Popen([sys.executable, "-m", "uvicorn", "service.app:create_app", "--factory",
                            "--host", "127.0.0.1", "--port", str(port)], env=env, cwd=Path(__file__).parents[1],
                           stdout=open(service.logs / "locked-api.log", "wb"), stderr=subprocess.STDOUT)
    import httpx

    def up():
        try:
            return httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=2).status_code == 200
        except httpx.HTTPError:
            return False

    try:
        wait_until(up, 60, "the locked API to start")
        yield f"http://127.0.0.1:{port}"
    finally:
        stop(api)


def test_page_asks_for_the_api_key_and_keeps_it_for_the_session(locked_service, wave_job, watched):
    w = watched(allowed_console=r"status of 401")
    page = w.page
    page.goto(f"{locked_service}/ui/")
    page.wait_for_selector("#key-dialog[open]")
    assert "needs an API key" in page.inner_text("#key-dialog")
    page.fill("#key-dialog input", "wrong")
    page.click("#key-dialog button[value=ok]")
    page.wait_for_function("() => document.querySelector('#key-dialog .why').textContent.includes('refused')")
    assert "unauthorized" in page.inner_text("#key-dialog")
    page.fill("#key-dialog input", "s3cret-token")
    page.press("#key-dialog input", "Enter")
    page.wait_for_selector(f'tr[data-id="{wave_job["id"]}"]')
    assert page.evaluate("sessionStorage.getItem('handsplice.apiKey')") == "s3cret-token"

    page.goto(f"{locked_service}/ui/jobs/{wave_job['id']}")  # same session: no question asked
    page.wait_for_function("() => window.handspliceViewer.ready === true", timeout=60_000)
    assert not page.is_visible("#key-dialog")
    with page.expect_download() as download:  # downloads carry the key too
        page.click("#summary a:text-is('result')")
    assert download.value.suggested_filename == wave_job["result_filename"]
    assert Path(download.value.path()).read_bytes().startswith(b"HIERARCHY")

    page.evaluate("sessionStorage.clear()")
    page.goto(f"{locked_service}/ui/")
    page.wait_for_selector("#key-dialog[open]")
    page.click("#key-dialog button[value=cancel]")
    page.wait_for_selector("#error:not([hidden])")
    assert page.inner_text("#error").startswith("unauthorized")
    w.check()
