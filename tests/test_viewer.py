"""The browser viewer (exoserve/viewer): its scene against the service's own answers, its page
in a real headless browser (Debian's chromium), and live mode showing a client's plan."""

from __future__ import annotations

import io
import re
import shutil
import time

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient

from exoserve.api import create_app
from exoserve.api.settings import ServiceSettings
from exoserve.viewer.app import Viewer, gymnastics_points
from tests.conftest import free_port, start_server, stop_server


@pytest.fixture(scope="module")
def viewer(exo):
    v = Viewer(exo, port=free_port())
    yield v
    v.close()


@pytest.fixture(scope="module")
def http():
    with TestClient(create_app(ServiceSettings())) as c:
        yield c


def test_the_scene_shows_the_plan_and_its_stiffness_as_the_service_answers(viewer, http):
    res = viewer.results["right"]
    assert res is not None and res.status == "ok"
    q = viewer.q["right"].tolist()
    st = http.post(
        "/v1/stiffness",
        json={"q": q, "pressure_a": res.pressure_a.tolist(), "pressure_b": res.pressure_b.tolist()},
    ).json()
    e = viewer.ellipsoid
    np.testing.assert_allclose(e.stiffness, st["ellipsoid"]["stiffness"], rtol=1e-9)
    for axis, theirs in zip(e.axes, st["ellipsoid"]["axes"], strict=True):
        assert abs(abs(float(np.dot(axis, theirs))) - 1.0) < 1e-9  # the same axis, up to sign
    # the drawn mesh lies on the energy ellipsoid: semi-axes sqrt(k_min / k_i) x the longest
    hand = np.asarray(res.position)
    local = (e.vertices - hand) @ e.axes.T
    np.testing.assert_allclose(np.sum((local / e.semi_axes) ** 2, axis=1), 1.0, rtol=1e-9)
    np.testing.assert_allclose(
        e.semi_axes[0] / e.semi_axes, np.sqrt(e.stiffness / e.stiffness[0]), rtol=1e-12
    )
    assert "principal stiffnesses" in viewer.legend_md.content
    # bars: two per joint, in joint order, a fraction of the 600 kPa supply range
    want = np.ravel(np.column_stack([res.pressure_a, res.pressure_b]))
    np.testing.assert_allclose([b.pressure for b in viewer.bar_items], want)
    np.testing.assert_allclose([b.value for b in viewer.bars], 100 * want / 600.0)
    assert "`ok`" in viewer.status_md.content


def test_a_slider_replans(viewer):
    before = viewer.results["right"].pressure_a.copy()
    viewer.sliders[2].value = 70.0  # re-plans at once (bench: 2-6 ms with the redraw)
    assert viewer.q["right"][2] == pytest.approx(np.radians(70.0))
    assert not np.allclose(viewer.results["right"].pressure_a, before)


def test_replay_of_the_gymnastics_path(viewer):
    arm, points = gymnastics_points(40)
    viewer.load_replay(arm, points)
    assert viewer.plot is not None and viewer.step_sl.max == 39
    viewer.step_sl.value = 39
    np.testing.assert_allclose(viewer.q[arm], points[39].q)
    viewer.replay = []  # back to the controls for the other tests


def _browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    if not (shutil.which("chromium") and shutil.which("chromedriver")):
        pytest.skip(
            "the page tests need chromium and chromedriver: scripts/ensure-browser installs "
            "Debian's; elsewhere install Chrome or Chromium with its driver"
        )
    options = Options()
    for arg in (
        "--headless=new",
        "--no-sandbox",
        "--disable-dev-shm-usage",
        "--window-size=1200,800",
        "--use-angle=swiftshader",  # WebGL without a GPU
        "--enable-unsafe-swiftshader",
    ):
        options.add_argument(arg)
    options.binary_location = shutil.which("chromium")
    return webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=options)


def _shot(driver) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(driver.get_screenshot_as_png())).convert("RGB"), dtype=float)


def _wait_page(port: int, seconds: float = 60.0) -> httpx.Response:
    """The viewer's page, once its process serves it (it starts after the service)."""
    deadline = time.monotonic() + seconds
    while True:
        try:
            return httpx.get(f"http://127.0.0.1:{port}/", timeout=5)
        except httpx.TransportError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def _changed(a: np.ndarray, b: np.ndarray) -> float:
    """The fraction of pixels that changed visibly between two screenshots."""
    return float((np.abs(a - b).sum(axis=2) > 30).mean())


def _settled(driver, wait: float = 1.5) -> np.ndarray:
    time.sleep(wait)
    return _shot(driver)


def test_the_page_renders_in_a_real_browser_and_follows_the_pose(exo):
    v = Viewer(exo, port=free_port())
    driver = _browser()
    try:
        driver.get(f"http://127.0.0.1:{v.server.get_port()}")
        deadline = time.monotonic() + 30
        while "Connected" not in driver.page_source and time.monotonic() < deadline:
            time.sleep(0.2)
        first = _settled(driver, 3.0)
        assert first.std() > 10.0  # not a blank page
        v.sliders[1].value = 90.0  # a slider: the arm swings out
        second = _settled(driver)
        assert _changed(first, second) > 0.005  # the arm moved on screen
        arm, points = gymnastics_points(20)
        v.load_replay(arm, points)
        v.step_sl.value = 19  # a replay step
        third = _settled(driver)
        assert _changed(second, third) > 0.005
    finally:
        driver.quit()
        v.close()


def test_live_mode_shows_the_plan_a_client_just_made():
    """A real `exoserve serve --viewer`; an HTTP client plans for the left arm; the viewer's
    page, in the browser, shows that plan's status and target."""
    port = free_port()
    proc, url = start_server("--viewer", "--viewer-port", str(port))
    driver = _browser()
    try:
        body = {
            "q": [0.3, 0.9, 0.5, 0.4],
            "arm": "left",
            "target": {"kind": "direction", "direction": [0, 0, 1], "stiffness": 90},
        }
        answer = httpx.post(url + "/v1/plan", json=body).json()
        assert answer["status"] == "ok"
        _wait_page(port)
        driver.get(f"http://127.0.0.1:{port}")
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            text = driver.find_element("tag name", "body").text
            if "left arm" in text:
                break
            time.sleep(0.2)
        assert "left arm" in text and "live" in text
        assert "for a target of 90.0 N/m" in text
        assert f"{answer['achieved_stiffness']:.1f} N/m" in text
    finally:
        driver.quit()
        stop_server(proc)


def test_serve_with_the_viewer_serves_its_page_offline():
    """A real `exoserve serve --viewer`: the viewer's page (viser's client, from its wheel)."""
    port = free_port()
    proc, url = start_server("--viewer", "--viewer-port", str(port))
    try:
        page = _wait_page(port)
        assert page.status_code == 200 and "<html" in page.text.lower()
        external = re.findall(r"""(?:src|href)\s*=\s*["']https?://""", page.text)
        assert external == []  # nothing loaded from the internet
        assert (
            httpx.post(
                url + "/v1/plan",
                json={
                    "q": [0.3, 0.9, 0.5, 0.4],
                    "target": {"kind": "direction", "direction": [1, 0, 0], "stiffness": 80},
                },
            ).status_code
            == 200
        )
    finally:
        stop_server(proc)
