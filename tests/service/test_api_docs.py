"""The API pages (/docs: Swagger UI, /redoc: ReDoc) on a closed network: everything they load
comes from the server itself (FastAPI's own fetch Swagger UI and ReDoc from a CDN, and were
blank without internet)."""

from __future__ import annotations

import re
from html.parser import HTMLParser
from urllib.parse import urljoin, urlsplit

import pytest

from tests.service.test_viewer import CHROMIUM, needs_browser, sync_playwright


class _Links(HTMLParser):
    """The URLs a page loads: scripts, style sheets, icons, images, and ReDoc's spec-url."""

    def __init__(self) -> None:
        super().__init__()
        self.urls: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        for name, value in attrs:
            if value is not None and (name == "src" or (tag == "link" and name == "href")
                                      or name == "spec-url"):
                self.urls.append(value)


@pytest.mark.parametrize("page", ["/docs", "/redoc"])
def test_the_api_pages_load_only_the_servers_own_urls(server, page):
    r = server.http.get(page)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    links = _Links()
    links.feed(r.text)
    urls = links.urls + re.findall(r"url: '([^']+)'", r.text)  # (Swagger UI's document)
    assert any(u.endswith(".js") for u in urls) and any("openapi.json" in u for u in urls), urls
    for url in urls:
        absolute = urljoin(server.url + page, url)
        assert urlsplit(absolute).netloc == urlsplit(server.url).netloc, url
        assert server.http.get(absolute).status_code == 200, url


@needs_browser
def test_swagger_ui_draws_every_operation_with_nothing_from_outside(server):
    """In a real browser cut off from everything but the server, the page draws one block per
    operation of the OpenAPI document (Swagger UI 4 could not read FastAPI's OpenAPI 3.1)."""
    operations = sum(len(methods) for methods in
                     server.http.get("/openapi.json").json()["paths"].values())
    assert sync_playwright is not None
    outside: list[str] = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        page = browser.new_page()

        def own_only(route):  # (what a closed network does to any other address)
            if route.request.url.startswith(server.url):
                route.continue_()
            else:
                outside.append(route.request.url)
                route.abort()

        page.route("**/*", own_only)
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(f"{server.url}/docs")
        page.wait_for_function(f"document.querySelectorAll('.opblock').length === {operations}",
                               timeout=20_000)
        browser.close()
    assert not outside and not errors, (outside, errors)
