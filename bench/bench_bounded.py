"""Is the command path bounded? The figures of issue 21, in one run, against this run's baselines.

Run: python bench/bench_bounded.py [--n 100000] [--parts 1,2,3,5] [--seconds 20] [--sigterm-runs 5]
                                   [--rounds 1] [--against PATH] [--wait-quiet 0.9]
The full run takes 15-25 minutes (part 2): nohup python bench/bench_bounded.py > bounded.log 2>&1 &
A/B in one session: ``--against /tmp/base`` (another checkout, e.g. ``git worktree add /tmp/base
<commit>``) runs parts 1 and 5 on both, round by round (``--rounds``), so that both see the same
machine; the table then gives each checkout's median over the rounds and their range. On a
shared machine ``--wait-quiet 0.9`` starts each measurement once the CPUs are 90 % idle.

1. Health and stream round trips (median, p99, max) on an idle `exoserve serve` (1 worker), then
   while the worst valid single plan known (WORST, a matrix target with a hand force) is posted
   back to back by another client process. Two placements, as bench/bench_http.py: client and
   server pinned to CPU 0 (the figure; the load client on CPU 1), then placed by the OS. The
   stream is one ordinary band plan per message, one at a time. Requests go on a schedule (50
   health requests and 50 stream messages per second, well within what a loaded server answers),
   each timed from when it was due, so a stall counts for every request it delays. Aim: p99 <= 5
   ms.
2. The slowest of N random valid single plans in this process (Service.plan on
   PlanRequest.model_validate(body), validation included, pinned to one core, the long-lived
   objects frozen out of the cyclic collector's sight as in a lane process): every target kind
   (direction and band along force or motion, band with or without rest_length, matrix,
   min_stiffness with 1-16 directions), both objectives, both models, both arms, both frames,
   with or without hand_force and previous. Prints max, p99.99, p99 and median wall time, the
   deadline in force (EXOSERVE_PLAN_DEADLINE_MS), how many answered timed_out, and the body of
   the plans over the deadline + 2 ms (the aim), planned again. The same calls' CPU time tells a
   busy machine (wall >> CPU) from a slow plan. The bodies come from a seeded generator (--seed).
3. SIGTERM to exit of a real `exoserve serve` (the console script) while WORST is posted back to
   back and a few streams (--streams) plan band targets back to back; against an idle server in
   the same run. Median and max over --sigterm-runs runs, for the main process and for the last
   of its processes to go. Aim: <= 2 s.
4. The figures in one table, with the commit they were measured on.
5. Memory: RSS, PSS and private memory of the server and each of its processes (the lane
   processes name themselves exo-<lane>), after some plans, stream messages and a trajectory.

Bounded: every wait has a limit (a server that does not stop is killed and reported as such).
"""

from __future__ import annotations

import argparse
import collections
import gc
import json
import math
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
from websockets.sync.client import connect

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
from bench_http import PLAN, free_port, start  # noqa: E402
from bench_responsive import line  # noqa: E402  (it also puts the repository on sys.path)
from bench_shutdown import WORST  # noqa: E402  (the issue's worst valid single plan)
from timing import sample  # noqa: E402

from tests.conftest import stop_server  # noqa: E402

AIM_MS = 5.0  # health and stream p99
AIM_OVER_DEADLINE_MS = 2.0  # slowest single plan: at most the deadline plus this
AIM_SIGTERM_S = 2.0
OBJECTIVES = ["min_pressure", "smooth"]

# Posts the body it reads on stdin to /v1/plan back to back, after opening argv[2] streams that
# plan argv[3] back to back; prints "ready <streams answering>", then per request
# "<sent> <done> <HTTP status> <plan status>" (time.monotonic, comparable across processes), or
# "<sent> - error" when the server went away (and stops).
LOAD_CLIENT = """
import signal, sys, threading, time, httpx
from websockets.sync.client import connect
signal.signal(signal.SIGTERM, lambda *a: sys.exit(0))
url, streams, band = sys.argv[1], int(sys.argv[2]), sys.argv[3]
body = sys.stdin.buffer.read()
answered = threading.Semaphore(0)
def stream():
    try:
        with connect(url.replace("http://", "ws://") + "/v1/plan/stream", open_timeout=60) as ws:
            ws.send(band); ws.recv(); answered.release()
            while True:
                ws.send(band); ws.recv()
    except Exception:
        pass
for _ in range(streams):
    threading.Thread(target=stream, daemon=True).start()
up = sum(answered.acquire(timeout=60) for _ in range(streams))
print("ready", up, flush=True)
with httpx.Client(base_url=url, timeout=900) as c:
    while True:
        t0 = time.monotonic()
        try:
            r = c.post("/v1/plan", content=body, headers={"content-type": "application/json"})
        except httpx.HTTPError:
            print(t0, "-", "error", flush=True)
            break
        status = r.json().get("status", "-") if r.status_code == 200 else "-"
        print(t0, time.monotonic(), r.status_code, status, flush=True)
"""


def load_client(url: str, streams: int, pin: list[str]) -> tuple[subprocess.Popen, int]:
    """The LOAD_CLIENT process (its JSON and sockets take no GIL from this one), once its
    streams answer: (process, streams answering)."""
    proc = subprocess.Popen(
        [*pin, sys.executable, "-c", LOAD_CLIENT, url, str(streams), json.dumps(PLAN)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    proc.stdin.write(json.dumps(WORST))
    proc.stdin.close()
    first = proc.stdout.readline().split()
    if not first or first[0] != "ready":
        raise RuntimeError(f"load client did not start: {first}")
    return proc, int(first[1])


def load_requests(proc: subprocess.Popen) -> list[tuple[float, float | None, str]]:
    """Stop the load client; its requests as (sent, done or None, plan status or error)."""
    if proc.poll() is None:
        proc.terminate()
    out = proc.stdout.read()
    proc.wait(timeout=30)
    reqs = []
    for ln in out.splitlines():
        f = ln.split()
        if len(f) == 3 and f[1] == "-":
            reqs.append((float(f[0]), None, "error"))
        elif len(f) == 4:
            reqs.append((float(f[0]), float(f[1]), f[3] if f[2] == "200" else f"HTTP {f[2]}"))
    return reqs


# -- 1. health and stream under the worst plan --------------------------------------------------
def measure(url: str, seconds: float, period: float = 0.02) -> tuple[np.ndarray, np.ndarray, int]:
    """Health and stream round trips [ms] for ``seconds``, alternating as in
    bench_responsive.measure, but on a schedule: a health request every ``period`` s, a stream
    message half a period later. A round trip counts from its send, or from its scheduled time
    when the one before made it late, so that a stall counts once per request a client would
    have sent meanwhile (not as one sample among hundreds). No client timeout below 15 min
    (httpx's default is 5 s; a stalled loop may take longer). Also returns how many requests
    went late (if most do, the schedule is above what the server answers: the figures then
    grow with the run's length)."""
    health, stream = [], []
    late = 0
    ws_url = url.replace("http://", "ws://") + "/v1/plan/stream"
    body = json.dumps(PLAN)
    clock = time.perf_counter

    def start_at(at: float) -> float:
        nonlocal late
        now = clock()
        if now >= at:
            late += 1
            return at  # late: the wait for the one before is this one's too
        time.sleep(at - now)
        return clock()

    with httpx.Client(base_url=url, timeout=900) as c, connect(ws_url, open_timeout=900) as ws:
        c.get("/v1/health")
        ws.send(body)
        ws.recv()
        t0 = clock() + period
        for k in range(int(seconds / period)):
            t = start_at(t0 + k * period)
            c.get("/v1/health")
            health.append((clock() - t) * 1e3)
            t = start_at(t0 + (k + 0.5) * period)
            ws.send(body)
            ws.recv()
            stream.append((clock() - t) * 1e3)
    return np.array(health), np.array(stream), late


def warm(url: str) -> None:
    """Steady state, as bench_responsive: a small trajectory waits for the bulk process the server
    starts on its first one (its model build would land in the idle figures), then a second of
    health and stream requests, not kept."""
    small = {"points": [{"q": PLAN["q"], "target": PLAN["target"]}] * 2}
    assert httpx.post(url + "/v1/plan/trajectory", json=small, timeout=120).status_code == 200
    measure(url, 1.0)


def responsive(seconds: float, pinned: bool) -> dict:
    """Idle, then under WORST back to back; one placement. Returns the figures [ms]."""
    cpus = os.sched_getaffinity(0)
    pin, load_pin = [], []
    if pinned:
        os.sched_setaffinity(0, {0})
        pin = ["taskset", "-c", "0"]
        load_pin = ["taskset", "-c", "1"] if (os.cpu_count() or 1) > 1 else pin
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    proc = start(port, pin)
    load = None
    try:
        warm(url)
        idle_h, idle_s, idle_late = measure(url, seconds)
        load, _ = load_client(url, 0, load_pin)
        time.sleep(0.5)
        busy_h, busy_s, busy_late = measure(url, seconds)
    finally:
        reqs = load_requests(load) if load is not None else []
        t0 = time.perf_counter()
        stop_server(proc)
        stopped = time.perf_counter() - t0
        os.sched_setaffinity(0, cpus)
    done = [b - a for a, b, _ in reqs if b is not None]
    statuses = collections.Counter(s for _, _, s in reqs)
    placement = "client and server pinned to CPU 0" if pinned else "placed by the OS"
    print(f"\n1. Health and stream, {placement} ({load_average()})")
    print("Idle server:")
    print(line("GET /v1/health", idle_h))
    print(line("stream plan round trip", idle_s))
    print(f"  sent late (behind schedule): {idle_late} of {idle_h.size + idle_s.size}")
    print("While the worst valid single plan runs back to back on another connection:")
    print(line("GET /v1/health", busy_h))
    print(line("stream plan round trip", busy_s))
    print(f"  sent late (behind schedule): {busy_late} of {busy_h.size + busy_s.size}")
    worst = (
        f"median {np.median(done) * 1e3:.1f} ms, max {max(done) * 1e3:.1f} ms" if done else "none answered"
    )
    print(f"  the worst plan: {len(done)} answered ({worst}), statuses {dict(statuses)}")
    print(f"  (the server took {stopped:.1f} s to stop afterwards)")
    p99 = lambda a: float(np.percentile(a, 99))  # noqa: E731
    return {
        "health": (p99(idle_h), p99(busy_h), float(busy_h.max())),
        "stream": (p99(idle_s), p99(busy_s), float(busy_s.max())),
        "worst_answered": len(done),
    }


# -- 2. the slowest of N random valid single plans ----------------------------------------------
def _r(x) -> list | float:
    """Rounded to 6 decimals (the bodies print short and read back to the same floats)."""
    return np.round(np.asarray(x, dtype=float), 6).tolist()


def _log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(10 ** rng.uniform(math.log10(lo), math.log10(hi)))


def _stiffness(rng: np.random.Generator, lo: float, hi: float) -> float:
    """A valid scalar stiffness [N/m]: mostly a haptic range, one in five over the whole range."""
    if rng.random() < 0.2:
        return max(lo, round(_log_uniform(rng, lo, hi), 6))
    return round(_log_uniform(rng, 1.0, 1e4), 6)


def _direction(rng: np.random.Generator) -> list:
    """Any non-zero direction: some along an axis, some with a tiny component, any length."""
    d = rng.normal(size=3)
    u = rng.random()
    if u < 0.1:
        d = np.zeros(3)
        d[rng.integers(3)] = rng.choice([-1.0, 1.0])
    elif u < 0.2:
        d[rng.integers(3)] = rng.choice([-1.0, 1.0]) * 10 ** -rng.uniform(7, 300)
    d = d * 10 ** rng.uniform(-2, 2)
    out = _r(d)
    if u >= 0.1 and u < 0.2:  # keep the tiny component (rounding would make it zero)
        i = int(np.argmin(np.abs(d)))
        out[i] = float(d[i])
    return out if any(out) else [1.0, 0.0, 0.0]


def random_body(rng: np.random.Generator, info: dict) -> tuple[str, dict]:
    """(case label, a valid /v1/plan body). ``info``: the service's /v1/model answer."""
    limits = info["limits"]
    lo_k, hi_k = limits["min_target_stiffness"], limits["max_target_stiffness"]
    arm = str(rng.choice(["right", "left"]))
    joints = next(a for a in info["arms"] if a["name"] == arm)["joints"]
    lo, hi = np.array([j["actuation_range"] for j in joints]).T
    q = lo + rng.random(4) * (hi - lo)
    edge = rng.random(4) < 0.05  # some joints at an end of their range (q3 = 0 among them)
    q[edge] = np.where(rng.random(int(edge.sum())) < 0.5, lo[edge], hi[edge])
    q = np.clip(np.round(q, 6), lo, hi)  # an end stays exact: rounded, it can fall outside
    kind = str(rng.choice(["direction", "band", "matrix", "min_stiffness"]))
    label = kind
    if kind == "direction":
        target = {"kind": kind, "direction": _direction(rng), "stiffness": _stiffness(rng, lo_k, hi_k)}
    elif kind == "band":
        anchor = rng.uniform(-1.0, 1.0, 3) * (10.0 if rng.random() < 0.1 else 1.0)
        target = {"kind": kind, "anchor": _r(anchor), "stiffness": _stiffness(rng, lo_k, hi_k)}
        if rng.random() < 0.5:
            target["rest_length"] = round(float(rng.uniform(0.0, 1.5)), 6)
            label += " rest_length"
    elif kind == "matrix":
        rot, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        eig = 10 ** rng.uniform(-2, 5, 3)
        m = rot @ np.diag(eig) @ rot.T
        target = {"kind": kind, "stiffness": _r((m + m.T) / 2)}
    else:
        n = int(rng.integers(1, 17))
        target = {
            "kind": kind,
            "directions": [_direction(rng) for _ in range(n)],
            "stiffness": [_stiffness(rng, lo_k, hi_k) for _ in range(n)],
        }
        label += f" {'1-4' if n <= 4 else '5-16'} dirs"
    motion = False
    if kind in ("direction", "band"):
        along = str(rng.choice(["force", "motion"]))
        target["along"] = along
        label += f" {along}"
        motion = along == "motion"
    body = {
        "arm": arm,
        "frame": str(rng.choice(["robot", "unity"])),
        "q": q.tolist(),
        "target": target,
        # along motion is planned min_pressure only (smooth: a clear 422), so mostly that
        "objective": "min_pressure" if motion and rng.random() < 0.95 else str(rng.choice(OBJECTIVES)),
        "stiffness_model": str(rng.choice(["full", "joints"])),
    }
    if rng.random() < 0.5:
        scale = limits["max_hand_force"] if rng.random() < 0.2 else 30.0
        body["hand_force"] = _r(rng.uniform(-scale, scale, 3))
        label += " +force"
    if rng.random() < 0.5:
        body["previous"] = {"pressure_a": _r(rng.uniform(0, 600, 4))}
        if rng.random() < 0.5:
            body["previous"]["pressure_b"] = _r(rng.uniform(0, 600, 4))
    if body["objective"] == "smooth" and rng.random() < 0.1:
        body["pressure_weight"] = round(_log_uniform(rng, 1e-3, 1e3), 6)
    return f"{label}, {body['objective']}", body


def random_plans(n: int, seed: int) -> dict:
    from exoserve.api.schemas import PlanRequest
    from exoserve.api.service import Service
    from exoserve.api.settings import ServiceSettings
    from exoserve.errors import InputError

    cpus = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {max(cpus)})  # one core, as bench_full_model's figures (taskset)
    settings = ServiceSettings()
    service = Service(settings)
    deadline_ms = getattr(settings, "plan_deadline_ms", None)
    rng = np.random.default_rng(seed)
    outcome: list[str] = []  # per timed plan: its status, "refused" (4xx) or "error" (5xx)
    errors: list[tuple[int, str, dict]] = []
    refusals: collections.Counter[str] = collections.Counter()  # 4xx, by error class
    cpu: list[int] = []  # per call: this thread's CPU time [ns] (wall time beyond it: the load)

    def plan(body: dict) -> str:
        c0 = time.thread_time_ns()
        try:
            answer, _ = service.plan(PlanRequest.model_validate(body))
            return answer["status"]
        except InputError as exc:
            refusals[type(exc).__name__] += 1
            return "refused"
        except Exception as exc:  # a 5xx: pydantic's ValidationError would be a generator bug
            errors.append((len(outcome), f"{type(exc).__name__}: {exc}"[:300], body))
            return "error"
        finally:
            cpu.append(time.thread_time_ns() - c0)

    for _ in range(50):  # warm up on bodies of their own
        plan(random_body(rng, service.model_info)[1])
    errors.clear()
    refusals.clear()
    cpu.clear()
    # As a lane process does after its warm-up (exoserve/api/lane_process.py): the long-lived
    # objects out of the cyclic collector's sight, so that a full collection inside a timed
    # plan is not tens of milliseconds of this script's own objects.
    gc.collect()
    gc.freeze()
    times, labels, t_start = [], [], time.perf_counter()
    chunk = 1000  # bodies made per chunk, out of the timed calls (sample() times each call)
    for start_i in range(0, n, chunk):
        batch = [random_body(rng, service.model_info) for _ in range(min(chunk, n - start_i))]
        labels += [b[0] for b in batch]
        pending = iter([body for _, body in batch])
        times.append(sample(lambda it=pending: outcome.append(plan(next(it))), len(batch), warmup=0))
        if (start_i // chunk) % 10 == 9:
            done = np.concatenate(times)
            print(
                f"  ... {done.size} plans in {time.perf_counter() - t_start:.0f} s, "
                f"slowest so far {done.max() / 1e3:.1f} ms",
                flush=True,
            )
    ms = np.concatenate(times) / 1e3
    cpu_ms = np.array(cpu) / 1e6
    statuses = collections.Counter(outcome)
    planned = np.array([o not in ("refused", "error") for o in outcome])
    planned_ms = ms[planned]
    aim_ms = None if deadline_ms is None else deadline_ms + AIM_OVER_DEADLINE_MS
    print(f"\n2. {n} random valid single plans in-process (seed {seed}), one core ({load_average()})")
    dl = "none (no plan_deadline_ms setting)" if deadline_ms is None else f"{deadline_ms:g} ms"
    print(f"  deadline in force: {dl}")
    print(f"  outcomes: {dict(sorted(statuses.items()))}; refused (4xx) as {dict(refusals.most_common())}")
    for name, a in (("answered plans", planned_ms), ("all, refused included", ms)):
        if a.size:
            print(
                f"  {name:<24} max {a.max():9.2f} ms   p99.99 {np.percentile(a, 99.99):9.2f} ms   "
                f"p99 {np.percentile(a, 99):7.2f} ms   median {np.median(a):6.3f} ms   (n={a.size})"
            )
    print(
        f"  {'CPU time of the same':<24} max {cpu_ms.max():9.2f} ms   p99.99 "
        f"{np.percentile(cpu_ms, 99.99):9.2f} ms   p99 {np.percentile(cpu_ms, 99):7.2f} ms   median "
        f"{np.median(cpu_ms):6.3f} ms   (all; wall time above it is time the core ran other work)"
    )
    print("  by case (answered plans):")
    by_case: dict[str, list[int]] = collections.defaultdict(list)  # objectives together
    for i, lab in enumerate(labels):
        if planned[i]:
            by_case[lab.split(",")[0]].append(i)
    for lab in sorted(by_case, key=lambda k: -ms[by_case[k]].max()):
        a = ms[by_case[lab]]
        tos = sum(outcome[i] == "timed_out" for i in by_case[lab])
        print(
            f"    {lab:<36} n {a.size:6d}   median {np.median(a):7.3f}   p99 {np.percentile(a, 99):8.2f}   "
            f"max {a.max():9.2f} ms   timed_out {tos}"
        )
    keep = set(np.argsort(ms)[::-1][:5].tolist()) | set(np.argsort(cpu_ms)[::-1][:5].tolist())
    if aim_ms is not None:  # over the aim in CPU time first: those would be over on any machine
        keep |= set(np.nonzero(cpu_ms > aim_ms)[0][:20].tolist())
        keep |= set(np.nonzero(ms > aim_ms)[0][: max(0, 30 - len(keep))].tolist())
    bodies = _bodies_at(seed, keep, service.model_info)
    over = over_cpu = None
    if aim_ms is not None:
        over, over_cpu = int((ms > aim_ms).sum()), int((cpu_ms > aim_ms).sum())
        print(
            f"  over the deadline + {AIM_OVER_DEADLINE_MS:g} ms ({aim_ms:g} ms): {over} in wall time, "
            f"{over_cpu} in CPU time"
        )
    n_errors = len(errors)
    print(
        "  the 5 slowest in wall and in CPU time, up to 20 over the aim in CPU time, then others over "
        "it in wall time, up to 30: wall [CPU] time, then planned 5 times again (min / median wall "
        "[min CPU]):"
    )
    for i in sorted(keep, key=lambda i: -ms[i]):
        k = len(cpu)
        again = sample(lambda body=bodies[i]: plan(body), 5, warmup=0) / 1e3
        again_cpu = min(cpu[k:]) / 1e6
        del cpu[k:]
        print(
            f"    {ms[i]:9.2f} [{cpu_ms[i]:7.2f}] ms  {outcome[i]:<13} {labels[i]};  again "
            f"{again.min():.2f} / {np.median(again):.2f} [{again_cpu:.2f}] ms\n      {json.dumps(bodies[i])}"
        )
    del errors[n_errors:]  # the repeats' (the same bodies)
    os.sched_setaffinity(0, cpus)
    if errors:
        print(f"  {len(errors)} 5xx (the first 10):")
        for i, msg, body in errors[:10]:
            print(f"    #{i} {msg}\n      {json.dumps(body)}")
    return {
        "n": n,
        "deadline_ms": deadline_ms,
        "max": float(ms.max()),  # refused requests (422) included: a valid request all the same
        "max_planned": float(planned_ms.max()) if planned_ms.size else float("nan"),
        "max_cpu": float(cpu_ms.max()),
        "p9999": float(np.percentile(planned_ms, 99.99)) if planned_ms.size else float("nan"),
        "p99": float(np.percentile(planned_ms, 99)) if planned_ms.size else float("nan"),
        "median": float(np.median(planned_ms)) if planned_ms.size else float("nan"),
        "timed_out": statuses.get("timed_out", 0),
        "errors": len(errors),
        "refused": statuses.get("refused", 0),
        "over": over,
        "over_cpu": over_cpu,
    }


def _bodies_at(seed: int, indices: set[int], info: dict) -> dict[int, dict]:
    """The bodies of timed plans ``indices``, drawn again from ``seed`` (50 warm-up bodies come
    first)."""
    rng = np.random.default_rng(seed)
    out, last = {}, max(indices, default=-1)
    for i in range(-50, last + 1):
        body = random_body(rng, info)[1]
        if i in indices:
            out[i] = body
    return out


# -- 3. SIGTERM to exit ---------------------------------------------------------------------------
def start_cli(port: int) -> subprocess.Popen:
    """The `exoserve serve` console script on ``port``, once /v1/health answers."""
    exe = Path(sys.executable).with_name("exoserve")
    proc = subprocess.Popen(
        [str(exe), "serve", "--port", str(port), "--no-access-log"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    end = time.monotonic() + 120
    while time.monotonic() < end and proc.poll() is None:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/v1/health", timeout=1).status_code == 200:
                return proc
        except httpx.HTTPError:
            time.sleep(0.1)
    proc.kill()
    raise RuntimeError("exoserve serve did not start")


def descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (the bulk process, workers), from /proc."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        try:
            for task in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{task}/children") as f:
                    kids = [int(x) for x in f.read().split()]
                out += kids
                todo += kids
        except OSError:
            pass
    return out


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def sigterm_once(loaded: bool, streams: int, limit: float) -> dict:
    """One server: SIGTERM (under load, or idle), the seconds until it and its processes exit."""
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    proc = start_cli(port)
    load, up, kids = None, 0, []
    try:
        if loaded:
            load, up = load_client(url, streams, [])
        time.sleep(random.uniform(0.5, 1.0) if loaded else 0.2)
        kids = descendants(proc.pid)
        t_kill = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=limit)
            main_s = time.monotonic() - t_kill
        except subprocess.TimeoutExpired:
            main_s = float("inf")
        while any(alive(k) for k in kids) and time.monotonic() - t_kill < limit + 5:
            time.sleep(0.005)
        all_s = time.monotonic() - t_kill if main_s != float("inf") else float("inf")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        left = [k for k in kids if alive(k)]
        for k in left:  # this run's own processes, by pid
            os.kill(k, signal.SIGKILL)
        reqs = load_requests(load) if load is not None else []
    in_flight = any(a <= t_kill and (b is None or b > t_kill) for a, b, _ in reqs)
    return {
        "main": main_s,
        "all": all_s if not left else float("inf"),
        "in_flight": in_flight,
        "streams": up,
        "left": len(left),
        "rc": proc.returncode,
    }


def sigterm(runs: int, streams: int, limit: float) -> dict:
    rows = {"idle": [], "loaded": []}
    for _ in range(runs):
        for name in rows:
            rows[name].append(sigterm_once(name == "loaded", streams, limit))
    print(f"\n3. SIGTERM to exit, `exoserve serve` (1 worker), {runs} runs each ({load_average()})")
    for name, rs in rows.items():
        main_s = np.array([r["main"] for r in rs])
        all_s = np.array([r["all"] for r in rs])
        what = "idle" if name == "idle" else f"worst plan back to back + {streams} streams"
        print(
            f"  {what:<40} main process: median {np.median(main_s):6.2f} s, max {main_s.max():6.2f} s;"
            f"  all its processes: median {np.median(all_s):6.2f} s, max {all_s.max():6.2f} s"
        )
        if name == "loaded":
            print(
                f"    worst plan in flight at SIGTERM in {sum(r['in_flight'] for r in rs)}/{runs} runs; "
                f"streams answering {[r['streams'] for r in rs]}; exit codes {[r['rc'] for r in rs]}; "
                f"processes left after {limit + 5:g} s (killed): {sum(r['left'] for r in rs)}"
            )
    loaded = rows["loaded"]
    return {
        "idle": float(np.median([r["all"] for r in rows["idle"]])),
        "median": float(np.median([r["all"] for r in loaded])),
        "max": float(max(r["all"] for r in loaded)),
        "main_max": float(max(r["main"] for r in loaded)),
    }


def cpu_idle(sample: float = 3.0) -> float:
    """The machine's idle fraction over ``sample`` seconds (/proc/stat)."""

    def read() -> tuple[int, int]:
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:]]
        return v[3] + v[4], sum(v)

    i0, t0 = read()
    time.sleep(sample)
    i1, t1 = read()
    return (i1 - i0) / max(1, t1 - t0)


def wait_quiet(want: float | None, limit: float = 300.0) -> str:
    """With ``want`` (a fraction), wait until the machine is at least that idle (other work
    skews every latency figure), at most ``limit`` seconds; what was found, for the record."""
    if not want:
        return ""
    end = time.monotonic() + limit
    while True:
        got = cpu_idle()
        if got >= want:
            return f"started at {got:.0%} idle"
        if time.monotonic() > end:
            return f"not {want:.0%} idle within {limit:g} s ({got:.0%}): started anyway"


def load_average() -> str:
    """The machine's load (other work skews every figure here)."""
    return "load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


# -- 5. memory ------------------------------------------------------------------------------------
def _smaps(pid: int) -> tuple[str, dict[str, float]]:
    """(the process's name, its RSS, PSS and private memory [MiB]) from /proc."""
    out = {"Rss": 0.0, "Pss": 0.0, "Private": 0.0}
    with open(f"/proc/{pid}/smaps_rollup") as f:
        for ln in f:
            k, _, rest = ln.partition(":")
            if k in ("Rss", "Pss"):
                out[k] = int(rest.split()[0]) / 1024
            elif k in ("Private_Clean", "Private_Dirty"):
                out["Private"] += int(rest.split()[0]) / 1024
    with open(f"/proc/{pid}/comm") as f:
        name = f.read().strip()
    with open(f"/proc/{pid}/cmdline") as f:
        cmdline = f.read()
    if name.startswith("exo-"):  # a lane or bulk process names itself (forked, it keeps the cmdline)
        name = f"{name.removeprefix('exo-')} (lane or bulk process)"
    elif "multiprocessing.forkserver" in cmdline:
        name = "the lanes' fork server"
    elif "multiprocessing.resource_tracker" in cmdline:
        name = "multiprocessing's resource tracker"
    elif "spawn_main" in cmdline:
        name = "a spawned process (bulk, before it was named)"
    return name, out


def memory(checkout: str) -> None:
    """The server's processes after some of every kind of work: what each costs."""
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    proc = start(port, [])
    try:
        warm(url)
        with httpx.Client(base_url=url, timeout=120) as c:
            for _ in range(500):
                c.post("/v1/plan", json=PLAN)
            c.post("/v1/plan", json=WORST)
            c.post("/v1/plan/trajectory", json={"points": [PLAN] * 1000})
        with connect(url.replace("http://", "ws://") + "/v1/plan/stream", open_timeout=120) as ws:
            for _ in range(500):
                ws.send(json.dumps(PLAN))
                ws.recv()
        rows = []
        for pid in [proc.pid, *descendants(proc.pid)]:
            try:
                rows.append((pid, *_smaps(pid)))
            except OSError:
                pass
    finally:
        stop_server(proc)
    print(f"\n5. Memory of `exoserve serve` (1 worker) and its processes, {checkout} ({load_average()})")
    print("| process | RSS | PSS | private |")
    print("|---|---|---|---|")
    total = {"Rss": 0.0, "Pss": 0.0, "Private": 0.0}
    for pid, name, m in rows:
        what = "the worker" if pid == proc.pid else name
        print(f"| {what} | {m['Rss']:.0f} MiB | {m['Pss']:.0f} MiB | {m['Private']:.0f} MiB |")
        for k in total:
            total[k] += m[k]
    print(
        f"| all {len(rows)} (the RSS counts shared pages once per process; PSS shares them out) | "
        f"{total['Rss']:.0f} MiB | **{total['Pss']:.0f} MiB** | {total['Private']:.0f} MiB |"
    )


# -- 4. the table ---------------------------------------------------------------------------------
def commit(root: Path = ROOT) -> str:
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True)
    dirty = subprocess.run(
        ["git", "status", "--porcelain", "--", "exoserve"], cwd=root, capture_output=True, text=True
    ).stdout.splitlines()
    return head.stdout.strip() + (f" + {len(dirty)} uncommitted file(s) in exoserve/" if dirty else "")


def table(figs: dict, at: str) -> None:
    print(f"\n4. Figures, measured on {at} ({load_average()} at the end)")
    print("| figure | idle (same run) | measured | aim | met |")
    print("|---|---|---|---|---|")

    def ok(v: float, aim: float) -> str:
        return "yes" if v <= aim else "**no**"

    for (checkout, key), rounds in figs.get("responsive", {}).items():
        label = "pinned to CPU 0" if key == "pinned" else "placed by the OS"
        who = f" ({checkout})" if len({c for c, _ in figs["responsive"]}) > 1 else ""
        for what in ("health", "stream"):
            idle = [r[what][0] for r in rounds]
            busy = [r[what][1] for r in rounds]
            mx = max(r[what][2] for r in rounds)
            name = "`/v1/health`" if what == "health" else "stream round trip"
            if len(rounds) == 1:
                idle_s, busy_s = f"{idle[0]:.2f} ms", f"{busy[0]:.2f} ms ({busy[0] / idle[0]:.1f}x idle; "
            else:
                idle_s = f"{np.median(idle):.2f} ms ({min(idle):.2f}-{max(idle):.2f})"
                busy_s = f"median {np.median(busy):.2f} ms ({min(busy):.2f}-{max(busy):.2f}; "
            print(
                f"| {name} p99 under the worst plan, {label}{who} | {idle_s} | {busy_s}max "
                f"{mx:.1f} ms; {len(rounds)} round(s)) | <= {AIM_MS:g} ms | "
                f"{ok(float(np.median(busy)), AIM_MS)} |"
            )
    r = figs.get("random")
    if r is not None:
        dl = r["deadline_ms"]
        aim = f"<= {dl + AIM_OVER_DEADLINE_MS:g} ms" if dl is not None else "deadline + 2 ms"
        met = ok(r["max"], dl + AIM_OVER_DEADLINE_MS) if dl is not None else "**no** (no deadline)"
        print(
            f"| slowest of {r['n']:,} random valid single plans (deadline "
            f"{'none' if dl is None else f'{dl:g} ms'}) | - | max {r['max']:.2f} ms (plans only "
            f"{r['max_planned']:.2f}; CPU time {r['max_cpu']:.2f}), p99.99 {r['p9999']:.2f}, p99 "
            f"{r['p99']:.2f}, median {r['median']:.3f} ms; over the aim {r['over']} (CPU time "
            f"{r['over_cpu']}); timed_out {r['timed_out']}, refused {r['refused']}, 5xx {r['errors']} "
            f"| {aim} | {met} |"
        )
    s = figs.get("sigterm")
    if s is not None:
        print(
            f"| SIGTERM to exit during the worst plan | {s['idle']:.2f} s | median {s['median']:.2f} s, "
            f"max {s['max']:.2f} s | <= {AIM_SIGTERM_S:g} s | {ok(s['max'], AIM_SIGTERM_S)} |"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--parts",
        default="1,2,3,5",
        help="which figures: 1 health/stream, 2 random plans, 3 SIGTERM, 5 memory",
    )
    ap.add_argument("--seconds", type=float, default=20.0, help="part 1: seconds per measurement")
    ap.add_argument("--rounds", type=int, default=1, help="part 1: rounds (each checkout in turn)")
    ap.add_argument(
        "--against",
        default=None,
        help="another checkout (a baseline worktree): parts 1 and 5 run on it too, interleaved",
    )
    ap.add_argument(
        "--wait-quiet",
        type=float,
        default=None,
        metavar="FRACTION",
        help="part 1: before each measurement wait (up to 5 min) until the CPUs are this idle",
    )
    ap.add_argument("--n", type=int, default=100_000, help="part 2: random plans")
    ap.add_argument("--seed", type=int, default=21, help="part 2: the generator's seed")
    ap.add_argument("--sigterm-runs", type=int, default=5)
    ap.add_argument("--streams", type=int, default=4, help="part 3: streams open during the worst plan")
    ap.add_argument("--sigterm-limit", type=float, default=300.0, help="part 3: seconds before a kill")
    args = ap.parse_args()
    parts = {int(p) for p in args.parts.split(",")}
    # Every server this script starts runs this checkout's exoserve (the venv's editable install
    # may point at another one), or the --against one's: PYTHONPATH comes before the editable
    # finder.
    checkouts = {commit(ROOT): ROOT}
    if args.against:
        other = Path(args.against).resolve()
        checkouts[commit(other)] = other
    base_path = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), base_path]))
    os.chdir(ROOT)
    # As bench_responsive: the websockets client's reader-thread hand-off, not the server, would
    # otherwise put 5-10 ms into the client's p99.
    sys.setswitchinterval(0.001)
    signal.signal(signal.SIGTERM, lambda *a: sys.exit(143))  # stop the servers started (finally)
    at = " against ".join(checkouts)
    print(f"bench_bounded on {at}, {os.cpu_count()} CPUs; {load_average()}", flush=True)
    figs: dict = {}

    def on(checkout: Path) -> None:
        """The servers started next run this checkout (``python -m`` puts the working
        directory first on their path, then PYTHONPATH)."""
        os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [str(checkout), base_path]))
        os.chdir(checkout)

    if 1 in parts:
        placements = ["pinned"] if (os.cpu_count() or 1) > 1 and shutil.which("taskset") else []
        placements.append("os")
        figs["responsive"] = {}
        for r in range(args.rounds):
            for name, checkout in checkouts.items():
                on(checkout)
                for key in placements:
                    quiet = wait_quiet(args.wait_quiet)
                    if len(checkouts) > 1 or args.rounds > 1 or quiet:
                        print(f"\n[round {r + 1} of {args.rounds}: {name}; {quiet}]", flush=True)
                    got = responsive(args.seconds, key == "pinned")
                    figs["responsive"].setdefault((name, key), []).append(got)
        on(ROOT)
    if 2 in parts:
        figs["random"] = random_plans(args.n, args.seed)
    if 3 in parts:
        figs["sigterm"] = sigterm(args.sigterm_runs, args.streams, args.sigterm_limit)
    table(figs, at)
    if 5 in parts:
        for name, checkout in checkouts.items():
            on(checkout)
            memory(name)
        on(ROOT)


if __name__ == "__main__":
    main()
