"""SIGTERM to exit of a loaded `exoserve serve` [s]: median, p99 and max over several runs.

Each run starts a server, loads it — streams planning back to back, half-open slow connections,
a request whose body never comes, a smooth trajectory in flight, and with ``--worst`` the
issue's worst valid single plan (a matrix target with a hand force) posted back to back — then
sends SIGTERM and times the process's exit. Run it on a quiet machine; the figure belongs in a
closing note, not in a test (tests/api/test_shutdown.py only checks that it exits).

    python bench/bench_shutdown.py [--runs 20] [--streams 32] [--slow 300] [--worst [--plans 4]] [--cap 120]

Every HTTP request in flight at SIGTERM (sent before it, ended after it) is counted, and whether
it got a JSON answer (its plan, or 503) or none (a connection reset).
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.conftest import WORST, start_server  # noqa: E402

PLAN = {"q": [0.3, 0.9, 0.5, 0.4], "target": {"kind": "direction", "direction": [1, 0, 0], "stiffness": 80}}
BAND = {
    "q": [0.7, 0.26, 0.78, 0.17],
    "target": {"kind": "band", "anchor": [0.35, -0.25, -0.75], "stiffness": 60.0},
}


def _default_deadline() -> dict:
    """The service's own plan deadline (the test servers of tests/conftest.py plan with a
    generous one, so that no test depends on the machine's speed): the figure is the default's."""
    from exoserve.api.settings import ServiceSettings

    field = ServiceSettings.model_fields.get("plan_deadline_ms")
    return {} if field is None else {"EXOSERVE_PLAN_DEADLINE_MS": str(field.default)}


DEFAULT_DEADLINE = _default_deadline()


def one_run(
    streams: int, slow: int, worst: bool, settle: float, cap: float, plans: int = 1
) -> tuple[float, dict]:
    proc, url = start_server(
        env={**DEFAULT_DEADLINE, "EXOSERVE_HEAD_TIMEOUT": "300", "EXOSERVE_BODY_TIMEOUT": "300"}
    )
    host, port = url.removeprefix("http://").split(":")
    stop = threading.Event()
    codes: list = []
    socks = []

    def chatty() -> None:
        try:
            with connect(url.replace("http://", "ws://") + "/v1/plan/stream", open_timeout=30) as ws:
                while not stop.is_set():
                    ws.send(json.dumps(PLAN))
                    ws.recv(timeout=120)
        except ConnectionClosed as exc:
            codes.append(exc.rcvd.code if exc.rcvd is not None else None)
        except Exception as exc:  # noqa: BLE001  - a figure, not a test
            codes.append(type(exc).__name__)

    # every HTTP request: (sent [s, perf_counter], ended, outcome: status code or error name)
    requests: list[tuple[float, float, object]] = []

    def post(client: httpx.Client, path: str, body: dict) -> bool:
        t = time.perf_counter()
        try:
            r = client.post(path, json=body)
            ok = r.headers.get("content-type", "").startswith("application/json")
            outcome: object = r.status_code if ok else f"{r.status_code} not JSON"
        except httpx.HTTPError as exc:
            outcome = type(exc).__name__
        requests.append((t, time.perf_counter(), outcome))
        return isinstance(outcome, int)

    def trajectory() -> None:
        body = {"objective": "smooth", "points": [BAND] * 2000, "fields": ["status"]}
        with httpx.Client(base_url=url, timeout=120) as c:
            while not stop.is_set() and post(c, "/v1/plan/trajectory", body):
                pass

    def worst_plans() -> None:
        with httpx.Client(base_url=url, timeout=120) as c:  # keep-alive, back to back
            while not stop.is_set() and post(c, "/v1/plan", WORST):
                pass

    threads = [threading.Thread(target=chatty, daemon=True) for _ in range(streams)]
    threads.append(threading.Thread(target=trajectory, daemon=True))
    if worst:
        threads += [threading.Thread(target=worst_plans, daemon=True) for _ in range(plans)]
    for t in threads:
        t.start()
    for _ in range(slow):
        s = socket.create_connection((host, int(port)))
        s.sendall(b"GET /v1/hea")
        socks.append(s)
    s = socket.create_connection((host, int(port)))
    s.sendall(b"POST /v1/plan HTTP/1.1\r\nHost: x\r\nContent-Length: 500\r\n\r\n{")
    socks.append(s)
    time.sleep(settle)  # the load is on
    t0 = time.perf_counter()
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=cap)
    except subprocess.TimeoutExpired:  # reported as the cap; the figure is "more than"
        proc.kill()
        proc.wait()
    seconds = time.perf_counter() - t0
    stop.set()
    for t in threads:
        t.join(timeout=10)
    for s in socks:
        s.close()
    log = proc.stdout.read()
    # in flight at SIGTERM: sent before it, ended after it; each must be answered (JSON)
    inflight = [o for sent, ended, o in requests if sent < t0 < ended]
    notes = {
        "close_codes": sorted({str(c) for c in codes}),
        "cancelled": "timeout graceful shutdown exceeded" in log,
        "in_flight": len(inflight),
        "answered": sum(isinstance(o, int) for o in inflight),
        "outcomes": sorted({str(o) for o in inflight}),
        "after": sorted({str(o) for sent, _, o in requests if sent >= t0}),
    }
    return seconds, notes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--streams", type=int, default=32, help="streams planning back to back")
    ap.add_argument("--slow", type=int, default=300, help="half-open slow connections")
    ap.add_argument("--worst", action="store_true", help="also post the issue's worst plan back to back")
    ap.add_argument("--plans", type=int, default=4, help="with --worst: clients posting it (keep-alive)")
    ap.add_argument("--settle", type=float, default=1.5, help="seconds of load before SIGTERM")
    ap.add_argument("--cap", type=float, default=120.0, help="kill a server still running after this [s]")
    args = ap.parse_args()
    times = []
    in_flight = answered = 0
    for i in range(args.runs):
        seconds, notes = one_run(args.streams, args.slow, args.worst, args.settle, args.cap, args.plans)
        times.append(seconds)
        in_flight += notes["in_flight"]
        answered += notes["answered"]
        print(f"run {i + 1:2d}: {seconds * 1e3:7.1f} ms  {notes}", flush=True)
    times.sort()
    p99 = times[min(len(times) - 1, round(0.99 * (len(times) - 1)))]
    print(
        f"SIGTERM to exit over {len(times)} runs ({args.streams} streams, {args.slow} slow "
        f"connections, a trajectory{', the worst plan' if args.worst else ''}): median "
        f"{statistics.median(times) * 1e3:.0f} ms, p99 {p99 * 1e3:.0f} ms, max {times[-1] * 1e3:.0f} ms; "
        f"HTTP requests in flight at SIGTERM: {in_flight}, answered (JSON) {answered}"
    )


if __name__ == "__main__":
    main()
