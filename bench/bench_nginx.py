"""What two replicas behind nginx carry: plan requests per second from 16 keep-alive
connections, through nginx (deploy/nginx/exoserve.conf) to two `exoserve serve` replicas, and
straight to one replica, in the same run (each for a few seconds).

Run: python bench/bench_nginx.py   (needs Debian's nginx: scripts/ensure-nginx)
     python bench/bench_nginx.py --direct-only --rounds 3 --against /tmp/base [--wait-quiet 0.9]
       one replica only (no nginx), round by round against another checkout (a baseline
       worktree), so that both see the same machine; on a shared machine each measurement
       started once the CPUs are 90 % idle
"""

from __future__ import annotations

import http.client
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from tests.conftest import free_port, start_server, stop_server  # noqa: E402
from tests.test_deploy import nginx_binary, nginx_config  # noqa: E402

PLAN = json.dumps(
    {
        "q": [0.7, 0.26, 0.78, 0.17],
        "target": {"kind": "band", "anchor": [0.35, -0.25, -0.75], "stiffness": 100.0},
    }
)


def load(port: int, seconds: float, connections: int = 16) -> tuple[float, np.ndarray, int]:
    """(requests/s, latencies [ms], errors) of ``connections`` keep-alive clients."""
    stop = time.monotonic() + seconds
    lat: list[float] = []
    errors = [0]
    lock = threading.Lock()

    def client() -> None:
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
        mine = []
        while time.monotonic() < stop:
            t0 = time.perf_counter()
            conn.request("POST", "/v1/plan", PLAN, {"Content-Type": "application/json"})
            r = conn.getresponse()
            r.read()
            if r.status != 200:
                errors[0] += 1
            mine.append((time.perf_counter() - t0) * 1e3)
        with lock:
            lat.extend(mine)

    threads = [threading.Thread(target=client) for _ in range(connections)]
    t0 = time.monotonic()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return len(lat) / (time.monotonic() - t0), np.array(lat), errors[0]


def one_replica(rounds: int, checkouts: dict[str, Path], quiet: float | None = None) -> None:
    """One replica of each checkout in turn, ``rounds`` times: plans/s from 16 connections
    (with ``quiet``, each measurement started once the CPUs are that idle)."""
    sys.path.insert(0, str(ROOT / "bench"))
    from bench_bounded import wait_quiet

    rates: dict[str, list[float]] = {name: [] for name in checkouts}
    cwd = os.getcwd()
    for r in range(rounds):
        for name, root in checkouts.items():
            os.chdir(root)  # `python -m exoserve.cli` imports from the working directory first
            note = wait_quiet(quiet)
            proc, url = start_server(env={"PYTHONPATH": str(root)})
            try:
                port = int(url.rsplit(":", 1)[1])
                load(port, 1.0)  # warm-up
                rate, lat, errors = load(port, 5.0)
            finally:
                stop_server(proc)
                os.chdir(cwd)
            rates[name].append(rate)
            print(
                f"round {r + 1} {name:40s} {rate:7.0f} plans/s  median {np.median(lat):6.2f} ms  "
                f"p99 {np.percentile(lat, 99):6.2f} ms  errors {errors}  (load {os.getloadavg()[0]:.2f}"
                f"{'; ' + note if note else ''})",
                flush=True,
            )
    for name, v in rates.items():
        print(f"{name:40s} straight to 1 replica: {', '.join(f'{x:,.0f}' for x in v)} plans/s")


def main() -> None:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--direct-only", action="store_true", help="one replica, no nginx")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--against", default=None, help="another checkout, measured in turn (--direct-only)")
    ap.add_argument(
        "--wait-quiet", type=float, default=None, metavar="FRACTION", help="--direct-only: wait for idle CPUs"
    )
    args = ap.parse_args()
    if args.direct_only:

        def label(root: Path) -> str:
            head = subprocess.run(
                ["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True
            ).stdout.strip()
            dirty = subprocess.run(
                ["git", "status", "--porcelain", "--", "exoserve"], cwd=root, capture_output=True, text=True
            ).stdout.strip()
            return f"{root} ({head}{' + changes' if dirty else ''})"

        checkouts = {label(ROOT): ROOT}
        if args.against:
            other = Path(args.against).resolve()
            checkouts[label(other)] = other
        one_replica(args.rounds, checkouts, args.wait_quiet)
        return
    nginx = nginx_binary()
    if nginx is None:
        sys.exit("nginx is missing: scripts/ensure-nginx")
    replicas = [start_server() for _ in range(2)]
    port = free_port()
    with tempfile.TemporaryDirectory() as tmp:
        conf = nginx_config(Path(tmp), [u.removeprefix("http://") for _, u in replicas], port)
        proc = subprocess.Popen([nginx, "-p", tmp, "-c", str(conf), "-g", "daemon off;"])
        time.sleep(1.0)
        try:
            direct = int(replicas[0][1].rsplit(":", 1)[1])
            load(port, 1.0)
            load(direct, 1.0)  # warm-up
            for name, p in (("through nginx, 2 replicas", port), ("straight to 1 replica", direct)):
                rate, lat, errors = load(p, 5.0)
                print(
                    f"{name:28s} {rate:7.0f} plans/s  median {np.median(lat):6.2f} ms  "
                    f"p99 {np.percentile(lat, 99):6.2f} ms  errors {errors}"
                )
        finally:
            proc.terminate()
            proc.wait(timeout=10)
            for p_, _ in replicas:
                stop_server(p_)


if __name__ == "__main__":
    main()
