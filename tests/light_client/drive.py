"""Run by tests/test_light_client.py inside a fresh venv that has only exoserve-client (and
NumPy): the light client against a live service. Prints one line per check; waits for "go" on
standard input while the test restarts the service."""

import asyncio
import inspect
import json
import sys
import typing

import exoserve_client as ec
import httpx
import numpy as np
from exoserve_client import models

url, contract_path = sys.argv[1], sys.argv[2]
Q = np.array([0.7, 0.26, 0.78, 0.17], dtype=np.float32)  # an array-like of another dtype
BAND = ec.band(np.array([0.35, -0.25, -0.75]), 100)

try:
    import pinocchio  # noqa: F401

    print("pinocchio importable")
except ImportError:
    print("no pinocchio")


def contract_literals() -> list[str]:
    """The client's request and status Literals against the contract's enums."""
    schemas = json.load(open(contract_path))["components"]["schemas"]
    wrong = []
    for name, field, schema in [
        ("Arm", "arm", "PlanRequest"),
        ("Frame", "frame", "PlanRequest"),
        ("Objective", "objective", "PlanRequest"),
        ("StiffnessModel", "stiffness_model", "PlanRequest"),
        ("Status", "status", "PlanResponse"),
    ]:
        if list(typing.get_args(getattr(models, name))) != schemas[schema]["properties"][field]["enum"]:
            wrong.append(name)
    return wrong


def parity() -> list[str]:
    """What Client has that AsyncClient lacks or calls otherwise (the same parameters,
    awaited)."""
    wrong = []
    for name, fn in inspect.getmembers(ec.Client, inspect.isfunction):
        if name.startswith("_") or name == "close":
            continue
        other = getattr(ec.AsyncClient, name, None)
        # the same parameters (the return types differ: Stream and AsyncStream)
        if other is None or inspect.signature(other).parameters != inspect.signature(fn).parameters:
            wrong.append(name)
        elif name != "stream" and not inspect.iscoroutinefunction(other):
            wrong.append(name + " (not awaited)")
    return wrong


print("contract literals", contract_literals() or "ok")
print("parity", parity() or "ok")

with ec.Client(url, timeout=10) as c:
    assert c.health().status == "ok"
    info = c.model()
    joint = info.arms[0].joints[0]
    print("model typed", type(info.arms[0]).__name__, type(joint).__name__, len(joint.actuation_range))
    kin = c.kinematics(Q)
    st = c.stiffness(Q, [200.0] * 4, [200.0] * 4, hand_force=[0.0, 0.0, -5.0])
    print("stiffness", st.status, st.stiffness_model, len(st.joint_stiffness))
    # A status, an enum value and a field from a newer service: a real answer, amended.
    raw = httpx.post(url + "/v1/plan", json=ec.plan_body(Q, BAND), timeout=10).json()
    newer = {**raw, "status": "held_by_a_newer_service", "along": "sideways", "new_field": [1, 2]}
    p_new = ec.Plan.model_validate(newer)
    s_new = ec.StreamPlan.model_validate({**newer, "id": 7})
    h_new = ec.Health.model_validate({**c.health().model_dump(), "status": "degraded"})
    kept = (p_new.status, type(p_new.status).__name__, p_new.along, p_new.new_field)
    print("newer status", *kept, s_new.status, h_new.status)
    p = c.plan(Q, BAND)
    assert p.status == "ok" and len(p.pressure_a) == 4, p
    print("sync plan", p.status)
    try:
        c.plan([9, 9, 9, 9], BAND)
    except ec.InvalidRequest as exc:
        print("invalid", exc.status_code, "actuation range" in exc.detail)
    t = c.plan_trajectory([(Q, BAND)] * 3, fields=["status", "pressure_a"])
    print("trajectory", len(t.points), sorted(t.points[0]))
    full = c.plan_trajectory([(Q, BAND)] * 2)
    print("full trajectory", [type(x).__name__ for x in full.points])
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
        a_info, a_kin, a_st = await asyncio.gather(
            c.model(), c.kinematics(Q), c.stiffness(Q, [200.0] * 4, [200.0] * 4, hand_force=[0.0, 0.0, -5.0])
        )
        same = (a_info == info, a_kin == kin, a_st == st)
        print("async model kinematics stiffness", "same" if all(same) else same)
        async with c.stream() as s:
            print("async stream", (await s.plan(Q, BAND)).status)


asyncio.run(main())
try:
    ec.Client("http://127.0.0.1:9", timeout=2).health()
except ec.Unavailable as exc:
    print("unavailable", exc.status_code)
