"""Answers against their deadline on a machine whose cores are all busy (issue 28, item 4).

Starts one CPU hog per core (a busy-loop Python process at nice 0), a real `exoserve serve`
with the default deadline (``plan_deadline_ms``) and margin (``deadline_margin_ms``), then for
``--seconds``:

* ``--streams`` WebSocket streams send frames at ``--rate`` Hz with ``t`` (the client's clock),
  objective ``smooth``, a band target while the hand swings (J1 +-0.3 rad at 0.5 Hz);
* ``--plans`` clients post single plans back to back, each with ``previous`` = its last answer:
  the issue's reproducer (a smooth matrix plan with a hand force), the worst valid plan known
  and band plans, in turn.

It prints, at the server (its ``exoserve_plan_answer_lateness_seconds`` histogram and
``..._max_seconds`` gauge, per route: the answer handed to the connection minus the deadline)
and at the client (the answer received minus the request's send time plus its deadline):
p50, p99 and max, and the share of answers later than deadline + 5 ms; how many answers the
worker gave itself (the lane late); and the largest step of a bundle from the previous command:
every stream frame against ``valve_max_rate * dt`` (its ``t``), every ``timed_out`` single plan
against one frame of the valves (``valve_max_rate / frame_rate``) from its ``previous``.

    python bench/bench_deadline_load.py [--seconds 20] [--streams 2] [--plans 2] [--rate 90]
        [--hogs N (default: one per core)] [--port 18310]

Server-side percentiles come from the histogram's buckets (interpolated within one bucket;
0.5 ms wide around the deadline), the max is exact. ``--renice N`` adds N to the nice value of
every thread of the server's processes once they run (an experiment: what ``Nice=`` in a
systemd unit gives).

On Linux with autogroups (``/proc/sys/kernel/sched_autogroup_enabled``: one scheduling group
per session), work in other sessions shares the CPU with this bench group by group, whatever
its nice value. To measure the hogs alone on a machine that runs other work, run the bench in a
session of its own with a raised group priority (as root)::

    setsid -w sh -c 'echo -10 > /proc/self/autogroup; exec python bench/bench_deadline_load.py'
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np
from prometheus_client.parser import text_string_to_metric_families
from websockets.sync.client import connect

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.conftest import REPRO, WORST, start_server, stop_server  # noqa: E402

ANCHOR = [0.35, -0.25, -0.75]


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far [s] (Linux)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def hog() -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def defaults() -> dict:
    from exoserve.api.settings import ServiceSettings

    f = ServiceSettings.model_fields
    return {
        "EXOSERVE_PLAN_DEADLINE_MS": str(f["plan_deadline_ms"].default),
        "EXOSERVE_DEADLINE_MARGIN_MS": str(f["deadline_margin_ms"].default),
        "EXOSERVE_MAX_REQUEST_SECONDS": str(f["max_request_seconds"].default),
    }


def step(answer: dict, prev: dict) -> float:
    return max(
        float(np.max(np.abs(np.subtract(answer["pressure_a"], prev["pressure_a"])))),
        float(np.max(np.abs(np.subtract(answer["pressure_b"], prev["pressure_b"])))),
    )


class Record:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.late: dict[str, list[float]] = {"plan": [], "stream": []}  # client: answer - deadline [s]
        self.statuses: dict[str, dict[str, int]] = {"plan": {}, "stream": {}}
        self.steps: dict[str, list[tuple[float, float]]] = {"plan": [], "stream": []}  # (step, reach)
        self.errors: list[str] = []

    def add(self, route: str, late: float, status: str, stepped: tuple[float, float] | None) -> None:
        with self.lock:
            self.late[route].append(late)
            self.statuses[route][status] = self.statuses[route].get(status, 0) + 1
            if stepped is not None:
                self.steps[route].append(stepped)


def streamer(
    url: str, rec: Record, stop: threading.Event, rate: float, deadline: float, max_rate: float
) -> None:
    period = 1.0 / rate
    with connect(url.replace("http", "ws") + "/v1/plan/stream", open_timeout=60) as ws:
        t0 = time.perf_counter()
        last = None
        i = 0
        while not stop.is_set():
            t = time.perf_counter() - t0
            q = [0.7 + 0.3 * math.sin(2 * math.pi * 0.5 * t), 0.26, 0.78, 0.17]
            msg = {"q": q, "target": {"kind": "band", "anchor": ANCHOR, "stiffness": 100.0}}
            msg.update(objective="smooth", id=i, t=t)
            sent = time.perf_counter()
            ws.send(json.dumps(msg))
            answer = json.loads(ws.recv(timeout=60))
            got = time.perf_counter()
            if "error" in answer:
                rec.errors.append(str(answer)[:200])
            else:
                stepped = None if last is None else (step(answer, last[0]), max_rate * (t - last[1]))
                rec.add("stream", got - sent - deadline, answer["status"], stepped)
                last = (answer, t)
            i += 1
            wait = t0 + (i * period) - time.perf_counter()
            if wait > 0:
                time.sleep(wait)


def planner(url: str, rec: Record, stop: threading.Event, deadline: float, reach: float, k: int) -> None:
    bodies = [
        REPRO,
        {**WORST},
        {"q": [0.7, 0.26, 0.78, 0.17], "target": {"kind": "band", "anchor": ANCHOR, "stiffness": 100.0}},
    ]
    previous = {b.get("arm", "right"): REPRO["previous"] for b in bodies}
    with httpx.Client(base_url=url, timeout=60) as c:
        i = k
        while not stop.is_set():
            body = dict(bodies[i % len(bodies)])
            arm = body.get("arm", "right")
            body["previous"] = previous[arm]
            sent = time.perf_counter()
            r = c.post("/v1/plan", json=body)
            got = time.perf_counter()
            i += 1
            if r.status_code != 200:
                rec.errors.append(f"{r.status_code} {json.dumps(body)} {r.text[:200]}")
                continue
            answer = r.json()
            stepped = (step(answer, body["previous"]), reach) if answer["status"] == "timed_out" else None
            rec.add("plan", got - sent - deadline, answer["status"], stepped)
            previous[arm] = {"pressure_a": answer["pressure_a"], "pressure_b": answer["pressure_b"]}


def server_lateness(url: str) -> dict[str, dict]:
    """Per route: histogram buckets {le: count}, count, and the max gauge [s]."""
    out: dict[str, dict] = {}
    text = httpx.get(url + "/metrics", timeout=60).text
    for fam in text_string_to_metric_families(text):
        if fam.name == "exoserve_plan_answer_lateness_seconds":
            for s in fam.samples:  # summed over who answered (lane, worker); each also apart
                route = s.labels.get("route")
                for key in (route, f"{route}/{s.labels.get('by')}"):
                    d = out.setdefault(key, {"buckets": {}, "count": 0.0, "max": None})
                    if s.name.endswith("_bucket"):
                        le = float(s.labels["le"])
                        d["buckets"][le] = d["buckets"].get(le, 0.0) + s.value
                    elif s.name.endswith("_count"):
                        d["count"] += s.value
        if fam.name == "exoserve_plan_answer_lateness_max_seconds":
            for s in fam.samples:
                out.setdefault(s.labels.get("route"), {"buckets": {}, "count": 0.0, "max": None})["max"] = (
                    s.value
                )
        if fam.name == "exoserve_plan_fallbacks":
            for s in fam.samples:
                if s.name.endswith("_total"):
                    out.setdefault(s.labels.get("route"), {"buckets": {}, "count": 0.0, "max": None})[
                        "fallbacks"
                    ] = s.value
    return out


def realtime_state(url: str) -> str:
    """The server's event loop policy and why (exoserve_realtime_loop_state_info), or that it
    reports none (a server from before the realtime_loop setting)."""
    text = httpx.get(url + "/metrics", timeout=60).text
    for fam in text_string_to_metric_families(text):
        if fam.name in ("exoserve_realtime_loop_state", "exoserve_realtime_loop_state_info"):
            for s in fam.samples:
                return f"{s.labels.get('policy')} ({s.labels.get('reason')})"
    return "not reported (normal policy)"


def quantile(buckets: dict[float, float], count: float, q: float) -> float:
    """The q-quantile from cumulative buckets, interpolated linearly within its bucket [s]."""
    want = q * count
    prev_le, prev_n = -math.inf, 0.0
    for le in sorted(buckets):
        n = buckets[le]
        if n >= want:
            if not math.isfinite(prev_le):
                return le
            if not math.isfinite(le):
                return prev_le
            frac = (want - prev_n) / max(n - prev_n, 1e-12)
            return prev_le + frac * (le - prev_le)
        prev_le, prev_n = le, n
    return prev_le


def capped(route: dict, buckets: dict[float, float], count: float, q: float) -> float:
    """:func:`quantile`, no later than the latest answer since the server started (the max
    gauge; a quantile interpolated within a wide bucket can overshoot it) [s]."""
    x = quantile(buckets, count, q)
    top = route.get("max")
    return x if top is None else min(x, top)


def ms(x: float | None) -> str:
    return "n/a" if x is None else f"{x * 1e3:+.2f} ms"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--streams", type=int, default=2)
    ap.add_argument("--plans", type=int, default=2)
    ap.add_argument("--rate", type=float, default=90.0, help="frames per second per stream")
    ap.add_argument("--hogs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--port", type=int, default=18310)
    ap.add_argument(
        "--renice",
        type=int,
        default=None,
        help="(experiment) add this to the nice of every thread of the server's processes",
    )
    ap.add_argument(
        "--realtime-loop",
        choices=("when_permitted", "off"),
        default=None,
        help="the server's realtime_loop setting (default: the server's default)",
    )
    args = ap.parse_args()
    env = defaults()
    if args.realtime_loop is not None:
        env["EXOSERVE_REALTIME_LOOP"] = args.realtime_loop
    proc, url = start_server(env=env, port=args.port)
    if args.renice is not None:  # every thread of the server's processes, lanes included
        from tests.api.lane_procs import children

        todo, tree = [proc.pid], []
        while todo:
            pid = todo.pop()
            tree.append(pid)
            todo += children(pid)
        for pid in tree:
            for tid in os.listdir(f"/proc/{pid}/task"):
                now = os.getpriority(os.PRIO_PROCESS, int(tid))
                os.setpriority(os.PRIO_PROCESS, int(tid), now + args.renice)
    hogs: list[subprocess.Popen] = []
    try:
        model = httpx.get(url + "/v1/model", timeout=60).json()
        limits, actuator = model["limits"], model["actuator"]
        deadline = limits["plan_deadline_ms"] * 1e-3
        from exoserve.model.config import load_config

        frame_rate = load_config().controller.frame_rate
        max_rate = actuator["valve_max_rate"]
        reach = max_rate / frame_rate
        hogs = [hog() for _ in range(args.hogs)]
        time.sleep(1.0)  # the hogs have the cores
        before = server_lateness(url)
        loop_policy = realtime_state(url)
        cpu0, wall0 = cpu_seconds(proc.pid), time.perf_counter()
        rec = Record()
        stop = threading.Event()
        threads = [
            threading.Thread(
                target=streamer, args=(url, rec, stop, args.rate, deadline, max_rate), daemon=True
            )
            for _ in range(args.streams)
        ]
        threads += [
            threading.Thread(target=planner, args=(url, rec, stop, deadline, reach, k), daemon=True)
            for k in range(args.plans)
        ]
        for t in threads:
            t.start()
        time.sleep(args.seconds)
        stop.set()
        for t in threads:
            t.join(timeout=120)
        worker_cpu = (cpu_seconds(proc.pid) - cpu0) / (time.perf_counter() - wall0)
        after = server_lateness(url)
    finally:
        for h in hogs:
            h.send_signal(signal.SIGKILL)
            h.wait()
        stop_server(proc)
    print(
        f"{args.hogs} CPU hog(s) at nice 0 on {os.cpu_count()} core(s); deadline {deadline * 1e3:g} ms, "
        f"margin {limits['deadline_margin_ms']:g} ms; {args.streams} stream(s) at {args.rate:g} Hz with t, "
        f"{args.plans} single-plan client(s) with previous; {args.seconds:g} s; the worker used "
        f"{worker_cpu:.0%} of a core; load average {Path('/proc/loadavg').read_text().split()[0]}; "
        f"the event loop: {loop_policy}"
    )
    for route in ("stream", "plan"):
        a, b = after.get(route, {}), before.get(route, {})
        count = a.get("count", 0.0) - b.get("count", 0.0)
        buckets = {le: n - b.get("buckets", {}).get(le, 0.0) for le, n in a.get("buckets", {}).items()}
        over = count - buckets.get(0.005, 0.0)
        fb = a.get("fallbacks", 0.0) - b.get("fallbacks", 0.0)
        late = np.array(rec.late[route]) if rec.late[route] else np.array([math.nan])
        print(f"{route}: {int(count)} answers ({rec.statuses[route]}), {int(fb)} by the worker (lane late)")
        if count:
            print(
                f"  at the server: answer - deadline p50 {ms(capped(a, buckets, count, 0.5))}, "
                f"p99 {ms(capped(a, buckets, count, 0.99))}, max {ms(a.get('max'))} (since start); "
                f"later than deadline + 5 ms: {over / count:.2%} ({int(over)})"
            )
            for by in ("lane", "worker"):
                a2, b2 = after.get(f"{route}/{by}", {}), before.get(f"{route}/{by}", {})
                n = a2.get("count", 0.0) - b2.get("count", 0.0)
                if n:
                    bk = {
                        le: v - b2.get("buckets", {}).get(le, 0.0) for le, v in a2.get("buckets", {}).items()
                    }
                    print(
                        f"    answered by the {by}: {int(n)}, p50 {ms(capped(a, bk, n, 0.5))}, "
                        f"p99 {ms(capped(a, bk, n, 0.99))}, later than deadline + 5 ms: "
                        f"{(n - bk.get(0.005, 0.0)) / n:.2%}"
                    )
        print(
            f"  at the client: answer - deadline p50 {ms(float(np.percentile(late, 50)))}, "
            f"p99 {ms(float(np.percentile(late, 99)))}, max {ms(float(np.max(late)))}; "
            f"later than deadline + 5 ms: {float(np.mean(late > 0.005)):.2%}"
        )
        steps = rec.steps[route]
        if steps:
            worst = max(steps, key=lambda s: s[0] - s[1])
            bad = sum(s > r + 1e-6 for s, r in steps)
            what = "frames (every answer, t)" if route == "stream" else "timed_out answers (previous)"
            print(
                f"  largest step of a bundle over {len(steps)} {what}: {max(s for s, _ in steps):.2f} kPa; "
                f"beyond one frame's reach: {bad} (worst {worst[0]:.2f} kPa against {worst[1]:.2f} kPa)"
            )
    if rec.errors:
        print(f"errors: {len(rec.errors)}, e.g. {rec.errors[:3]}")


if __name__ == "__main__":
    main()
