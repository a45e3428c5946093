"""Does the live viewer slow the hot path? Plan and stream round trips against two real
servers started side by side in one run, one with `--viewer` and one without, measured in
alternating rounds (so that the machine's drift hits both alike).

Run: python bench/bench_viewer.py  (prints medians, p99 and the ratios with / without)
"""

from __future__ import annotations

import http.client
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from websockets.sync.client import connect

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_http import free_port  # noqa: E402
from bench_http import start as start_server  # noqa: E402
from timing import row, summary  # noqa: E402

PLAN = json.dumps(
    {
        "q": [0.7, 0.26, 0.78, 0.17],
        "target": {"kind": "band", "anchor": [0.35, -0.25, -0.75], "stiffness": 100.0},
    }
)


def start(*extra: str) -> tuple[subprocess.Popen, int]:
    """`exoserve serve` on a free port (bench_http's starter), healthy: (process, port)."""
    port = free_port()
    return start_server(port, [], list(extra)), port


def round_trips(port: int, n: int) -> tuple[list[float], list[float]]:
    """n plan requests and n stream messages [s], one after the other."""
    conn = http.client.HTTPConnection("127.0.0.1", port)
    headers = {"Content-Type": "application/json"}
    plan, stream = [], []
    with connect(f"ws://127.0.0.1:{port}/v1/plan/stream") as ws:
        for _ in range(n):
            t0 = time.perf_counter()
            conn.request("POST", "/v1/plan", PLAN, headers)
            r = conn.getresponse()
            r.read()
            t1 = time.perf_counter()
            ws.send(PLAN)
            ws.recv()
            t2 = time.perf_counter()
            plan.append(t1 - t0)
            stream.append(t2 - t1)
    conn.close()
    return plan, stream


def watch(port: int):
    """A page watching the viewer (Debian's chromium, headless), or None without one."""
    import shutil

    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.options import Options
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        return None
    if not (shutil.which("chromium") and shutil.which("chromedriver")):
        return None
    options = Options()
    for arg in (
        "--headless=new",
        "--no-sandbox",
        "--disable-dev-shm-usage",
        "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader",
    ):
        options.add_argument(arg)
    options.binary_location = shutil.which("chromium")
    driver = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=options)
    driver.get(f"http://127.0.0.1:{port}")
    time.sleep(5)
    return driver


def _wait_page(port: int) -> None:
    for _ in range(600):
        try:
            c = http.client.HTTPConnection("127.0.0.1", port, timeout=1)
            c.request("GET", "/")
            if c.getresponse().status == 200:
                return
        except OSError:
            time.sleep(0.1)
    raise RuntimeError("the viewer did not start")


def main() -> None:
    sys.setswitchinterval(0.001)  # the client's own thread hand-offs (see bench_responsive.py)
    viewer_port = free_port()
    with_viewer, port_v = start("--viewer", "--viewer-port", str(viewer_port))
    _wait_page(viewer_port)
    driver = watch(viewer_port)  # so that the viewer draws, as it does when a lab watches
    without, port_0 = start()
    try:
        res = {"with": ([], []), "without": ([], [])}
        round_trips(port_v, 200)
        round_trips(port_0, 200)  # warm-up
        for _ in range(8):
            for name, port in (("with", port_v), ("without", port_0)):
                p, s = round_trips(port, 500)
                res[name][0].extend(p)
                res[name][1].extend(s)
        watching = "one page watching in chromium" if driver is not None else "NO page watching (no chromium)"
        print(f"Live viewer attached (serve --viewer, {watching}) vs detached, alternating rounds, one run:")
        for i, what in enumerate(("POST /v1/plan", "stream round trip")):
            a = np.array(res["with"][i]) * 1e6  # us
            b = np.array(res["without"][i]) * 1e6
            print("  " + row(f"{what}, viewer attached", a))
            print("  " + row(f"{what}, no viewer", b))
            ratio = summary(a)["median_us"] / summary(b)["median_us"]
            p99 = summary(a)["p99_us"] / summary(b)["p99_us"]
            print(f"  {what}: attached / detached median {ratio:.2f}, p99 {p99:.2f}")
    finally:
        if driver is not None:
            driver.quit()
        for proc in (with_viewer, without):
            proc.terminate()
            proc.wait(timeout=15)


if __name__ == "__main__":
    main()
