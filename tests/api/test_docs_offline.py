"""/docs works without internet: Swagger UI's files come from the package, and the page renders
the API in a real browser (Debian's chromium)."""

from __future__ import annotations

import re
import time

import httpx


def test_docs_reference_only_local_assets(http):
    page = http.get("/docs")
    assert page.status_code == 200
    urls = re.findall(r"""(?:src|href)\s*=\s*["']([^"']+)["']""", page.text)
    urls += re.findall(r"""url:\s*'([^']+)'""", page.text)
    assert urls and not [u for u in urls if u.startswith(("http://", "https://", "//"))], urls
    for u in urls:
        if u.startswith("/docs/assets/"):
            assert http.get(u).status_code == 200, u
    assert http.get("/openapi.json").status_code == 200


def test_docs_render_in_a_real_browser(server):
    from tests.test_viewer import _browser

    driver = _browser()
    try:
        driver.get(server + "/docs")
        deadline = time.monotonic() + 30
        text = ""
        while time.monotonic() < deadline:
            text = driver.find_element("tag name", "body").text
            if "/v1/plan/trajectory" in text:
                break
            time.sleep(0.2)
        assert "exoserve" in text and "/v1/plan/trajectory" in text, text[:500]
    finally:
        driver.quit()
    assert httpx.get(server + "/docs/assets/swagger-ui.css").status_code == 200
