"""The web operator page in a real headless browser (Debian's chromium driven by Playwright): drag a box on the
live video, press Follow and see FOLLOWING, press Abort and see the safe stop; beyond loopback, requests
without the token are refused. Installed by .ci/install_browser.sh; skipped here only when absent outside CI."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from app.gcs import GcsConfig, start_ground_station
from tests.app.gcs_fakes import FakeControl

CHROMIUM = Path("/usr/bin/chromium")
LAUNCH_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
               "--disable-background-networking", "--disable-component-update", "--disable-sync",
               "--disable-dev-shm-usage"]  # small /dev/shm in containers must not crash the renderer
TIMEOUT_MS = 30_000


def _need_browser() -> object:
    missing = []
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        sync_playwright = None
        missing.append("the playwright package")
    if not CHROMIUM.exists():
        missing.append(str(CHROMIUM))
    if missing:
        text = "browser test needs " + " and ".join(missing) + " (run .ci/install_browser.sh)"
        if os.environ.get("CI") == "true" or os.environ.get("FOLLOWME_REQUIRE_SHARED") == "1":
            pytest.fail(text)
        pytest.skip(text)
    return sync_playwright


@pytest.fixture
def browser_page(tmp_path):
    sync_playwright = _need_browser()
    with sync_playwright() as p:
        context = p.chromium.launch_persistent_context(
            str(tmp_path / "chromium-profile"), executable_path=str(CHROMIUM), headless=True, args=LAUNCH_ARGS,
            viewport={"width": 1000, "height": 700}, bypass_csp=True,  # the page's CSP forbids eval() of test probes
        )
        context.set_default_timeout(TIMEOUT_MS)
        page = context.pages[0] if context.pages else context.new_page()
        try:
            yield page
        finally:
            context.close()


def _scene(control: FakeControl) -> None:
    frame = np.full((180, 320, 3), (40, 110, 60), np.uint8)
    frame[80:110, 150:190] = (0, 0, 220)  # a red "car"
    control.frame = frame


@pytest.mark.browser
def test_drag_follow_abort_in_the_browser(browser_page) -> None:
    control = FakeControl()
    _scene(control)
    gcs = start_ground_station(control, GcsConfig.from_dict({"mavlink": {"enabled": False}, "web": {"port": 0}}))
    page = browser_page
    try:
        page.goto(gcs.web_url)
        page.wait_for_function("document.getElementById('video').naturalWidth > 0")
        page.wait_for_function("document.getElementById('st-state').textContent === 'AWAITING_TARGET'")
        box = page.locator("#overlay").bounding_box()
        # drag around the red car: frame pixels (150..190, 80..110) of 320x180
        x0, y0 = box["x"] + box["width"] * 150 / 320, box["y"] + box["height"] * 80 / 180
        x1, y1 = box["x"] + box["width"] * 190 / 320, box["y"] + box["height"] * 110 / 180
        page.mouse.move(x0, y0)
        page.mouse.down()
        page.mouse.move((x0 + x1) / 2, (y0 + y1) / 2, steps=5)
        page.mouse.move(x1, y1, steps=5)
        page.mouse.up()
        page.wait_for_function("document.getElementById('st-state').textContent === 'TRACKING'")
        _, selected = next(c for c in control.calls if c[0] == "select_target")
        assert selected == pytest.approx((150 / 320, 80 / 180, 40 / 320, 30 / 180), abs=0.01)
        page.click("#btn-follow")
        page.wait_for_function("document.getElementById('st-state').textContent === 'FOLLOWING'")
        assert page.text_content("#st-mode") == "OFFBOARD"
        page.click("#btn-abort")
        page.wait_for_function("document.getElementById('st-state').textContent === 'HOLDING'")
        assert "safe stop" in page.text_content("#st-reason")
        assert "safe stop" in page.text_content("#message")
        assert [c[0] for c in control.calls] == ["select_target", "start_follow", "abort"]
    finally:
        gcs.stop()


@pytest.mark.browser
def test_beyond_loopback_the_browser_needs_the_token(browser_page, tmp_path) -> None:
    token = "browser-test-token-123"
    token_file = tmp_path / "web.token"
    token_file.write_text(token + "\n")
    control = FakeControl()
    _scene(control)
    cfg = GcsConfig.from_dict({"mavlink": {"enabled": False},
                               "web": {"port": 0, "bind": "127.0.0.2", "token_file": str(token_file)},
                               "process": False})
    gcs = start_ground_station(control, cfg)
    page = browser_page
    try:
        page.goto(gcs.web_url)
        page.wait_for_function("document.getElementById('conn').textContent === 'token needed'")
        assert page.is_visible("#token-form")
        refused = page.evaluate(
            "async () => (await fetch('/api/abort', {method: 'POST', headers: {'Content-Type': 'application/json'},"
            " body: '{}'})).status")
        assert refused == 401
        page.click("#btn-abort")  # the button without a token: refused, and the page says so
        page.wait_for_function("document.getElementById('message').textContent.includes('token')")
        assert control.calls == []
        assert gcs.web.refusals.count >= 2
        page.fill("#token", token)
        page.click("#btn-token")
        page.wait_for_function("document.getElementById('st-state').textContent === 'AWAITING_TARGET'")
        page.wait_for_function("document.getElementById('video').naturalWidth > 0")
        page.click("#btn-abort")
        page.wait_for_function("document.getElementById('st-state').textContent === 'HOLDING'")
        assert control.calls == [("abort",)]
    finally:
        gcs.stop()


def _shows(page, state: str) -> None:
    page.wait_for_function(f"document.getElementById('st-state').textContent === '{state}'")


def test_the_page_hears_of_changes_made_elsewhere_over_the_status_socket(browser_page) -> None:
    control = FakeControl()
    with start_ground_station(control, GcsConfig.from_dict({"mavlink": {"enabled": False}, "process": False})) as gcs:
        browser_page.goto(gcs.web_url)
        _shows(browser_page, "AWAITING_TARGET")
        assert gcs.web.status_clients == 1  # the page listens on /ws/status; it does not poll
        control.select_target((0.4, 0.4, 0.2, 0.2))  # selected in QGroundControl, say
        _shows(browser_page, "TRACKING")
        control.abort()
        _shows(browser_page, "HOLDING")
        assert browser_page.text_content("#conn") == "connected"
