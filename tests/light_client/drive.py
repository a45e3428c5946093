"""Run by tests/test_light_client.py inside a fresh venv that has only exoserve-client (and
NumPy): the light client against a live service. Prints one line per check; waits for "go" on
standard input while the test restarts the service."""

import asyncio
import sys

import exoserve_client as ec
import numpy as np

url = sys.argv[1]
Q = np.array([0.7, 0.26, 0.78, 0.17], dtype=np.float32)  # an array-like of another dtype
BAND = ec.band(np.array([0.35, -0.25, -0.75]), 100)

try:
    import pinocchio  # noqa: F401

    print("pinocchio importable")
except ImportError:
    print("no pinocchio")

with ec.Client(url, timeout=10) as c:
    assert c.health().status == "ok"
    p = c.plan(Q, BAND)
    assert p.status == "ok" and len(p.pressure_a) == 4, p
    print("sync plan", p.status)
    try:
        c.plan([9, 9, 9, 9], BAND)
    except ec.InvalidRequest as exc:
        print("invalid", exc.status_code, "actuation range" in exc.detail)
    t = c.plan_trajectory([(Q, BAND)] * 3, fields=["status", "pressure_a"])
    print("trajectory", len(t.points), sorted(t.points[0]))
    stream = c.stream(max_retries=8)
    with stream as s:
        print("stream", s.plan(Q, BAND).status)
        print("restart please", flush=True)
        sys.stdin.readline()  # the test restarts the service on the same port
        print("stream again", s.plan(Q, BAND).status, "reconnects", s.reconnects)
        # a message over the service's message limit is closed with 1009: no retry helps
        huge = ec.min_stiffness([[1.0, 0.0, 0.0]] * 4000, [10.0] * 4000)
        try:
            s.plan(Q, huge)
        except ec.TooLarge as exc:
            print("too large", exc.status_code, "reconnects", s.reconnects)
        print("after too large", s.plan(Q, BAND).status)


async def main() -> None:
    async with ec.AsyncClient(url) as c:
        plans = await asyncio.gather(*(c.plan(Q, BAND) for _ in range(4)))
        print("async plans", {p.status for p in plans})
        async with c.stream() as s:
            print("async stream", (await s.plan(Q, BAND)).status)


asyncio.run(main())
try:
    ec.Client("http://127.0.0.1:9", timeout=2).health()
except ec.Unavailable as exc:
    print("unavailable", exc.status_code)
