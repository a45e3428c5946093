"""The gap in a stream's answers when the lanes' fork server dies, and when lanes die after it.

Starts a real `exoserve serve`, a stream sending frames at ``--rate`` Hz, then per run:

1. SIGKILL to the lanes' fork server: the stream's longest wait for an answer around it, the
   errors it got, and how long the worker took to start a new fork server;
2. once the new fork server's service is warm (``--settle`` s), SIGKILL to every lane process:
   the longest wait for an ``ok`` answer (the lanes are forked from the new fork server), and
   the 503 answers meanwhile.

Only this server's processes are signalled (found through /proc by parent). The figures belong
in a closing note, not in a test (tests/api/test_lane_lifetime.py checks the events).

    python bench/bench_lane_lifetime.py [--runs 3] [--rate 90] [--settle 6] [--port 18320]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import sys
import threading
import time
from pathlib import Path

from websockets.sync.client import connect

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.api.lane_procs import fork_server, lanes  # noqa: E402
from tests.conftest import start_server, stop_server  # noqa: E402

BAND = {
    "q": [0.7, 0.26, 0.78, 0.17],
    "target": {"kind": "band", "anchor": [0.35, -0.25, -0.75], "stiffness": 100.0},
}


class Frames:
    """A stream sending frames at ``rate`` Hz: (received time [s, perf_counter], ok?)."""

    def __init__(self, url: str, rate: float) -> None:
        self.answers: list[tuple[float, bool, str]] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, args=(url, rate), daemon=True)
        self.thread.start()

    def _run(self, url: str, rate: float) -> None:
        with connect(url.replace("http", "ws") + "/v1/plan/stream", open_timeout=60) as ws:
            t0 = time.perf_counter()
            i = 0
            while not self.stop.is_set():
                ws.send(json.dumps(BAND))
                a = json.loads(ws.recv(timeout=60))
                self.answers.append(
                    (time.perf_counter(), a.get("status") == "ok", str(a.get("status_code", "")))
                )
                i += 1
                wait = t0 + i / rate - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)

    def gap_after(self, t: float) -> tuple[float, int]:
        """The longest time between two ok answers around and after ``t`` [s], and the
        answers that were not ok after ``t``."""
        oks = [r for r, ok, _ in self.answers if ok]
        before = [r for r in oks if r <= t]
        after = [r for r in oks if r > t]
        seq = ([before[-1]] if before else [t]) + after
        gap = max((b - a for a, b in zip(seq, seq[1:], strict=False)), default=float("nan"))
        return gap, sum(1 for r, ok, _ in self.answers if r > t and not ok)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--rate", type=float, default=90.0)
    ap.add_argument("--settle", type=float, default=6.0, help="seconds for a new fork server to warm up")
    ap.add_argument("--port", type=int, default=18320)
    args = ap.parse_args()
    proc, url = start_server(port=args.port)
    fs_gaps, fs_bad, fs_new, lane_gaps, lane_bad = [], [], [], [], []
    try:
        frames = Frames(url, args.rate)
        time.sleep(1.0)
        for run in range(args.runs):
            old = fork_server(proc.pid)
            assert old is not None
            old_lanes = lanes(old)
            t = time.perf_counter()
            os.kill(old, signal.SIGKILL)
            while (new := fork_server(proc.pid)) in (None, old):
                time.sleep(0.002)
            fs_new.append(time.perf_counter() - t)
            time.sleep(args.settle)
            gap, bad = frames.gap_after(t)
            fs_gaps.append(gap)
            fs_bad.append(bad)
            t = time.perf_counter()
            for pid in old_lanes.values():
                os.kill(pid, signal.SIGKILL)
            time.sleep(args.settle)
            gap, bad = frames.gap_after(t)
            lane_gaps.append(gap)
            lane_bad.append(bad)
            print(
                f"run {run + 1}: fork server killed: new one after {fs_new[-1] * 1e3:.0f} ms, longest wait "
                f"for an ok frame {fs_gaps[-1] * 1e3:.0f} ms, {fs_bad[-1]} not ok; then every lane "
                f"killed: longest wait {lane_gaps[-1] * 1e3:.0f} ms, {lane_bad[-1]} answered 503 "
                f"(new lanes: {sorted(lanes(new))})",
                flush=True,
            )
        frames.stop.set()
        frames.thread.join(timeout=60)
    finally:
        stop_server(proc)
    print(
        f"over {args.runs} runs at {args.rate:g} Hz: a dead fork server: median longest wait "
        f"{statistics.median(fs_gaps) * 1e3:.0f} ms (max {max(fs_gaps) * 1e3:.0f}), "
        f"{sum(fs_bad)} frames not ok, "
        f"a new fork server after a median {statistics.median(fs_new) * 1e3:.0f} ms; every lane dead "
        f"after it: median longest wait {statistics.median(lane_gaps) * 1e3:.0f} ms "
        f"(max {max(lane_gaps) * 1e3:.0f}), {sum(lane_bad)} frames answered 503"
    )


if __name__ == "__main__":
    main()
