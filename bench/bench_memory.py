"""Memory of a serving worker over many requests: does anything grow?

Run: python bench/bench_memory.py [--rounds 10] [--seconds 12]

Starts a real `exoserve serve` (1 worker) and sends, from 16 keep-alive connections, a mix of
requests round after round: single band plans and single matrix plans (both on the
interactive lane), kinematics, stiffness, a 4xx (a NaN angle) and, from one
connection, compact 200-point trajectories (the bulk process). After each round it prints
the requests so far and the resident memory [MiB] of the worker and of its bulk process
(/proc/<pid>/status, VmRSS). The first round warms up (caches, allocator pools); a leak shows
as growth that goes on round after round.
"""

from __future__ import annotations

import argparse
import http.client
import json
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from tests.conftest import start_server, stop_server  # noqa: E402

Q = [0.7, 0.26, 0.78, 0.17]
ANCHOR = [0.35, -0.25, -0.75]
BODIES = [
    ("/v1/plan", {"q": Q, "target": {"kind": "band", "anchor": ANCHOR, "stiffness": 100.0}}),
    ("/v1/plan", {"q": Q, "target": {"kind": "matrix", "stiffness": [[80, 5, 0], [5, 60, 0], [0, 0, 100]]}}),
    ("/v1/kinematics", {"q": Q}),
    ("/v1/stiffness", {"q": Q, "pressure_a": [200.0] * 4, "pressure_b": [250.0] * 4}),
    (
        "/v1/plan",
        {"q": [0.7, "NaN", 0.78, 0.17], "target": {"kind": "band", "anchor": ANCHOR, "stiffness": 1.0}},
    ),
]
TRAJECTORY = json.dumps(
    {
        "points": [
            {
                "q": [0.3 + 0.002 * i, 0.26, 0.78, 0.17],
                "target": {"kind": "band", "anchor": ANCHOR, "stiffness": 80.0},
            }
            for i in range(200)
        ],
        "fields": ["status", "pressure_a", "pressure_b"],
    }
)


def rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def bulk_pid(pid: int) -> int | None:
    """The worker's bulk process: its child started by multiprocessing's spawn (not the
    resource tracker)."""
    path = Path(f"/proc/{pid}/task/{pid}/children")
    for child in path.read_text().split() if path.exists() else []:
        if b"spawn_main" in Path(f"/proc/{child}/cmdline").read_bytes():
            return int(child)
    return None


def round_of(port: int, seconds: float) -> int:
    """Requests sent in one round (all answered; any 5xx stops the bench)."""
    stop = time.monotonic() + seconds
    counts = [0] * 17
    bodies = [(path, json.dumps(body).replace('"NaN"', "NaN")) for path, body in BODIES]

    def client(slot: int) -> None:
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=60)
        i = slot
        while time.monotonic() < stop:
            path, body = ("/v1/plan/trajectory", TRAJECTORY) if slot == 16 else bodies[i % len(bodies)]
            conn.request("POST", path, body, {"Content-Type": "application/json"})
            r = conn.getresponse()
            r.read()
            if r.status >= 500:
                raise SystemExit(f"{path} answered {r.status}")
            counts[slot] += 1
            i += 1

    threads = [threading.Thread(target=client, args=(s,)) for s in range(17)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return sum(counts)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--seconds", type=float, default=12.0)
    args = ap.parse_args()
    proc, url = start_server()
    port = int(url.rsplit(":", 1)[1])
    try:
        total = 0
        print(f"{'round':>5s} {'requests':>9s} {'worker MiB':>11s} {'bulk MiB':>9s}")
        for r in range(args.rounds):
            total += round_of(port, args.seconds)
            child = bulk_pid(proc.pid)
            bulk = rss_mib(child) if child else float("nan")
            print(f"{r:5d} {total:9d} {rss_mib(proc.pid):11.1f} {bulk:9.1f}", flush=True)
    finally:
        stop_server(proc)


if __name__ == "__main__":
    main()
