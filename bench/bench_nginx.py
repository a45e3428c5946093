"""What two replicas behind nginx carry: plan requests per second from 16 keep-alive
connections, through nginx (deploy/nginx/exoserve.conf) to two `exoserve serve` replicas, and
straight to one replica, in the same run (each for a few seconds).

Run: python bench/bench_nginx.py   (needs Debian's nginx: scripts/ensure-nginx)
"""

from __future__ import annotations

import http.client
import json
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


def main() -> None:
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
