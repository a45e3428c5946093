"""HTTP and WebSocket round trips against a real `exoserve serve` on loopback.

Run: python bench/bench_http.py  (starts its own server on a free port, one worker, access
log off; lean keep-alive client from the standard library; prints medians and p99).
"""

from __future__ import annotations

import http.client
import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from timing import row, sample, summary  # noqa: E402

Q = [0.7, 0.26, 0.78, 0.17]
PLAN = {"q": Q, "target": {"kind": "band", "anchor": [0.35, -0.25, -0.75], "stiffness": 100.0}}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start(port: int, pin: list[str], extra: list[str] | None = None) -> subprocess.Popen:
    """`exoserve serve` on ``port`` (under ``pin``, e.g. taskset), once /v1/health answers."""
    proc = subprocess.Popen(
        [
            *pin,
            sys.executable,
            "-m",
            "exoserve.cli",
            "serve",
            "--port",
            str(port),
            "--no-access-log",
            *(extra or []),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env={**os.environ},
    )
    for _ in range(600):
        try:
            c = http.client.HTTPConnection("127.0.0.1", port, timeout=1)
            c.request("GET", "/v1/health")
            if c.getresponse().status == 200:
                return proc
        except OSError:
            time.sleep(0.1)
    proc.kill()
    raise RuntimeError("server did not start")


def main() -> None:
    """Two placements: client and server on one core (request/response ping-pong without
    cross-core wake-ups, the best case for a co-located haptic loop), then left to the OS."""
    can_pin = bool(shutil.which("taskset"))
    if can_pin:
        os.sched_setaffinity(0, {0})
        run(["taskset", "-c", "0"], "client and server pinned to CPU 0")
        os.sched_setaffinity(0, set(range(os.cpu_count() or 1)))
    run([], "client and server placed by the OS")


def run(pin: list[str], placement: str) -> None:
    port = free_port()
    proc = start(port, pin)
    try:
        conn = http.client.HTTPConnection("127.0.0.1", port)
        headers = {"Content-Type": "application/json"}
        plan_body = json.dumps(PLAN)

        def get_health():
            conn.request("GET", "/v1/health")
            r = conn.getresponse()
            r.read()

        def post_plan():
            conn.request("POST", "/v1/plan", plan_body, headers)
            r = conn.getresponse()
            data = r.read()
            assert r.status == 200, data

        n = 4000
        # Interleaved, so that both see the same machine: health, plan, health, plan, ...
        for _ in range(300):
            get_health()
            post_plan()
        health, plan = [], []
        clock = time.perf_counter_ns
        for _ in range(n):
            t0 = clock()
            get_health()
            t1 = clock()
            post_plan()
            t2 = clock()
            health.append(t1 - t0)
            plan.append(t2 - t1)
        health, plan = np.array(health) / 1e3, np.array(plan) / 1e3
        print(
            f"\nexoserve HTTP benchmark: loopback, 1 worker, access log off, http.client "
            f"keep-alive; {placement}"
        )
        print(row("GET /v1/health", health))
        print(row("POST /v1/plan (band target)", plan))
        ratio = summary(plan)["median_us"] / summary(health)["median_us"]
        print(f"plan median / health median: {ratio:.2f}x")

        # A 1000-point trajectory in one request vs 1000 single requests.
        poses = np.radians([(15, 10, 20, 0), (40, 15, 45, 10), (65, 20, 65, 20), (90, 25, 80, 30)])
        u = 3.0 * (0.5 - 0.5 * np.cos(2 * np.pi * np.linspace(0, 1, 1000)))
        seg = np.minimum(u.astype(int), 2)
        path = poses[seg] + (u - seg)[:, None] * (poses[seg + 1] - poses[seg])
        points = [{"q": q.tolist(), "target": PLAN["target"]} for q in path]
        traj_body = json.dumps({"points": points})
        singles = [json.dumps(p) for p in points]
        traj_times, single_times = [], []
        for _ in range(5):
            t0 = time.perf_counter()
            conn.request("POST", "/v1/plan/trajectory", traj_body, headers)
            r = conn.getresponse()
            data = data_full = r.read()
            traj_times.append(time.perf_counter() - t0)
            assert r.status == 200 and len(json.loads(data)["points"]) == 1000  # checked, not timed
            t0 = time.perf_counter()
            for body in singles:
                conn.request("POST", "/v1/plan", body, headers)
                r = conn.getresponse()
                r.read()
            single_times.append(time.perf_counter() - t0)
        t_traj, t_single = np.median(traj_times) * 1e3, np.median(single_times) * 1e3
        print(
            f"1000-point /v1/plan/trajectory: median {t_traj:.1f} ms;  1000 single /v1/plan: "
            f"median {t_single:.1f} ms;  speed-up {t_single / t_traj:.1f}x"
        )
        # Compact answers (only status and pressures) and the joints-only model, same path.
        for name, extra in (
            ("compact (fields)", {"fields": ["status", "pressure_a", "pressure_b"]}),
            (
                "joints model, compact",
                {"fields": ["status", "pressure_a", "pressure_b"], "stiffness_model": "joints"},
            ),
        ):
            body = json.dumps({"points": points, **extra})
            times, size = [], 0
            for _ in range(15):
                t0 = time.perf_counter()
                conn.request("POST", "/v1/plan/trajectory", body, headers)
                r = conn.getresponse()
                data = r.read()
                times.append(time.perf_counter() - t0)
                size = len(data)
                assert r.status == 200
            print(
                f"1000-point trajectory, {name}: median {np.median(times) * 1e3:.1f} ms, "
                f"{size / 1e3:.0f} kB (full answer {len(data_full) / 1e3:.0f} kB)"
            )

        from websockets.sync.client import connect

        with connect(f"ws://127.0.0.1:{port}/v1/plan/stream") as ws:

            def stream_one():
                ws.send(plan_body)
                ws.recv()

            stream = sample(stream_one, n, warmup=200)
        print(row("WebSocket /v1/plan/stream round trip", stream))
        s = summary(stream)
        print(
            f"stream p99 {s['p99_us']:.0f} us vs 1 kHz haptic period 1000 us: "
            f"{'within' if s['p99_us'] <= 1000 else 'ABOVE'}"
        )
    finally:
        proc.terminate()
        proc.wait(timeout=10)


if __name__ == "__main__":
    main()
