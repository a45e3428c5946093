"""The Unity package's WebGL stream: Runtime/BrowserWebSocket.cs (the C# side) and
Runtime/Plugins/WebGL/ExoserveWebSocket.jslib (the browser's side).

- The C# side, compiled as a WebGL player, runs under Mono with the browser stood in by
  Tests~/WebGLStream/browser_stub.c (the jslib's functions, LD_PRELOADed: Mono resolves
  ``__Internal`` in the process), so the real P/Invoke calls and callbacks run; then a
  PlanSession plans over it against a live service.
- The jslib runs unchanged in headless chromium, in Tests~/WebGLStream/harness.html (what Unity's
  runtime gives a .jslib), against a live service's stream: plans come back through its
  callbacks, and so do the service's refusals, the close codes and the jslib's own timeout.

No check depends on timing: each waits for its event with a generous limit."""

from __future__ import annotations

import functools
import http.server
import json
import os
import shutil
import signal
import subprocess
import threading
from pathlib import Path

import pytest

from tests.conftest import ROOT, mono_tools, start_server, stop_server
from tests.test_unity_sample import _compile

UNITY = ROOT / "clients" / "unity"
HERE = UNITY / "Tests~" / "WebGLStream"
JSLIB = UNITY / "Runtime" / "Plugins" / "WebGL" / "ExoserveWebSocket.jslib"
# Answers with a plan's pressures (the test is of the transport: a busy machine may cut plans at
# their deadline, and a plan after a cut one may be beyond the valves' reach in one frame).
PLANNED = ("ok", "saturated_low", "saturated_high", "approximate", "timed_out", "rate_limited")
WAIT_MS = 60_000  # the limit of every wait for an event in the page [ms]: generous


def _build(out: Path, exe: str, program: Path, *defines: str) -> Path:
    """In ``out``: the stand-in browser (browser_stub.c as a shared library: returned),
    UnityEngine.dll (the stand-in), Exoserve.dll (Runtime and the sample, as a WebGL player
    builds them) and ``exe`` from ``program`` with Bridge.cs, Json.NET beside them."""
    gcc = shutil.which("gcc") or shutil.which("cc")
    if gcc is None:
        pytest.skip("the stand-in browser is C: install gcc (Debian: build-essential)")
    mcs, json_dll = mono_tools()
    shutil.copy(json_dll, out / "Newtonsoft.Json.dll")
    stub = out / "libbrowser.so"
    r = subprocess.run(
        [gcc, "-shared", "-fPIC", "-Wall", "-Werror", "-o", str(stub), str(HERE / "browser_stub.c")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    webgl = "-define:" + ";".join(("UNITY_5_3_OR_NEWER", "UNITY_WEBGL", *defines))
    refs = [f"-r:{out / 'Newtonsoft.Json.dll'}", "-r:System.Net.Http.dll"]
    unity = out / "UnityEngine.dll"
    stand_in = str(UNITY / "Tests~" / "UnityStub" / "UnityEngine.cs")
    _compile(mcs, unity, "-target:library", "-r:System.Net.Http.dll", stand_in)
    sources = [
        str(p) for folder in ("Runtime", "Samples~/RubberBand") for p in sorted((UNITY / folder).glob("*.cs"))
    ]
    exoserve = out / "Exoserve.dll"
    _compile(mcs, exoserve, "-warnaserror+", "-target:library", webgl, f"-r:{unity}", *refs, *sources)
    _compile(
        mcs,
        out / exe,
        "-warnaserror+",
        webgl,
        f"-r:{unity}",
        f"-r:{exoserve}",
        *refs,
        str(program),
        str(HERE / "Bridge.cs"),
    )
    return stub


def test_the_csharp_side_through_a_stand_in_browser_and_a_session_against_a_live_service(tmp_path):
    """Tests~/WebGLStream/BrowserStreamChecks.cs: the URL with the key as ?api_key=, UTF-8 both
    ways (the stub's buffer is overwritten when the callback returns), the close codes (4401
    while idle, 1012 during an exchange, 1006 before open: status 0), the jslib's timeout (-1:
    TimeoutException), cancel and Dispose (a close 1000), two sockets at once, nothing left
    behind; then a PlanSession plans over it against a live service that wants a key: 40
    answers, fresh plans commanded, `t` on every message, MaxRate from /v1/model."""
    stub = _build(tmp_path, "browser.exe", HERE / "BrowserStreamChecks.cs")
    proc, url = start_server("--api-key", "webgl-key")
    try:
        r = subprocess.run(
            ["mono", str(tmp_path / "browser.exe"), url, "webgl-key"],
            capture_output=True,
            text=True,
            timeout=300,
            cwd=tmp_path,
            env={**os.environ, "LD_PRELOAD": str(stub)},
        )
    finally:
        stop_server(proc)
    assert r.returncode == 0 and "ALL PASSED" in r.stdout, r.stdout + r.stderr
    assert "FAIL" not in r.stdout and r.stdout.count("PASS ") >= 25, r.stdout


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, format, *args):  # noqa: A002 (the base class's name)
        pass


def _serve_page(folder: Path) -> tuple[http.server.ThreadingHTTPServer, str]:
    """The harness and the jslib from ``folder`` on a loopback port of their own: the page's
    origin."""
    handler = functools.partial(_Quiet, directory=str(folder))
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    return httpd, f"http://127.0.0.1:{httpd.server_address[1]}"


def _page(driver, origin: str) -> None:
    driver.get(origin + "/harness.html")
    assert (
        driver.execute_async_script("window.ready.then(arguments[0], e => arguments[0]('' + e))") == "linked"
    )


def _js(driver, body: str, *args):
    """Run ``body`` (an async function's body, with ``args`` as ``a``) in the page; its
    result, or an AssertionError with the page's error."""
    out = driver.execute_async_script(
        "const done = arguments[arguments.length - 1];"
        f"(async (a) => {{ {body} }})(Array.from(arguments).slice(0, -1))"
        ".then(v => done({ok: v}), e => done({error: '' + (e && e.stack || e)}));",
        *args,
    )
    assert "error" not in out, out["error"]
    return out["ok"]


def _request(t: float, q0: float) -> str:
    return json.dumps(
        {
            "t": t,
            "frame": "unity",
            "q": [q0, 0.26, 0.78, 0.17],
            "target": {"kind": "band", "anchor": [0.25, -0.75, 0.35], "stiffness": 90},
            "objective": "smooth",
        }
    )


# The page's part of a plan exchange: send a[1] on socket a[0], wait for its answer.
EXCHANGE = """
const from = exo.events.length;
if (exo.send(a[0], a[1], a[2]) !== 0) throw new Error('not sent');
return await exo.next(from, e => e.id === a[0], a[3]);
"""


def test_the_jslib_in_chromium_plans_over_a_live_service_s_stream(tmp_path):
    """harness.html in headless chromium links the jslib as a Unity player's runtime would and
    opens the live service's stream from an allowed origin with the key as ?api_key=: 30 plans
    (with `t`) come back through onMessage with 4 pressures a side and their ids; a NaN is a
    422 error message and the stream stays open; the service stopped (SIGSTOP), the jslib's own
    timer closes the socket with code -1; a wrong key is close 4401 and a page of another origin
    close 4403; a socket the C# side closed calls nothing back; every buffer the jslib lent the
    callbacks was freed."""
    from tests.test_viewer import _browser

    folder = tmp_path / "page"
    folder.mkdir()
    shutil.copy(HERE / "harness.html", folder / "harness.html")
    shutil.copy(JSLIB, folder / "ExoserveWebSocket.jslib")
    page, origin = _serve_page(folder)
    other, other_origin = _serve_page(folder)  # another origin, not allowed
    proc, url = start_server("--api-key", "k\u00e9y", "--cors-origins", origin)
    ws = url.replace("http://", "ws://") + "/v1/plan/stream"
    driver = _browser()
    try:
        _page(driver, origin)
        sid = _js(
            driver,
            "const id = exo.connect(a[0], a[1]);"
            "await exo.next(0, e => e.id === id && e.kind === 'open', a[2]); return id;",
            ws + "?api_key=k%C3%A9y",
            WAIT_MS,
            WAIT_MS,
        )
        for i in range(30):
            event = _js(driver, EXCHANGE, sid, _request(0.011 * (i + 1), 0.7 + 0.01 * i), WAIT_MS, WAIT_MS)
            assert event["kind"] == "message", event
            answer = json.loads(event["text"])
            assert answer["status"] in PLANNED, answer
            assert len(answer["pressure_a"]) == 4 and len(answer["pressure_b"]) == 4, answer
        nan = _js(
            driver, EXCHANGE, sid, _request(1.0, float("nan")).replace("NaN", '"NaN"'), WAIT_MS, WAIT_MS
        )
        error = json.loads(nan["text"])
        assert nan["kind"] == "message" and error["status_code"] == 422, nan
        again = _js(driver, EXCHANGE, sid, _request(1.1, 0.7), WAIT_MS, WAIT_MS)
        assert again["kind"] == "message" and json.loads(again["text"])["status"] in PLANNED, again

        # Stopped: no answer; the jslib's timer (300 ms) closes the socket and says so (-1).
        os.kill(proc.pid, signal.SIGSTOP)
        try:
            late = _js(driver, EXCHANGE, sid, _request(1.2, 0.7), 300, WAIT_MS)
        finally:
            os.kill(proc.pid, signal.SIGCONT)
        assert late["kind"] == "close" and late["code"] == -1 and "no answer within 300 ms" in late["text"], (
            late
        )
        assert _js(driver, "return exo.send(a[0], '{}', 1000);", sid) == 1  # gone: not sent

        # Refusals come back as close codes with the service's reason.
        wrong = _js(
            driver,
            "const id = exo.connect(a[0], a[1]);"
            "return await exo.next(0, e => e.id === id && e.kind === 'close', a[1]);",
            ws + "?api_key=wrong",
            WAIT_MS,
        )
        assert wrong["code"] == 4401 and "key" in wrong["text"], wrong

        # Closed by the C# side: nothing is called back about it, then the heap is clean.
        quiet = _js(
            driver,
            "const id = exo.connect(a[0], a[1]);"
            "await exo.next(0, e => e.id === id && e.kind === 'open', a[1]);"
            "const from = exo.events.length; exo.close(id, 1000, 'bye');"
            "await new Promise(r => setTimeout(r, 500));"
            "return {after: exo.events.slice(from).filter(e => e.id === id), live: heap.live};",
            ws + "?api_key=k%C3%A9y",
            WAIT_MS,
        )
        assert quiet == {"after": [], "live": 0}, quiet

        _page(driver, other_origin)
        foreign = _js(
            driver,
            "const id = exo.connect(a[0], a[1]);"
            "return await exo.next(0, e => e.id === id && e.kind === 'close', a[1]);",
            ws + "?api_key=k%C3%A9y",
            WAIT_MS,
        )
        assert foreign["code"] == 4403 and "origin" in foreign["text"], foreign
    finally:
        driver.quit()
        stop_server(proc)
        page.shutdown()
        other.shutdown()


def test_the_sample_as_a_webgl_player_streams_through_the_browser_and_survives_a_stop_and_a_kill(tmp_path):
    """Tests~/Lifecycle built as a WebGL player with the stand-in browser (EXOSERVE_BROWSER_STUB:
    its events come between frames, its timer is the jslib's): the sample plans over the
    browser's WebSocket, not HTTP; stopped (SIGSTOP), the jslib's timeout ends the message in
    flight, the command holds, turns safe and, once the service runs again, plans on a new
    stream; killed and restarted, the same. Every stream message carried `t`, no `previous` was
    0 kPa, no pressure moved faster than MaxRate, and no frame threw."""
    from tests.test_unity_sample import _check_ramps, _Run, plan_then_stop

    lifecycle = UNITY / "Tests~" / "Lifecycle" / "Lifecycle.cs"
    stub = _build(tmp_path, "lifecycle.exe", lifecycle, "EXOSERVE_BROWSER_STUB")
    proc, url = start_server()
    port = int(url.rsplit(":", 1)[1])
    run = _Run(tmp_path / "lifecycle.exe", url, env={"LD_PRELOAD": str(stub)})
    try:
        plan_then_stop(run, proc, "the jslib's timeout", "stream: no answer within")
        again = run.wait_until(
            "plans on a new stream",
            lambda line: (
                line.get("event") == "change" and line["connections"] >= 2 and line["command"] == "Plan"
            ),
        )
        proc.kill()
        proc.wait(timeout=30)
        run.wait_for("the safe command after the kill", command="Safe")
        proc, _ = start_server(port=port)
        run.wait_until(
            "plans after the restart",
            lambda line: (
                line.get("event") == "change"
                and line["connections"] > again["connections"]
                and line["command"] == "Plan"
            ),
        )
        summary = run.finish()
    finally:
        if proc.poll() is None:
            stop_server(proc)
        if run.proc.poll() is None:
            run.proc.kill()
    assert summary["uses_stream"] is True and summary["connections"] >= 3, summary
    assert summary["exceptions"] == 0, summary["last_exception"]
    assert summary["stream_sends_without_t"] == 0, summary
    _check_ramps(run, summary, ramps_to_plans=2)
    assert summary["web_requests"] == summary["web_requests_disposed"], summary
