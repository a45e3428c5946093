"""The Unity package's Unity-only code (UNITY_5_3_OR_NEWER): Runtime/ and the RubberBand sample
compiled with Mono against Tests~/UnityStub (exactly the UnityEngine surface they use, with a
UnityWebRequest that does real HTTP), and the sample's lifecycle driven against a live service
that is down at Start, stops answering (a forced timeout), dies and comes back."""

from __future__ import annotations

import json
import os
import queue
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest

from tests.conftest import ROOT, free_port, mono_tools, start_server, stop_server

UNITY = ROOT / "clients" / "unity"


def _compile(mcs: str, out: Path, *args: str) -> None:
    r = subprocess.run([mcs, "-nologo", f"-out:{out}", *args], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.fixture(scope="module")
def unity_build(tmp_path_factory) -> Path:
    """UnityEngine.dll (the stand-in) and Exoserve.dll (Runtime + the sample, as Unity builds
    them: UNITY_5_3_OR_NEWER, warnings as errors) in one folder, with Json.NET beside them."""
    mcs, json_dll = mono_tools()
    out = tmp_path_factory.mktemp("unity")
    shutil.copy(json_dll, out / "Newtonsoft.Json.dll")
    _compile(
        mcs,
        out / "UnityEngine.dll",
        "-target:library",
        "-r:System.Net.Http.dll",
        str(UNITY / "Tests~" / "UnityStub" / "UnityEngine.cs"),
    )
    sources = [
        str(p) for folder in ("Runtime", "Samples~/RubberBand") for p in sorted((UNITY / folder).glob("*.cs"))
    ]
    _compile(
        mcs,
        out / "Exoserve.dll",
        "-warnaserror+",
        "-target:library",
        "-define:UNITY_5_3_OR_NEWER",
        f"-r:{out / 'UnityEngine.dll'}",
        f"-r:{out / 'Newtonsoft.Json.dll'}",
        "-r:System.Net.Http.dll",
        *sources,
    )
    _compile(
        mcs,
        out / "lifecycle.exe",
        "-warnaserror+",
        f"-r:{out / 'UnityEngine.dll'}",
        f"-r:{out / 'Exoserve.dll'}",
        f"-r:{out / 'Newtonsoft.Json.dll'}",
        "-r:System.Net.Http.dll",
        str(UNITY / "Tests~" / "Lifecycle" / "Lifecycle.cs"),
    )
    return out


def test_the_unity_code_compiles_against_a_unityengine_stub(unity_build):
    """Runtime/ and Samples~/ with UNITY_5_3_OR_NEWER: the UnityWebRequest transport, the Vector3
    / Matrix4x4 / Quaternion helpers and the sample MonoBehaviour."""
    assert (unity_build / "Exoserve.dll").stat().st_size > 10_000


class _Run:
    """The lifecycle harness as a process: its JSON lines arrive on a queue."""

    def __init__(self, exe: Path, url: str, *args: str):
        self.proc = subprocess.Popen(
            ["mono", str(exe), url, *args],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=exe.parent,
        )
        self.lines: queue.Queue[dict] = queue.Queue()
        self.seen: list[dict] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(json.loads(line))

    def wait_for(self, what: str, timeout: float, **match: str) -> dict:
        """The first change line (from now on) whose fields equal ``match``."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                continue
            self.seen.append(line)
            if all(line.get(k) == v for k, v in match.items()):
                return line
        raise AssertionError(f"no {what} within {timeout} s; seen: {self.seen[-12:]}")

    def finish(self) -> dict:
        self.proc.stdin.write("quit\n")
        self.proc.stdin.flush()
        summary = self.wait_for("summary", 30, event="summary")
        self.proc.wait(timeout=30)
        return summary


def test_the_sample_survives_a_service_that_is_down_stops_dies_and_returns(unity_build):
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    run = _Run(unity_build / "lifecycle.exe", url)
    proc = None
    try:
        # Down at Start: the sample says so, commands the safe pressures and keeps trying.
        first = run.wait_for("a first state", 30, event="change")
        assert first["command"] == "Safe" and first["state"] in ("Disconnected", "Connecting"), first
        time.sleep(2.0)
        proc, _ = start_server(port=port)
        up = run.wait_for("fresh plans", 30, state="Connected", command="Plan")
        assert up["status"] in ("ok", "saturated_low", "saturated_high", "approximate"), up
        time.sleep(1.5)

        # A forced timeout: the process stops answering but its sockets stay open.
        os.kill(proc.pid, signal.SIGSTOP)
        try:
            hold = run.wait_for("a stale hold", 5, command="Hold")
            assert hold["state"] in ("Stale", "Disconnected", "Connecting"), hold
            safe = run.wait_for("the safe command", 5, command="Safe")
            assert safe["status"].startswith("safe"), safe
            time.sleep(2.0)
        finally:
            os.kill(proc.pid, signal.SIGCONT)
        back = run.wait_for("plans after the stop", 30, state="Connected", command="Plan")
        assert back["connections"] >= 2, back  # the timed-out stream was dropped and reopened
        time.sleep(1.5)

        # Killed and restarted on the same port.
        proc.kill()
        proc.wait(timeout=10)
        dead = run.wait_for("the safe command after the kill", 10, command="Safe")
        assert dead["state"] in ("Disconnected", "Connecting", "Stale"), dead
        time.sleep(3.0)
        proc, _ = start_server(port=port)
        again = run.wait_for("plans after the restart", 40, state="Connected", command="Plan")
        assert again["connections"] > back["connections"], again
        time.sleep(1.5)
        summary = run.finish()
    finally:
        if proc is not None and proc.poll() is None:
            stop_server(proc)
        if run.proc.poll() is None:
            run.proc.kill()

    errors = " ".join(str(line.get("error")) for line in run.seen)
    assert "no answer within" in errors  # the stop surfaced as a timeout, not a hang
    assert summary["exceptions"] == 0, summary["last_exception"]
    assert summary["plan_frames"] > 200 and summary["safe_frames"] > 100, summary
    # Bounded logging over ~20 s of outages at ~90 frames/s: a handful of lines, not one per frame.
    assert summary["warnings"] <= 20, summary["warning_lines"]
    assert summary["log_suppressed"] > 0 or summary["warnings"] < 10
    # The safe command ramps (300 kPa/s by default), it does not jump.
    # (Two clocks sample the ramp, hence the margin; a step would be ~100 times the rate.)
    assert summary["worst_safe_rate"] <= 300 * 1.5, summary
    # Nothing blocks the frame: connects, timeouts and reconnects happen off the main thread. A
    # frame that waited on the network would last the 0.5 s timeout at least (this bound is that
    # detector, not a speed figure: first calls JIT-compile, ~0.1 s under Mono); OnDestroy's close
    # would wait up to 1 s.
    assert summary["worst_frame_ms"] < 400, summary
    assert summary["destroy_ms"] < 400, summary
    # The hand follows /v1/kinematics through UnityWebRequest; every request was disposed.
    assert summary["web_requests"] > 50, summary
    assert summary["web_requests"] - summary["web_requests_disposed"] <= 1, summary
    assert summary["hand_error_m"] < 1e-5, summary
    # The Gizmo ellipsoid is the energy ellipsoid of the plan's K (M' K M = c I) at the hand.
    assert summary["gizmo_checks"] > 100 and summary["gizmo_failures"] == 0, summary["gizmo_why"]
    assert "link: Connected" in summary["hud"], summary["hud"]


def test_the_sample_over_http_as_on_webgl_survives_a_restart(unity_build):
    """WebGL builds have no WebSocket: the session plans over HTTP (UnityWebRequest) with the same
    states, safe command and reconnection."""
    proc, url = start_server()
    port = int(url.rsplit(":", 1)[1])
    run = _Run(unity_build / "lifecycle.exe", url, "http")
    try:
        run.wait_for("fresh plans", 30, state="Connected", command="Plan")
        time.sleep(1.0)
        proc.kill()
        proc.wait(timeout=10)
        dead = run.wait_for("the safe command after the kill", 10, command="Safe")
        assert dead["state"] in ("Disconnected", "Stale"), dead
        time.sleep(2.0)
        proc, _ = start_server(port=port)
        run.wait_for("plans after the restart", 40, state="Connected", command="Plan")
        time.sleep(1.0)
        summary = run.finish()
    finally:
        if proc.poll() is None:
            stop_server(proc)
        if run.proc.poll() is None:
            run.proc.kill()
    assert summary["uses_stream"] is False and summary["connections"] == 0, summary
    assert summary["exceptions"] == 0, summary["last_exception"]
    assert summary["warnings"] <= 12, summary["warning_lines"]
    # Plans and kinematics both went through UnityWebRequest.
    assert summary["web_requests"] >= summary["sent"] > 100, summary
    assert summary["web_requests"] - summary["web_requests_disposed"] <= 1, summary
    assert summary["gizmo_checks"] > 50 and summary["gizmo_failures"] == 0, summary["gizmo_why"]


@pytest.mark.parametrize("transport", ["stream", "http"])
def test_the_sample_with_a_refused_key_stays_safe_and_backs_off(unity_build, transport):
    """The service wants a key the sample does not send: every attempt is refused (401/403), the
    command stays safe, and the sample backs off instead of asking every frame."""
    proc, url = start_server("--api-key", "not-the-samples")
    run = _Run(unity_build / "lifecycle.exe", url, *(["http"] if transport == "http" else []))
    try:
        run.wait_for("a first state", 30, event="change")
        time.sleep(4.0)  # ~350 frames
        summary = run.finish()
    finally:
        stop_server(proc)
        if run.proc.poll() is None:
            run.proc.kill()
    assert summary["exceptions"] == 0, summary["last_exception"]
    assert summary["plan_frames"] == 0 and summary["answered"] == 0, summary
    assert summary["frames"] > 200 and summary["sent"] <= 12, summary  # backoff, not per frame
    assert 1 <= summary["warnings"] <= 6, summary["warning_lines"]
    assert any("401" in w or "403" in w or "key" in w.lower() for w in summary["warning_lines"]), summary
