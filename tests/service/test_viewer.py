"""The live viewer in a real headless Chromium (Debian's, driven by Playwright), against a real
server with a session fed through the SDK: no console errors, one path per pedestrian, a new
picture when a step comes, attention circles that match the prediction, the session list; and
the page's switches (off by default, API keys)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import httpx
import pytest
from sattn_client import Client

CHROMIUM = next((p for p in (shutil.which("chromium"), shutil.which("chromium-browser"),
                             "/usr/bin/chromium") if p and os.access(p, os.X_OK)), None)
try:
    from playwright.sync_api import sync_playwright
except ImportError:  # pragma: no cover
    sync_playwright = None  # type: ignore[assignment]
needs_browser = pytest.mark.skipif(
    CHROMIUM is None or sync_playwright is None,
    reason="needs Debian's chromium (apt-get install chromium; .ci/run does) and playwright")


def crowd(t: float) -> list[tuple[str, float, float]]:
    """Three walkers: two side by side, one crossing."""
    return [("p0", t, 0.0), ("p1", t, 1.0), ("p2", 4.0, -2.0 + t)]


def test_the_viewer_is_off_unless_turned_on(server):
    assert server.http.get("/view").status_code == 404


def test_the_viewer_with_api_keys_wants_one_also_as_a_query(make_server):
    s = make_server(viewer=True, api_keys="view-key")
    assert s.http.get("/view/api/sessions").status_code == 401
    listed = s.http.get("/view/api/sessions?key=view-key")
    assert listed.is_success and listed.json() == {"sessions": []}
    s.http.put("/v1/sessions/v-1", headers={"X-API-Key": "view-key"})
    (one,) = s.http.get("/view/api/sessions?key=view-key").json()["sessions"]
    assert one["session_id"] == "v-1" and one["steps"] == 0 and one["age_s"] >= 0
    assert s.http.get("/v1/sessions/x?key=view-key").status_code == 401  # (the viewer only)


@needs_browser
def test_the_page_draws_the_session_live(make_server, tmp_path: Path):
    s = make_server(viewer=True)
    with Client(s.url) as c, c.session() as sess:
        t = 0.0
        for _ in range(10):
            sess.push(t, crowd(t), modes=3)
            t = round(t + 0.4, 6)
        assert sync_playwright is not None
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
            page = browser.new_page(viewport={"width": 900, "height": 700})
            errors: list[str] = []
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(f"{s.url}/view/{sess.session_id}")
            page.wait_for_function("window.viewerState.paths === 3", timeout=20_000)
            steps = page.evaluate("window.viewerState.steps")
            assert steps == 10

            sess.push(t, crowd(t), modes=3)  # one more step: a new picture
            page.wait_for_function(f"window.viewerState.steps === {steps + 1}", timeout=20_000)

            x, y = page.evaluate("window.viewerState.screen['p0']")
            box = page.locator("canvas").bounding_box()
            assert box is not None
            page.mouse.move(box["x"] + x, box["y"] + y)
            page.wait_for_function("window.viewerState.hovered === 'p0'", timeout=10_000)
            circles = page.evaluate("window.viewerState.circles")
            attention = sess.info().prediction.agent("p0").attention  # type: ignore[union-attr]
            assert {c["id"]: round(c["w"], 6) for c in circles} == {
                k: round(v, 6) for k, v in attention.items()} and attention
            page.screenshot(path=str(tmp_path / "viewer.png"))  # a test artefact
            if os.environ.get("SATTN_VIEWER_SCREENSHOT"):  # (how docs/figures/viewer.png is made)
                page.screenshot(path=os.environ["SATTN_VIEWER_SCREENSHOT"])

            page.goto(f"{s.url}/view")
            page.wait_for_selector(f"a[href='/view/{sess.session_id}']", timeout=10_000)

            page.goto(f"{s.url}/view/{sess.session_id}")  # the session goes: the page says so
            page.wait_for_function("window.viewerState.paths === 3", timeout=20_000)
            s.http.delete(f"/v1/sessions/{sess.session_id}")
            page.wait_for_function("window.viewerState.gone === true", timeout=10_000)
            assert "expired" in page.inner_text("#status")
            assert page.evaluate("window.viewerState.paths") == 3  # the last picture stays
            browser.close()
        assert not errors, errors
        assert httpx.get(f"{s.url}/view/api/sessions").json()["sessions"] == []
