"""The Unity package's Unity-only code (UNITY_5_3_OR_NEWER): Runtime/ and the RubberBand sample
compiled with Mono against Tests~/UnityStub (exactly the UnityEngine surface they use, with a
UnityWebRequest that does real HTTP), as a desktop build and as a WebGL build; PlanSession's
exact behaviour on a clock and a transport of its own (Tests~/Session); and the sample's
lifecycle driven against a live service that is down at Start, stops answering (a forced
timeout), dies and comes back, while its frame code fails and its frame loop pauses.

No check here depends on timing: the harnesses report what happened (events, counts, the ramp
against the clock it ran on), each phase waits for the event it needs with a generous limit, and
nothing asserts a duration or a rate of frames."""

from __future__ import annotations

import itertools
import json
import math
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
# Statuses whose pressures the session commands when fresh (timed_out: a busy machine may hit the
# service's plan deadline).
PLANNED = ("ok", "saturated_low", "saturated_high", "approximate", "timed_out")
WAIT = 90.0  # the limit of every wait for an event [s]: generous, so a busy machine only waits longer


def _rotate_back(q: tuple[float, float, float, float], v: tuple[float, float, float]) -> list[float]:
    """v turned by the inverse of the unit quaternion q = (x, y, z, w): R(q)^T v."""
    x, y, z, w = -q[0], -q[1], -q[2], q[3]
    # v + 2 w (u x v) + 2 u x (u x v), u = (x, y, z)
    cx, cy, cz = y * v[2] - z * v[1], z * v[0] - x * v[2], x * v[1] - y * v[0]
    dx, dy, dz = y * cz - z * cy, z * cx - x * cz, x * cy - y * cx
    return [v[0] + 2 * (w * cx + dx), v[1] + 2 * (w * cy + dy), v[2] + 2 * (w * cz + dz)]


def _compile(mcs: str, out: Path, *args: str) -> None:
    r = subprocess.run([mcs, "-nologo", f"-out:{out}", *args], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr


def _build(out: Path, defines: str) -> Path:
    """UnityEngine.dll (the stand-in), Exoserve.dll (Runtime + the sample, as Unity builds them:
    ``defines``, warnings as errors) and lifecycle.exe in ``out``, with Json.NET beside them."""
    mcs, json_dll = mono_tools()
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
        f"-define:{defines}",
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


@pytest.fixture(scope="module")
def unity_build(tmp_path_factory) -> Path:
    """A desktop player's build (UNITY_5_3_OR_NEWER)."""
    return _build(tmp_path_factory.mktemp("unity"), "UNITY_5_3_OR_NEWER")


@pytest.fixture(scope="module")
def webgl_build(tmp_path_factory) -> Path:
    """A WebGL player's build (UNITY_WEBGL too): the stream is the browser's WebSocket (the
    .jslib; not loaded here), no timers, continuations on the main thread."""
    return _build(tmp_path_factory.mktemp("webgl"), "UNITY_5_3_OR_NEWER;UNITY_WEBGL")


def test_the_unity_code_compiles_against_a_unityengine_stub(unity_build, webgl_build):
    """Runtime/ and Samples~/ with UNITY_5_3_OR_NEWER, and as a WebGL player: the UnityWebRequest
    transport, the Vector3 / Matrix4x4 / Quaternion helpers and the sample MonoBehaviour."""
    assert (unity_build / "Exoserve.dll").stat().st_size > 10_000
    assert (webgl_build / "Exoserve.dll").stat().st_size > 10_000


def test_the_session_on_a_clock_and_a_transport_of_its_own(tmp_path):
    """Tests~/Session: PlanSession's ramp up and down, staleness read from the clock, the fault,
    `previous`, the statuses (timed_out, unknown), the backoff, to the kPa and the millisecond of
    a fake clock."""
    mcs, json_dll = mono_tools()
    exe = tmp_path / "session.exe"
    sources = [str(p) for p in sorted((UNITY / "Runtime").glob("*.cs"))]
    _compile(
        mcs,
        exe,
        "-warnaserror+",
        f"-r:{json_dll}",
        "-r:System.Net.Http.dll",
        *sources,
        str(UNITY / "Tests~" / "Session" / "SessionChecks.cs"),
    )
    shutil.copy(json_dll, tmp_path / "Newtonsoft.Json.dll")
    r = subprocess.run(["mono", str(exe)], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0 and "ALL PASSED" in r.stdout, r.stdout + r.stderr
    assert "FAIL" not in r.stdout and r.stdout.count("PASS ") >= 40


class _Run:
    """The lifecycle harness as a process: its JSON lines arrive on a queue; commands go to its
    stdin."""

    def __init__(self, exe: Path, url: str, *args: str, env: dict | None = None):
        self.proc = subprocess.Popen(
            ["mono", str(exe), url, *args],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
            cwd=exe.parent,
            env=None if env is None else {**os.environ, **env},
        )
        self.lines: queue.Queue[dict] = queue.Queue()
        self.seen: list[dict] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(json.loads(line))

    def send(self, command: str) -> None:
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def drain(self) -> None:
        """Take what arrived so far as seen: the next wait looks at what comes after."""
        while True:
            try:
                self.seen.append(self.lines.get_nowait())
            except queue.Empty:
                return

    def wait_until(self, what: str, predicate, timeout: float = WAIT) -> dict:
        """The first line (from now on) that ``predicate`` accepts."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                if self.proc.poll() is not None and self.lines.empty():
                    break
                continue
            self.seen.append(line)
            if predicate(line):
                return line
        raise AssertionError(f"no {what} (waited up to {timeout} s); seen last: {self.seen[-12:]}")

    def saw_or_wait(self, what: str, predicate, since: int, timeout: float = WAIT) -> dict:
        """The first line from ``seen[since]`` on that ``predicate`` accepts, waiting for it if
        none came yet."""
        for line in self.seen[since:]:
            if predicate(line):
                return line
        return self.wait_until(what, predicate, timeout)

    def wait_for(self, what: str, timeout: float = WAIT, **match) -> dict:
        """The first change line (from now on) whose fields equal ``match``."""
        match.setdefault("event", "change")
        return self.wait_until(what, lambda line: all(line.get(k) == v for k, v in match.items()), timeout)

    def finish(self) -> dict:
        self.send("quit")
        summary = self.wait_for("summary", 180, event="summary")
        self.proc.wait(timeout=60)
        return summary

    def commands(self) -> list[str]:
        """The command kinds of the change lines seen, consecutive repeats merged."""
        out: list[str] = []
        for line in self.seen:
            if line.get("event") == "change" and (not out or out[-1] != line["command"]):
                out.append(line["command"])
        return out


def plan_then_stop(run: _Run, proc: subprocess.Popen, what: str, error: str) -> None:
    """Wait for fresh plans, then stop the service (SIGSTOP) until the command has held and
    turned safe and an error containing ``error`` (``what``) was seen; then let it run again."""
    up = run.wait_for("fresh plans", state="Connected", command="Plan")
    assert up["status"] in PLANNED, up
    run.drain()
    stopped = len(run.seen)
    os.kill(proc.pid, signal.SIGSTOP)
    try:
        run.wait_for("a stale hold", command="Hold")
        run.wait_for("the safe command", command="Safe")
        run.saw_or_wait(what, lambda line: error in str(line.get("error")), stopped)
    finally:
        os.kill(proc.pid, signal.SIGCONT)


def _check_ramps(run: _Run, summary: dict, ramps_to_plans: int) -> None:
    """The command never steps, up or down: the harness checked every frame against the clock it
    ran on (no pressure moved by more than MaxRate, the service's valve rate from /v1/model,
    times the time between two reads, in any command kind, Plan included; in Safe by no more
    than the gentle 300 kPa/s: worst_ramp_excess_kpa <= 0), and it reached plans from Safe
    through the gentle approach (Ramp, or Hold) at least ``ramps_to_plans`` times (the first
    plan, and after each outage long enough for the safe ramp to take the command away from the
    plan)."""
    assert summary["max_rate"] > 0 and summary["max_rate_from_service"] is True, summary
    assert summary["ramp_checks"] >= summary["frames"] - 1, summary
    assert summary["worst_ramp_excess_kpa"] <= 0, summary
    assert summary["zero_previous"] == 0, summary  # never a 0-kPa previous
    assert summary["ramp_up_frames"] > 0 and summary["ramp_down_frames"] > 0, summary
    assert summary["plan_mismatches"] == 0, summary  # Plan: exactly the plan followed
    kinds = run.commands()
    # The first plan is ramped to. (A slow first answer may read Hold on arrival: a plan's age
    # counts from when its request went out. Hold approaches its plan at the ramp rate too.)
    assert kinds[0] == "Safe" and "Plan" in kinds and "Ramp" in kinds[: kinds.index("Plan")], kinds
    # A plan is reached from Safe through the gentle approach: Ramp, or Hold where the answer came
    # slowly (a restarted service's first plans on a busy machine reach the session already aged
    # into Hold, or age into it during the ramp; Hold moves at the gentle rate while leaving Safe
    # too), then Plan or Slewing. (Straight from Safe to Plan where the command was within one
    # frame of the plan: a short outage; not counted.)
    reached = 0
    for i, kind in enumerate(kinds):
        if kind == "Safe":
            way = list(itertools.takewhile(lambda k: k in ("Ramp", "Hold"), kinds[i + 1 :]))
            after = kinds[i + 1 + len(way) : i + 2 + len(way)]
            reached += bool(way) and after in (["Plan"], ["Slewing"])
    assert reached >= ramps_to_plans, " ".join(kinds)  # (a string: pytest shows it whole)


def _check_visuals(summary: dict) -> None:
    """The runtime drawing (what a build and a headset show; Gizmos do not): every frame the
    band's LineRenderer ran from the hand to the anchor, yellow only while the command was Plan;
    the sphere under the robot base was the plan's energy ellipsoid (M'KM = cI) and hid while the
    command was Safe; OnDestroy destroyed both."""
    assert summary["visual_checks"] >= summary["frames"] // 2, summary
    assert summary["visual_failures"] == 0, summary["visual_why"]
    assert summary["ellipsoid_checks"] > 0 and summary["hidden_when_safe"] > 0, summary
    assert summary["visuals_destroyed"] is True, summary


def _check_logging(summary: dict) -> None:
    """Bounded logging: at most one line per kind of trouble per LogEverySeconds (5 s), whatever
    the run's length, and something was held back."""
    assert summary["warnings"] <= summary["log_keys"] * (1 + summary["run_seconds"] / 5), summary[
        "warning_lines"
    ]
    assert summary["log_suppressed"] > 0, summary


def test_the_sample_survives_a_service_that_is_down_stops_dies_and_returns(unity_build):
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    run = _Run(unity_build / "lifecycle.exe", url)
    proc = None
    try:
        # Down at Start: the sample says so, commands the safe pressures and keeps trying.
        first = run.wait_for("a first state")
        assert first["command"] == "Safe" and first["state"] in ("Disconnected", "Connecting"), first
        run.wait_until("a refused connection", lambda line: line.get("state") == "Disconnected")
        proc, _ = start_server(port=port)
        # Up: the first plan is reached through a ramp (the change lines say Ramp, then Plan).
        up = run.wait_for("fresh plans", state="Connected", command="Plan")
        assert up["status"] in PLANNED, up
        run.wait_until(
            "plans for a while",
            lambda line: line["event"] == "progress" and line["answered"] >= up["answered"] + 40,
        )

        # A forced timeout: the process stops answering but its sockets stay open. The frame loop
        # goes on while a request waits (a span line: the same request in flight at the end of
        # three frames), the command holds, then turns safe and ramps down.
        run.drain()
        stopped = len(run.seen)
        os.kill(proc.pid, signal.SIGSTOP)
        try:
            hold = run.wait_for("a stale hold", command="Hold")
            assert hold["state"] in ("Stale", "Disconnected", "Connecting"), hold
            safe = run.wait_for("the safe command", command="Safe")
            assert safe["status"].startswith("safe"), safe
            run.saw_or_wait(
                "a request in flight across frames", lambda line: line["event"] == "span", stopped
            )
            # The stop surfaces as a timeout (of the plan message, or of reopening the stream).
            run.saw_or_wait("a timeout", lambda line: "within 1 s" in str(line.get("error")), stopped)
            run.saw_or_wait(
                "a stream that does not open",
                lambda line: "not open within" in str(line.get("error")),
                stopped,
            )
        finally:
            os.kill(proc.pid, signal.SIGCONT)
        back = run.wait_for("plans after the stop", state="Connected", command="Plan")
        assert back["connections"] >= 2, back  # the timed-out stream was dropped and reopened

        # The frame code fails (a 3-entry jointAngles from an inspector edit): Safe at once.
        run.send("bad-angles")
        fault = run.wait_until(
            "the safe command after a fault",
            lambda line: (
                line["event"] == "change"
                and line["command"] == "Safe"
                and "jointAngles" in str(line["error"])
            ),
        )
        assert "this script failed" in fault["status"], fault
        run.send("good-angles")
        run.wait_for("plans after the fault", command="Plan")

        # The frame loop stops ticking: the session itself, read from the clock, says Hold and
        # then Safe (no Tick ran meanwhile).
        run.send("pause")
        hold = run.wait_for("a hold read from the clock", source="session", command="Hold")
        safe = run.wait_for("a safe command read from the clock", source="session", command="Safe")
        assert hold["ticks_since_pause"] == 0 and safe["ticks_since_pause"] == 0, (hold, safe)
        run.send("resume")
        run.wait_for("plans after the pause", source="sample", command="Plan")

        # The intended motion switched on (sendIntendedMotion): the rendering session's messages
        # carry it and the service feeds its dynamics forward (without it: none).
        run.send("intent")
        fed = run.wait_until("the intended motion fed forward", lambda line: line["event"] == "intent")
        sent = json.loads(fed["sent"])
        # world (1.5, 0, 0) into robotBase's axes (turned 45 degrees about y): R^T a, not a
        half = math.radians(45.0) / 2.0
        local = _rotate_back((0.0, math.sin(half), 0.0, math.cos(half)), (1.5, 0.0, 0.0))
        assert sent["render"]["hand_acceleration"] == pytest.approx(local, abs=1e-5), sent
        assert abs(local[0] - 1.5) > 0.4 and abs(local[2]) > 0.4  # (the case would catch no turn)
        assert any(abs(x) > 1e-6 for x in fed["feedforward_torque"]), fed

        # Killed and restarted on the same port.
        run.drain()
        killed = len(run.seen)
        proc.kill()
        proc.wait(timeout=30)
        dead = run.wait_for("the safe command after the kill", command="Safe")
        assert dead["state"] in ("Disconnected", "Connecting", "Stale"), dead
        run.saw_or_wait("a failed reconnection", lambda line: line.get("state") == "Disconnected", killed)
        proc, _ = start_server(port=port)
        again = run.wait_for("plans after the restart", state="Connected", command="Plan")
        assert again["connections"] > back["connections"], again
        run.wait_until(
            "plans for a while",
            lambda line: line["event"] == "progress" and line["answered"] >= again["answered"] + 40,
        )
        summary = run.finish()
    finally:
        if proc is not None and proc.poll() is None:
            stop_server(proc)
        if run.proc.poll() is None:
            run.proc.kill()

    assert summary["exceptions"] == 0, summary["last_exception"]
    assert summary["plan_frames"] > 0 and summary["safe_frames"] > 0 and summary["hold_frames"] > 0, summary
    # Up and down without a step: the first plan, after the stop and after the restart at least.
    _check_ramps(run, summary, ramps_to_plans=3)
    # After each (re)connection the stream's first message carried the command as `previous`
    # only when the command was a plan's (here each outage outlasted SafeAfterSeconds: Safe, so
    # none, never a 0-kPa one), and no later message did: the stream remembers its answers.
    # Every stream message carried `t`.
    assert summary["first_messages"] >= 3 and summary["zero_previous"] == 0, summary
    assert summary["later_with_previous"] == 0 and summary["stream_sends_without_t"] == 0, summary
    assert summary["faults"] > 0 and summary["updates_while_paused"] == 0, summary
    _check_logging(summary)
    # Nothing waits in the frame: requests stayed in flight across frame ends.
    assert summary["longest_span_frames"] >= 3, summary
    # The hand follows /v1/kinematics through UnityWebRequest; every request was disposed.
    assert summary["web_requests"] > 0, summary
    assert summary["web_requests"] == summary["web_requests_disposed"], summary
    assert summary["hand_error_m"] < 1e-5, summary
    # The Gizmo ellipsoid is the energy ellipsoid of the plan's K (M' K M = c I) at the hand.
    assert summary["gizmo_checks"] > 0 and summary["gizmo_failures"] == 0, summary["gizmo_why"]
    assert "link: Connected" in summary["hud_connected"], summary["hud_connected"]
    _check_visuals(summary)


def test_the_sample_over_http_as_on_webgl_survives_a_restart(unity_build):
    """Over HTTP (what WebGL builds do, here asked for on a desktop build): the same states, safe
    command, ramps and reconnection; every smooth request carries the command as `previous`."""
    proc, url = start_server()
    port = int(url.rsplit(":", 1)[1])
    run = _Run(unity_build / "lifecycle.exe", url, "http")
    try:
        up = run.wait_for("fresh plans", state="Connected", command="Plan")
        run.wait_until(
            "plans for a while",
            lambda line: line["event"] == "progress" and line["answered"] >= up["answered"] + 40,
        )
        run.drain()
        killed = len(run.seen)
        proc.kill()
        proc.wait(timeout=30)
        dead = run.wait_for("the safe command after the kill", command="Safe")
        assert dead["state"] in ("Disconnected", "Stale"), dead
        run.saw_or_wait("a failed request", lambda line: line.get("state") == "Disconnected", killed)
        proc, _ = start_server(port=port)
        run.wait_for("plans after the restart", state="Connected", command="Plan")
        summary = run.finish()
    finally:
        if proc.poll() is None:
            stop_server(proc)
        if run.proc.poll() is None:
            run.proc.kill()
    assert summary["uses_stream"] is False and summary["connections"] == 0, summary
    assert summary["exceptions"] == 0, summary["last_exception"]
    _check_ramps(run, summary, ramps_to_plans=2)
    # Smooth over HTTP: `previous` is the command whenever the command is a plan's (never when
    # Safe: no 0-kPa previous).
    assert summary["sends_seen"] > summary["sent_with_previous"] > 0, summary
    assert summary["worst_previous_excess_kpa"] <= 0 and summary["zero_previous"] == 0, summary
    _check_logging(summary)
    # Plans and kinematics both went through UnityWebRequest, and every one was disposed.
    assert summary["web_requests"] >= summary["sent"] > 0, summary
    assert summary["web_requests"] == summary["web_requests_disposed"], summary
    assert summary["gizmo_checks"] > 0 and summary["gizmo_failures"] == 0, summary["gizmo_why"]
    _check_visuals(summary)


def test_a_webgl_build_plans_over_http_and_times_out_through_unitywebrequest(webgl_build):
    """The WebGL build asked to plan over HTTP has no timers: a service that stops answering
    times out through UnityWebRequest.timeout (the error says so), the command holds, turns
    safe, and ramps back up when the service answers again. (Its stream, the browser's
    WebSocket: tests/test_unity_webgl.py.)"""
    proc, url = start_server()
    run = _Run(webgl_build / "lifecycle.exe", url, "http")
    try:
        plan_then_stop(run, proc, "the request's own timeout", "(UnityWebRequest.timeout)")
        run.wait_for("plans after the stop", state="Connected", command="Plan")
        summary = run.finish()
    finally:
        if proc.poll() is None:
            stop_server(proc)
        if run.proc.poll() is None:
            run.proc.kill()
    assert summary["uses_stream"] is False and summary["connections"] == 0, summary
    assert summary["exceptions"] == 0, summary["last_exception"]
    _check_ramps(run, summary, ramps_to_plans=2)
    assert summary["web_requests"] == summary["web_requests_disposed"], summary


@pytest.mark.parametrize("transport", ["stream", "http"])
def test_the_drop_in_component_with_a_settings_asset_survives_a_restart(unity_build, transport):
    """ExoserveHaptics, its settings on an ExoserveSettings asset (30 plans a second at most):
    plans, ramps up, goes safe when the service is killed and ramps back up when it returns;
    the band and the ellipsoid drawn at runtime are the plan's, every frame."""
    proc, url = start_server()
    port = int(url.rsplit(":", 1)[1])
    run = _Run(unity_build / "lifecycle.exe", url, *(["http"] if transport == "http" else []), "dropin")
    try:
        up = run.wait_for("fresh plans", state="Connected", command="Plan")
        assert up["status"] in PLANNED, up
        run.wait_until(
            "plans for a while",
            lambda line: line["event"] == "progress" and line["answered"] >= up["answered"] + 30,
        )
        proc.kill()
        proc.wait(timeout=30)
        run.wait_for("the safe command after the kill", command="Safe")
        proc, _ = start_server(port=port)
        run.wait_for("plans after the restart", state="Connected", command="Plan")
        summary = run.finish()
    finally:
        if proc.poll() is None:
            stop_server(proc)
        if run.proc.poll() is None:
            run.proc.kill()
    assert summary["component"] == "ExoserveHaptics", summary
    assert summary["exceptions"] == 0 and summary["errors"] == [], summary
    assert summary["uses_stream"] is (transport == "stream"), summary
    _check_ramps(run, summary, ramps_to_plans=2)
    _check_visuals(summary)
    assert summary["gizmo_checks"] > 0 and summary["gizmo_failures"] == 0, summary["gizmo_why"]
    assert summary["hand_error_m"] < 1e-5, summary


def test_the_drop_in_component_refuses_settings_that_defeat_the_safety_rules(unity_build, server):
    """A plan rate (2 Hz) slower than StaleAfterSeconds allows: ExoserveHaptics logs an error that
    says what to change, sends nothing and its command stays at the safe pressure (the shared
    service is there to be reached, and is not)."""
    run = _Run(unity_build / "lifecycle.exe", server, "dropin", "bad-settings")
    try:
        line = run.wait_until("the settings error", lambda line: line["event"] == "error")
        assert "planRateHz" in line["line"] and "StaleAfterSeconds" in line["line"], line
        summary = run.finish()
    finally:
        if run.proc.poll() is None:
            run.proc.kill()
    assert summary["no_session"] is True and summary["exceptions"] == 0, summary
    assert summary["web_requests"] == 0 and summary["command"] == "Safe", summary
    assert summary["pressure_max"] == 0 and "not planning" in summary["status"], summary


def test_plain_http_to_a_lan_host_says_which_player_setting_allows_it(unity_build):
    """Unity 2022.1+ refuses plain http:// to a host other than localhost by default (the stub
    does as Unity does): the session stays safe and its error names the Player setting."""
    run = _Run(unity_build / "lifecycle.exe", "http://192.0.2.10:8000", "http")  # TEST-NET-1: never answers
    try:
        line = run.wait_until(
            "the insecure-http error", lambda line: "Allow downloads over HTTP" in str(line.get("error"))
        )
        assert "insecureHttpOption" in line["error"] and line["command"] == "Safe", line
        run.wait_until(
            "its warning",
            lambda line: line["event"] == "warning" and "Allow downloads over HTTP" in line["line"],
        )
        summary = run.finish()
    finally:
        if run.proc.poll() is None:
            run.proc.kill()
    assert summary["exceptions"] == 0 and summary["answered"] == 0, summary


@pytest.mark.parametrize("transport", ["stream", "http"])
def test_the_sample_with_a_refused_key_stays_safe_and_backs_off(unity_build, transport):
    """The service wants a key the sample does not send: every attempt is refused (401/403), the
    command stays safe, the refusal is logged, and the sample backs off instead of asking every
    frame (a backoff line: ten frames passed between two attempts)."""
    proc, url = start_server("--api-key", "not-the-samples")
    run = _Run(unity_build / "lifecycle.exe", url, *(["http"] if transport == "http" else []))
    try:
        run.wait_for("a first state")
        run.wait_until(
            "the session's warning of the refusal",
            lambda line: (
                line["event"] == "warning"
                and line["line"].startswith("exoserve: no answer")
                and "retrying with backoff" in line["line"]
                and any(word in line["line"].lower() for word in ("401", "403", "4401", "key"))
            ),
        )
        run.saw_or_wait("a backoff", lambda line: line["event"] == "backoff", 0)
        summary = run.finish()
    finally:
        stop_server(proc)
        if run.proc.poll() is None:
            run.proc.kill()
    assert summary["exceptions"] == 0, summary["last_exception"]
    assert summary["plan_frames"] == 0 and summary["answered"] == 0, summary
    assert summary["widest_attempt_gap_frames"] >= 10, summary
    assert summary["warnings"] <= summary["log_keys"] * (1 + summary["run_seconds"] / 5), summary[
        "warning_lines"
    ]


def _slew_figures(summary: dict) -> dict:
    """The phases' counts summed, the worst excesses the worst of any phase."""
    out: dict = {}
    for figures in summary["phases"].values():
        for key, value in figures.items():
            if key.startswith("worst_"):
                value = float(value)  # Json.NET writes -Infinity (no frame of that kind) as a string
                out[key] = max(out.get(key, float("-inf")), value)
            elif isinstance(value, int):
                out[key] = out.get(key, 0) + value
    return out


def test_the_session_slews_in_every_state_over_forced_timeouts_a_stop_a_kill_and_a_restart(tmp_path):
    """Tests~/Slew: PlanSession over the stream with the package's defaults (smooth, SafePressure
    0 kPa, MaxRate from /v1/model), the hand moving, against a service whose 3-ms plan deadline
    times plans out; the service is stopped (SIGSTOP) until the stream times out and reconnects
    while the command holds, then killed and restarted on its port. Every frame no bundle moved
    more than MaxRate x the time between two reads (Safe: the gentle ramp's rate), in every
    command kind; every message carried `t`, increasing; no `previous` was ever 0 kPa; the first
    message after the reconnect while the command held a plan carried it as `previous`, and no
    first message sent while the command was Safe did."""
    from tests.unity_slew import SlewProcess, build

    exe = build(tmp_path)
    port = free_port()
    proc, url = start_server("--plan-deadline-ms", "3", port=port)
    run = SlewProcess(exe, url, "safe-after", "5")  # a long Hold: the reconnect happens inside it
    try:
        run.wait_until("plans", lambda line: line.get("event") == "progress" and line["answered"] >= 40)
        # Stopped: the message in flight times out (0.5 s), the stream is dropped and reopened
        # once the service runs again, while the command still holds the last plan.
        run.enter("stopped")
        os.kill(proc.pid, signal.SIGSTOP)
        try:
            run.wait_until("a hold", lambda line: line.get("command") == "Hold")
            run.wait_until(
                "the dropped stream", lambda line: line.get("state") in ("Disconnected", "Connecting")
            )
        finally:
            os.kill(proc.pid, signal.SIGCONT)
        run.wait_until(
            "plans on a new stream",
            lambda line: (
                line.get("event") == "change" and line["connections"] >= 2 and line["command"] == "Plan"
            ),
        )
        # Killed and restarted on the same port: Safe meanwhile, then plans again.
        run.enter("killed")
        proc.kill()
        proc.wait(timeout=30)
        run.wait_until("the safe command", lambda line: line.get("command") == "Safe")
        proc, _ = start_server("--plan-deadline-ms", "3", port=port)
        run.send("phase restarted")
        run.wait_until(
            "plans after the restart",
            lambda line: (
                line.get("event") == "change"
                and line["connections"] >= 3
                and line["command"] in ("Plan", "Slewing")
            ),
        )
        run.frames(100)
        summary = run.finish()
    finally:
        run.kill()
        if proc.poll() is None:
            stop_server(proc)
    f = _slew_figures(summary)
    assert summary["max_rate"] > 0 and summary["max_rate_from_service"] is True, summary
    assert f["worst_excess_kpa"] <= 0 and f["worst_gentle_excess_kpa"] <= 0, summary
    for kind in ("plan", "hold", "safe", "ramp"):
        assert f[kind] > 0, (kind, summary)
    assert f["timed_out"] > 0, summary  # the deadline cut plans: the slew held through them
    assert f["sent"] > 0 and f["without_t"] == 0 and f["t_not_increasing"] == 0, summary
    assert f["zero_previous"] == 0 and f["first_with_previous_while_not_plan"] == 0, summary
    assert f["first_messages"] >= 3, summary
    stopped = summary["phases"]["stopped"]
    assert stopped["first_messages"] >= 1 and stopped["first_with_previous"] >= 1, stopped
    assert summary["phases"]["restarted"]["first_with_previous"] == 0, summary  # Safe by then


def _stream_plans(replica: str) -> float:
    """How many stream plans ``replica`` answered so far (its own /metrics)."""
    import re

    import httpx

    text = httpx.get(replica + "/metrics", timeout=10).text
    return sum(float(x) for x in re.findall(r'exoserve_plans_total\{[^}]*source="stream"[^}]*\} (\S+)', text))


def test_the_session_fails_over_behind_nginx_resending_its_command_as_previous(tmp_path):
    """Two replicas behind the committed nginx config: the replica carrying the session's stream
    is killed (-9). The stream reconnects through nginx to the other replica while the command
    holds the last plan, and its first message there carries the command as `previous` and `t`
    (the dead replica's memory of the stream is gone); no frame moved a bundle faster than
    MaxRate across it."""
    from tests.test_deploy import _start_nginx, nginx_binary, nginx_config
    from tests.unity_slew import SlewProcess, build

    nginx = nginx_binary()
    if nginx is None:
        pytest.skip("nginx is missing: scripts/ensure-nginx installs Debian's")
    exe = build(tmp_path)
    replicas = [start_server() for _ in range(2)]
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    main = nginx_config(tmp_path, [u.removeprefix("http://") for _, u in replicas], port)
    gateway = _start_nginx(nginx, tmp_path, main, url)
    run = SlewProcess(exe, url, "safe-after", "5")
    try:
        run.wait_until("plans", lambda line: line.get("event") == "progress" and line["answered"] >= 40)
        before = [_stream_plans(u) for _, u in replicas]
        run.frames(50)
        after = [_stream_plans(u) for _, u in replicas]
        carrying = next(i for i in range(2) if after[i] > before[i])
        run.enter("failover")
        victim = replicas[carrying][0]
        victim.kill()
        victim.wait(timeout=30)
        run.wait_until(
            "plans on the other replica",
            lambda line: (
                line.get("event") == "change" and line["connections"] >= 2 and line["command"] == "Plan"
            ),
        )
        run.frames(50)
        summary = run.finish()
    finally:
        run.kill()
        gateway.terminate()
        gateway.wait(timeout=10)
        for proc, _ in replicas:
            if proc.poll() is None:
                stop_server(proc)
    f = _slew_figures(summary)
    assert f["worst_excess_kpa"] <= 0 and f["zero_previous"] == 0 and f["without_t"] == 0, summary
    failover = summary["phases"]["failover"]
    assert failover["first_messages"] >= 1 and failover["first_with_previous"] >= 1, failover
    assert failover["safe"] == 0, failover  # it held the plan through the failover, never went safe
