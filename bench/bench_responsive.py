"""Latency of /v1/health and of the WebSocket stream while the heaviest allowed request runs.

Run: python bench/bench_responsive.py

Starts a real `exoserve serve` (1 worker) on a free loopback port. Measures, in the same run,
health and stream round trips (median, p99, max) on an idle server, then again while a
trajectory at the full work budget (2000 smooth band points) is being planned, over and over,
by another client process; and the time of that trajectory. Steady state: the idle figures are
taken after the trajectory process is up. Bounded: it stops by itself.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
from websockets.sync.client import connect

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from tests.conftest import start_server, stop_server  # noqa: E402

Q = [0.7, 0.26, 0.78, 0.17]
ANCHOR = [0.35, -0.25, -0.75]
HEAVY = {
    "objective": "smooth",
    "points": [
        {"q": Q, "target": {"kind": "band", "anchor": ANCHOR, "stiffness": 60.0 + i % 50}}
        for i in range(2000)
    ],
}
# Posts the body it reads on stdin back to back until terminated; prints each duration [s].
HEAVY_CLIENT = """
import signal, sys, time, httpx
signal.signal(signal.SIGTERM, lambda *a: sys.exit(0))
body = sys.stdin.buffer.read()
with httpx.Client(base_url=sys.argv[1], timeout=300) as c:
    while True:
        t0 = time.perf_counter()
        r = c.post("/v1/plan/trajectory", content=body, headers={"content-type": "application/json"})
        assert r.status_code == 200, r.text
        print(time.perf_counter() - t0, flush=True)
"""
PLAN = json.dumps({"q": Q, "target": {"kind": "band", "anchor": ANCHOR, "stiffness": 60.0}})


def measure(url: str, seconds: float) -> tuple[np.ndarray, np.ndarray]:
    """Health and stream round trips [ms] for about ``seconds``, alternating."""
    health, stream = [], []
    ws_url = url.replace("http://", "ws://") + "/v1/plan/stream"
    with httpx.Client(base_url=url) as c, connect(ws_url) as ws:
        c.get("/v1/health")
        ws.send(PLAN)
        ws.recv()
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            t0 = time.perf_counter()
            c.get("/v1/health")
            t1 = time.perf_counter()
            ws.send(PLAN)
            ws.recv()
            t2 = time.perf_counter()
            health.append((t1 - t0) * 1e3)
            stream.append((t2 - t1) * 1e3)
            time.sleep(0.002)
    return np.array(health), np.array(stream)


def line(name: str, ms: np.ndarray) -> str:
    return (
        f"  {name:<28} median {np.median(ms):7.2f} ms   p99 {np.percentile(ms, 99):7.2f} ms   "
        f"max {ms.max():7.2f} ms   (n={ms.size})"
    )


def main() -> None:
    # The websockets sync client hands each message from its reader thread to this one: with
    # Python's default 5 ms switch interval that hand-off alone put 5-10 ms into the client's
    # p99 (measured against the same server, 2026-12-13). Measure the server, not the client.
    sys.setswitchinterval(0.001)
    proc, url = start_server()
    try:
        # Steady state: the trajectory process builds its model after /v1/health first answers
        # (a second or two of CPU on this machine's two cores); one small trajectory waits for it.
        small = {"points": HEAVY["points"][:2]}
        assert httpx.post(url + "/v1/plan/trajectory", json=small, timeout=120).status_code == 200
        idle_h, idle_s = measure(url, 3.0)
        # The heavy client is a process of its own: its JSON encoding and decoding (MBs) must not
        # take this process's GIL from the measuring client.
        heavy = subprocess.Popen(
            [sys.executable, "-c", HEAVY_CLIENT, url],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        heavy.stdin.write(json.dumps(HEAVY))
        heavy.stdin.close()
        time.sleep(1.0)
        busy_h, busy_s = measure(url, 12.0)
        heavy.terminate()
        durations = [float(x) for x in heavy.stdout.read().split()]
        heavy.wait(timeout=60)
        print("Idle server:")
        print(line("GET /v1/health", idle_h))
        print(line("stream plan round trip", idle_s))
        print("While 2000-point smooth trajectories (the full budget) run back to back:")
        print(line("GET /v1/health", busy_h))
        print(line("stream plan round trip", busy_s))
        print(f"  the heavy trajectory: median {np.median(durations):.2f} s over {len(durations)} runs")
    finally:
        stop_server(proc)


if __name__ == "__main__":
    main()
