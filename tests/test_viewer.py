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
from exoserve.planning.planner import Planner
from exoserve.planning.targets import BandTarget, DirectionTarget, MinStiffnessTarget
from exoserve.viewer import view_model
from exoserve.viewer.app import REPLAY_FPS, Viewer, gymnastics_points, load_simulation_file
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
    assert "principal stiffnesses" in viewer.controls.legend_md.content
    # bars: two per joint, in joint order, a fraction of the 600 kPa supply range
    want = np.ravel(np.column_stack([res.pressure_a, res.pressure_b]))
    np.testing.assert_allclose([b.pressure for b in viewer.controls.bar_items], want)
    np.testing.assert_allclose([b.value for b in viewer.controls.bars], 100 * want / 600.0)
    # each bar has its caption: the joint, the muscle (a or b), the pressure in kPa
    names = [j.name for j in viewer.exo.config.joints]
    captions = [c.content for c in viewer.controls.bar_captions]
    assert len(captions) == len(viewer.controls.bars) == 8
    for i, name in enumerate(names):
        for k, (side, p) in enumerate((("a", res.pressure_a[i]), ("b", res.pressure_b[i]))):
            assert captions[2 * i + k].startswith(f"{name}, muscle {side}: **{p:.0f} kPa**"), captions
    assert "`ok`" in viewer.controls.status_md.content


def test_both_arms_are_drawn_each_from_its_own_plan(viewer):
    """Each arm has its hand, band and ellipsoid, at the hand of its own last plan."""
    hands = {}
    for arm in ("right", "left"):
        res = viewer.results[arm]
        assert res is not None, arm
        nodes = viewer.scenes[arm].nodes
        np.testing.assert_allclose(nodes["hand"].position, res.position, atol=1e-6)
        assert nodes["ellipsoid"].visible
        np.testing.assert_allclose(viewer.ellipsoids[arm].vertices.mean(axis=0), res.position, atol=1e-9)
        hands[arm] = np.asarray(res.position)
    assert np.linalg.norm(hands["right"] - hands["left"]) > 0.1  # two arms, not one drawn twice


def test_a_slider_replans(viewer):
    before = viewer.results["right"].pressure_a.copy()
    viewer.controls.sliders[2].value = 70.0  # re-plans at once (bench: 2-6 ms with the redraw)
    assert viewer.q["right"][2] == pytest.approx(np.radians(70.0))
    assert not np.allclose(viewer.results["right"].pressure_a, before)


def test_replay_of_the_gymnastics_path(viewer):
    arm, points = gymnastics_points(40)
    viewer.load_replay(arm, points)
    assert viewer.plot is not None and viewer.controls.step_sl.max == 39
    # the plot's x axis is seconds from the start at the replay's rate, not a clock (1970)
    np.testing.assert_allclose(viewer.plot.data[0], np.arange(40) / REPLAY_FPS)
    assert viewer.plot.scales["x"]["time"] is False
    assert viewer.plot.series[0]["label"] == "time from the start [s]"
    viewer.controls.step_sl.value = 39
    np.testing.assert_allclose(viewer.q[arm], points[39].q)
    viewer.replay = []  # back to the controls for the other tests


def test_replay_of_a_simulation_file_shows_the_run_s_own_numbers(viewer, exo, tmp_path):
    """`exoserve view --replay run.csv`: each step shows the CSV's own columns (its posture, hand,
    actual pressures in the bars with the commanded ones in the captions, the force on the hand
    against the ideal band's) and the band of its header (the rest length box reads the run's
    0.518 m, not 0); nothing is planned again. The ellipsoid is the forward model's at those pressures."""
    from exoserve.cli import main

    args = ["simulate", "--controller", "replan", "--speed", "1", "--stretch", "0.05", "--out", str(tmp_path)]
    assert main(args) == 0
    path = tmp_path / "replan_1mps.csv"
    run = load_simulation_file(path, fps=30.0)
    rows = np.loadtxt(path, delimiter=",", skiprows=2)
    header = __import__("json").loads(path.read_text().splitlines()[0].removeprefix("# exoserve simulate "))
    assert run.arm == "right" and len(run) == int(rows[-1, 0] * 30.0 + 1e-9) + 1
    np.testing.assert_allclose(run.q[3], rows[100, 1:5])  # t = 0.1 s
    assert run.band.rest_length == header["rest_length"] == 0.518  # the default scene: 2 cm past its rest
    planned = viewer.planners["right"].plan
    calls = []
    viewer.planners["right"].plan = lambda *a, **k: calls.append(a) or planned(*a, **k)  # type: ignore[method-assign]
    try:
        viewer.load_simulation(run, fps=30.0)
        c = viewer.controls
        assert c.step_sl.max == len(run) - 1
        assert c.rest_in.value == pytest.approx(0.518) and c.stiffness_in.value == header["band_stiffness"]
        c.step_sl.value = 3  # the step slider shows step 3: the CSV's row at t = 0.1 s
        row = rows[100]
        names = ["t", "q1", "q2", "q3", "q4", "x", "y", "z", "xu", "yu", "zu"]
        names += [f"p{s}{i}_cmd" for s in "ab" for i in range(1, 5)] + [
            f"p{s}{i}" for s in "ab" for i in range(1, 5)
        ]
        names += ["fx", "fy", "fz", "band_fx", "band_fy", "band_fz", "force_along", "ideal_along", "stretch"]
        col = dict(zip(names, row, strict=True))
        np.testing.assert_allclose(viewer.q["right"], row[1:5])
        np.testing.assert_allclose(viewer.scenes["right"].nodes["hand"].position, row[5:8], atol=1e-6)
        actual = [col[f"p{s}{i}"] for i in range(1, 5) for s in "ab"]
        commanded = [col[f"p{s}{i}_cmd"] for i in range(1, 5) for s in "ab"]
        np.testing.assert_allclose([b.pressure for b in c.bar_items], actual)
        for caption, cmd in zip([x.content for x in c.bar_captions], commanded, strict=True):
            assert f"commanded {cmd:.0f}," in caption, caption
        text = c.status_md.content
        assert f"{col['force_along']:.2f} N" in text and f"{col['ideal_along']:.2f} N" in text, text
        assert "nothing is planned again" in text
        assert not calls, "the replay planned again"
        force = [col["fx"], col["fy"], col["fz"]]
        state = exo.arm("right").stiffness(row[1:5], actual[0::2], actual[1::2], np.array(force))
        np.testing.assert_allclose(
            viewer.ellipsoid.stiffness, np.linalg.eigvalsh(state.cartesian_stiffness), rtol=1e-9
        )
        # the plots: the force the run rendered against the ideal band's, and its pressures
        force_plot = viewer.plots[0]
        np.testing.assert_allclose(force_plot.data[0], run.t)
        np.testing.assert_allclose(force_plot.data[1], run.force_along)
        np.testing.assert_allclose(force_plot.data[2], run.ideal_along)
    finally:
        viewer.planners["right"].plan = planned  # type: ignore[method-assign]
        viewer.run = None
        viewer.controls.lock(False)


def test_live_mode_greys_out_a_stale_plan_and_shows_its_age(exo):
    """No plan for longer than stale_after: the view says so (stale, the plan's age) and the
    arm's band and ellipsoid turn grey; the next plan brings it back."""
    from exoserve.viewer import arm_scene

    v = Viewer(exo, port=free_port(), live=True, stale_after=0.3)
    try:
        q = np.array([0.6, 0.3, 0.8, 0.2])
        band = BandTarget(np.array([0.35, -0.25, -0.75]), 120.0)
        v.show("right", q, band, v.planners["right"].plan(q, band))
        assert not v.stale and "live" in v.controls.status_md.content
        nodes = v.scenes["right"].nodes
        assert tuple(nodes["ellipsoid"].color) == arm_scene.ELLIPSOID
        assert v.went_stale.wait(30), "the view never turned stale"
        assert "stale" in v.controls.status_md.content
        assert tuple(nodes["ellipsoid"].color) == arm_scene.STALE
        assert nodes["ellipsoid"].opacity == arm_scene.STALE_OPACITY
        np.testing.assert_array_equal(nodes["band"].colors, [[arm_scene.STALE] * 2])
        deadline = time.monotonic() + 30
        while "plan age" not in v.controls.age_md.content and time.monotonic() < deadline:
            time.sleep(0.05)
        assert re.search(r"plan age: \*\*\d+\.\d s\*\*", v.controls.age_md.content)
        v.show("right", q, band, v.planners["right"].plan(q, band))  # a client plans again
        assert not v.stale and not v.went_stale.is_set()
        assert tuple(nodes["ellipsoid"].color) == arm_scene.ELLIPSOID
        assert "live" in v.controls.status_md.content and "stale" not in v.controls.status_md.content
    finally:
        v.close()


def test_the_view_model_panel_is_the_plan_it_describes(exo):
    """view_model.panel: the controls' values for a plan (what live mode shows)."""
    planner = Planner(exo.arm("left"))
    q = np.array([0.3, 0.9, 0.5, 0.4])
    band = BandTarget(np.array([0.3, 0.25, -0.7]), 80.0, 0.2)
    p = view_model.panel("left", q, band, planner.plan(q, band))
    assert (p.arm, p.kind, p.stiffness, p.rest_length, p.direction) == ("left", "band", 80.0, 0.2, None)
    np.testing.assert_allclose(p.anchor, band.anchor)
    np.testing.assert_allclose(p.q_deg, np.degrees(q))
    assert "80.0 N/m" in p.summary and "rest length 0.20 m" in p.summary
    d = DirectionTarget(np.array([0.0, 0.0, 1.0]), 90.0)
    p = view_model.panel("right", q, d, planner.plan(q, d, stiffness_model="joints"))
    assert (p.kind, p.stiffness, p.anchor, p.stiffness_model) == ("direction", 90.0, None, "joints")
    np.testing.assert_allclose(p.direction, (0.0, 0.0, 1.0))
    m = MinStiffnessTarget(np.array([[1.0, 0.0, 0.0]]), np.array([50.0]))
    assert view_model.panel("left", q, m, planner.plan(q, m)).kind == "min_stiffness"
    np.testing.assert_allclose(view_model.replay_seconds(4, 2.0), [0.0, 0.5, 1.0, 1.5])
    with pytest.raises(ValueError):
        view_model.replay_seconds(3, 0.0)


def test_live_mode_the_panel_follows_the_plan_made_last(exo):
    """A live viewer (controls disabled) shown a right-arm plan and then a left-arm one: both
    arms are drawn, and the arm, the joint sliders and the target controls are the left plan's
    (they stayed on the right arm, the defaults and 100 N/m before)."""
    v = Viewer(exo, port=free_port(), live=True)
    try:
        qr, ql = np.array([0.6, 0.3, 0.8, 0.2]), np.array([0.3, 0.9, 0.5, 0.4])
        band = BandTarget(np.array([0.35, -0.25, -0.75]), 120.0)
        direction = DirectionTarget(np.array([0.0, 0.0, 1.0]), 80.0)
        v.show("right", qr, band, Planner(exo.arm("right")).plan(qr, band))
        c = v.controls
        assert c.arm_dd.value == "right" and c.stiffness_in.value == 120.0 and c.kind_dd.value == "band"
        res = Planner(exo.arm("left")).plan(ql, direction, stiffness_model="joints")
        v.show("left", ql, direction, res)
        assert v.controls.arm_dd.value == "left" and v.controls.kind_dd.value == "direction"
        assert v.controls.stiffness_in.value == 80.0 and v.controls.model_dd.value == "joints"
        np.testing.assert_allclose(v.controls.direction_in.value, (0.0, 0.0, 1.0))
        np.testing.assert_allclose([s.value for s in v.controls.sliders], np.degrees(ql), atol=1e-9)
        assert v.controls.status_md.content.startswith("**left arm**")
        assert "direction (0.00, 0.00, 1.00), 80.0 N/m" in v.controls.target_md.content
        right = v.scenes["right"].nodes["hand"].position
        np.testing.assert_allclose(right, v.results["right"].position, atol=1e-6)
        np.testing.assert_allclose(v.scenes["left"].nodes["hand"].position, res.position, atol=1e-6)
        assert v.scenes["right"].nodes["anchor"].visible and not v.scenes["left"].nodes["anchor"].visible
        assert all(s.disabled for s in v.controls.sliders)
    finally:
        v.close()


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


def _hover_plot(driver) -> str:
    """The replay plot's legend with the cursor over the plot (uPlot shows the x value there)."""
    from selenium.webdriver.common.action_chains import ActionChains

    deadline = time.monotonic() + 30
    while not driver.find_elements("css selector", ".u-over") and time.monotonic() < deadline:
        time.sleep(0.2)
    over = driver.find_element("css selector", ".u-over")
    driver.execute_script("arguments[0].scrollIntoView({block: 'center'})", over)
    text = ""
    while time.monotonic() < deadline:
        ActionChains(driver).move_to_element_with_offset(over, 20, 5).perform()
        text = driver.find_element("css selector", ".u-legend").text
        if re.search(r"\[s\]\s*-?[0-9]", text):  # a value, not "--" (no cursor yet)
            return text
        time.sleep(0.2)
    return text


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
        v.controls.sliders[1].value = 90.0  # a slider: the arm swings out
        second = _settled(driver)
        assert _changed(first, second) > 0.005  # the arm moved on screen
        arm, points = gymnastics_points(20)
        v.load_replay(arm, points)
        v.controls.step_sl.value = 19  # a replay step
        third = _settled(driver)
        assert _changed(second, third) > 0.005
        # the plot's cursor reads seconds from the start (uPlot's default x is a clock: 1970)
        legend = _hover_plot(driver)
        seconds = re.search(r"time from the start \[s\]\s*(-?[0-9.]+)\b", legend)
        assert seconds and "1970" not in legend, legend
        assert 0.0 <= float(seconds.group(1)) <= 19 / REPLAY_FPS + 1e-9, legend
    finally:
        driver.quit()
        v.close()


def _inputs(driver) -> list[str]:
    """The values of the page's input fields (the panel's numbers, sliders' boxes, dropdowns)."""
    return [e.get_attribute("value") or "" for e in driver.find_elements("tag name", "input")]


@pytest.fixture(scope="module")
def live_viewer():
    """A real `exoserve serve --viewer` (its plans never stale here), shared by the tests that
    only plan through it and read its page: (the viewer's port, the service's URL)."""
    port = free_port()
    proc, url = start_server("--viewer", "--viewer-port", str(port), "--viewer-stale-s", "3600")
    yield port, url
    stop_server(proc)


def test_live_mode_shows_the_plan_a_client_just_made(exo, live_viewer):
    """A real `exoserve serve --viewer`; an HTTP client plans for the right arm, then for the
    left; the viewer's page, in the browser, shows the left plan's status and target, its panel
    shows the left arm, that target's kind and 90 N/m (not the defaults' 100), and each bar is
    labelled with its joint, muscle and pressure in kPa."""
    port, url = live_viewer
    driver = _browser()
    try:
        right = {
            "q": [0.6, 0.3, 0.8, 0.2],
            "target": {"kind": "band", "anchor": [0.35, -0.25, -0.75], "stiffness": 130},
        }
        assert httpx.post(url + "/v1/plan", json=right).status_code == 200
        _wait_page(port)
        # (the two plans may reach the viewer in one batch or two: either way in this order)
        body = {
            "q": [0.3, 0.9, 0.5, 0.4],
            "arm": "left",
            "target": {"kind": "direction", "direction": [0, 0, 1], "stiffness": 90},
        }
        answer = httpx.post(url + "/v1/plan", json=body).json()
        assert answer["status"] == "ok"
        driver.get(f"http://127.0.0.1:{port}")
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            text = driver.find_element("tag name", "body").text
            if "left arm" in text and "90.0 N/m" in text:
                break
            time.sleep(0.2)
        assert "left arm" in text and "live" in text
        assert "for a target of 90.0 N/m" in text
        assert f"{answer['achieved_stiffness']:.1f} N/m" in text
        assert "target: direction (0.00, 0.00, 1.00), 90.0 N/m" in text
        values = _inputs(driver)
        assert "left" in values and "direction" in values, values
        assert "90" in values and "100" not in values, values
        for i, name in enumerate(c.name for c in exo.config.joints):
            for side, key in (("a", "pressure_a"), ("b", "pressure_b")):
                label = f"muscle {side}: {answer[key][i]:.0f} kPa"
                assert any(name in line and label in line for line in text.splitlines()), (label, text)
    finally:
        driver.quit()


def test_serve_with_the_viewer_serves_its_page_offline(live_viewer):
    """A real `exoserve serve --viewer`: the viewer's page (viser's client, from its wheel)."""
    port, url = live_viewer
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


def test_serve_with_the_viewer_keeps_stdout_for_the_json_log():
    """`exoserve serve --viewer`: viser's start banner (the page's address) goes to stderr; every
    line on stdout is one of the service's JSON log records."""
    import json
    import os
    import subprocess
    import sys

    port, viewer_port = free_port(), free_port()
    cmd = [sys.executable, "-m", "exoserve.cli", "serve", "--host", "127.0.0.1", "--port", str(port)]
    cmd += ["--viewer", "--viewer-port", str(viewer_port)]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ)
    )
    try:
        _wait_page(viewer_port)
        deadline = time.monotonic() + 60
        while True:  # the service answers too (it started before the viewer's page)
            try:
                httpx.get(f"http://127.0.0.1:{port}/v1/health", timeout=5).raise_for_status()
                break
            except httpx.TransportError:
                assert time.monotonic() < deadline, "the service did not answer"
                time.sleep(0.2)
    finally:
        proc.terminate()
        out, err = proc.communicate(timeout=30)
    lines = [line for line in out.splitlines() if line.strip()]
    assert lines, "the service logged nothing on stdout"
    for line in lines:
        record = json.loads(line)  # not JSON: something printed on the log's stream
        assert {"time", "level", "logger", "message"} <= set(record), line
    assert f"http://127.0.0.1:{viewer_port}" in err and "viser" in err
