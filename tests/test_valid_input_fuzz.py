"""No 5xx on valid input (issue 21, item 4): 64,500 random valid plan requests, 0 exceptions.

tests/test_planner_fuzz.py draws library inputs with Hypothesis (300 examples); this test draws
what the HTTP contract accepts (tests/valid_requests.py: every target kind, both objectives,
models, arms and frames, with and without hand_force and previous, deadline_ms, the edge cases
clients send) in numbers that meet a 1-in-10,000 event: 30,000 matrix plans, 15,000 each of
direction and band, 1,500 each of the slow kinds (smooth from a previous point, min_stiffness,
along motion). Each request is planned in-process as POST /v1/plan plans it (Service.plan);
the direction and band points that plan go again in trajectories (Service.trajectory_job,
slice by slice, the batch paths). Every answer is a correct plan (a status of the contract,
finite JSON that validates as PlanResponse, pressures in the supply range, torque balanced
unless infeasible, stable unless unstable or infeasible, an "ok" that meets its target by the
forward model) or an InputError with a message (a 422). Anything else would be a 500 or a
wrong answer, and fails the test naming the kind and index and printing the body.

The service has the tests' generous deadline (tests/conftest.py), so that no answer depends on
the machine's load; timed_out answers come from the deadline_ms that some requests carry. The
work runs on two worker processes (CI has 2 cores). No assertion on time.
A last part sends a few hundred such requests to a real server and asserts no 5xx.
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import json
import multiprocessing
import os

import httpx
import pytest

from exoserve.api.schemas import PlanResponse
from exoserve.planning import plans
from tests.conftest import GENEROUS_DEADLINE_MS, GENEROUS_SECONDS
from tests.valid_requests import (
    KINDS,
    Failure,
    Space,
    make_body,
    plan_one,
    plan_trajectory,
    reproducer,
    trajectory_body,
)

# Plans per kind: a 1-in-10,000 event is met with probability 1 - exp(-n / 10,000) (matrix:
# 95 %; direction and band: 78 % each, 95 % for one of the two, which share their solvers;
# the slow kinds: 1 in 1,000 at 78 %). CPU: ~4 ms a matrix plan (full model), ~2 direction or
# band, ~10 the slow kinds: about 240 s in all, two minutes on two cores.
COUNTS = {
    "matrix": 30_000,
    "direction": 15_000,
    "band": 15_000,
    "smooth": 1_500,  # direction and band, objective smooth from a previous point
    "min_stiffness": 1_500,
    "motion": 1_500,
}
CHUNK = 5_000  # plans per test (one test id per chunk: a failure names its kind and range)
SHOWN = 5  # failures printed in full per chunk
# Direction and band bodies that planned go again as points of trajectories (the batch paths
# of POST /v1/plan/trajectory): TRAJECTORY_POINTS per piece of work, in trajectories of
# TRAJECTORY_LENGTH points of one arm and frame, objective and model in turn (smooth from a
# random point to the next is the slow case: one in four).
TRAJECTORY_KINDS = ("direction", "band")
TRAJECTORY_LENGTH = 20
TRAJECTORY_POINTS = 60
TRAJECTORY_KINDS_OF = (
    ("min_pressure", "full"),
    ("min_pressure", "joints"),
    ("min_pressure", "full"),
    ("smooth", "full"),
    ("min_pressure", "joints"),
    ("min_pressure", "full"),
    ("min_pressure", "joints"),
    ("smooth", "joints"),
)
WORKERS = max(1, min(2, os.cpu_count() or 1))
assert set(COUNTS) == set(KINDS)

_space: Space | None = None


def _service():
    """The service as `exoserve serve` builds it, with the tests' generous plan deadline (so that
    no answer depends on the machine's load; the requests' own deadline_ms, drawn now and then,
    stop some plans early: the timed_out answers are checked too)."""
    from exoserve.api.service import Service
    from exoserve.api.settings import ServiceSettings

    return Service(
        ServiceSettings(plan_deadline_ms=GENEROUS_DEADLINE_MS, max_request_seconds=GENEROUS_SECONDS)
    )


def _init() -> None:
    global _space
    _space = Space(_service())


def _run(kind: str, start: int, stop: int) -> tuple[collections.Counter, list[str], int]:
    """Plan bodies start..stop-1 of ``kind``: (outcomes, the first failures in full, how many).
    Direction and band bodies that planned are also sent again as trajectories' points."""
    assert _space is not None
    outcomes: collections.Counter = collections.Counter()
    shown: list[str] = []
    failed = 0
    planned: dict[tuple, list[dict]] = collections.defaultdict(list)  # by (arm, frame)
    for i in range(start, stop):
        body = make_body(_space, kind, i)
        try:
            outcome = plan_one(_space, body)
        except Failure as exc:
            failed += 1
            outcomes["FAILED"] += 1
            if len(shown) < SHOWN:
                shown.append(reproducer(kind, i, body, str(exc)))
            continue
        outcomes[outcome] += 1
        if outcome.startswith("plan ") and kind in TRAJECTORY_KINDS:
            planned[(body.get("arm", "right"), body.get("frame", "robot"))].append(body)
    if kind in TRAJECTORY_KINDS:
        left = TRAJECTORY_POINTS
        n = start // TRAJECTORY_LENGTH  # (each piece starts elsewhere in the cycle)
        for bodies in planned.values():
            for a in range(0, len(bodies) - TRAJECTORY_LENGTH + 1, TRAJECTORY_LENGTH):
                if left < TRAJECTORY_LENGTH:
                    break
                objective, model = TRAJECTORY_KINDS_OF[n % len(TRAJECTORY_KINDS_OF)]
                timed = (n // len(TRAJECTORY_KINDS_OF)) % 2 == 1  # every other cycle: points with t
                traj = trajectory_body(bodies[a : a + TRAJECTORY_LENGTH], objective, model, timed)
                n += 1
                left -= TRAJECTORY_LENGTH
                try:
                    outcomes[plan_trajectory(_space, traj)] += 1
                except Failure as exc:
                    failed += 1
                    outcomes["FAILED trajectory"] += 1
                    if len(shown) < SHOWN:
                        what = f"trajectory of bodies {start}..{stop - 1}: {exc}"
                        shown.append(f"{kind}: {what}\ntrajectory body:\n{json.dumps(traj)}")
    return outcomes, shown, failed


@pytest.fixture(scope="module")
def pool():
    ctx = multiprocessing.get_context("spawn")  # nothing of pytest's process is inherited
    with cf.ProcessPoolExecutor(WORKERS, mp_context=ctx, initializer=_init) as ex:
        yield ex


def _chunks():
    for kind, n in COUNTS.items():
        for start in range(0, n, CHUNK):
            stop = min(start + CHUNK, n)
            yield pytest.param(kind, start, stop, id=f"{kind}-{start}-{stop}")


@pytest.mark.parametrize(("kind", "start", "stop"), list(_chunks()))
def test_valid_requests_plan_or_are_refused_clearly(pool, kind, start, stop):
    step = -(-(stop - start) // (4 * WORKERS))  # small pieces: both workers stay busy
    futures = [pool.submit(_run, kind, a, min(a + step, stop)) for a in range(start, stop, step)]
    outcomes: collections.Counter = collections.Counter()
    shown: list[str] = []
    failed = 0
    for f in futures:
        o, s, n = f.result()
        outcomes.update(o)
        shown += s
        failed += n
    summary = ", ".join(f"{k}: {v}" for k, v in sorted(outcomes.items()))
    assert failed == 0, (
        f"{failed} of {stop - start} valid {kind} requests failed (would be HTTP 500 or a wrong "
        f"answer); outcomes: {summary}\n\n" + "\n\n".join(shown[:SHOWN])
    )
    # The fuzz must exercise the planner, not only its refusals, and check "ok" answers.
    planned = sum(v for k, v in outcomes.items() if k.startswith("plan "))
    if kind in TRAJECTORY_KINDS:
        assert sum(v for k, v in outcomes.items() if k.startswith("trajectory ")) > 0, summary
    assert planned >= 0.6 * (stop - start), summary
    assert outcomes["plan ok"] > 0, summary


def test_the_requests_cover_the_contract():
    """Every combination the issue names is drawn (kind x objective x model x arm x hand_force
    x previous), and the edge cases are: q at a bound and at 0, tiny and zero components."""
    space = Space(_service())
    seen: set = set()
    edges: collections.Counter = collections.Counter()
    for kind in KINDS:
        for i in range(1500):
            b = make_body(space, kind, i)
            objective = b.get("objective", "min_pressure")
            model = b.get("stiffness_model", "full")
            arm = b.get("arm", "right")
            seen.add((kind, objective, model, arm, "hand_force" in b, "previous" in b))
            q, lohi = b["q"], space.ranges[arm]
            edges["q at a bound"] += any(x in (lo, hi) for x, (lo, hi) in zip(q, lohi, strict=True))
            edges["q3 = 0"] += q[2] == 0.0
            edges["q = 0"] += all(x == 0.0 for x in q)
            t = b["target"]
            vecs = t.get("directions") or ([t["direction"]] if "direction" in t else [])
            edges["tiny component"] += any(0 < abs(x) < 1e-100 for v in vecs for x in v)
            edges["zero component"] += any(x == 0.0 for v in vecs for x in v)
            edges["rest_length"] += "rest_length" in t
            edges["force at the limit"] += any(abs(x) == space.max_force for x in b.get("hand_force", []))
            edges["unity frame"] += b.get("frame") == "unity"
    motion_smooth = {s for s in seen if s[0] == "motion" and s[1] == "smooth"}
    expected = {
        (k, o, m, a, f, p)
        for k in KINDS
        for o in ("min_pressure", "smooth")
        for m in ("full", "joints")
        for a in ("right", "left")
        for f in (False, True)
        for p in (False, True)
        if not (k == "motion" and o == "smooth")  # refused (422): drawn rarely, not in every cell
        and not (k == "smooth" and (o, p) != ("smooth", True))  # (that kind is only this)
    }
    assert not expected - seen, sorted(expected - seen)
    assert motion_smooth  # the refusal is drawn too
    for name, n in edges.items():
        assert n >= 20, (name, n)


# -- over HTTP: a real server ------------------------------------------------------------------
HTTP_PER_KIND = 60
HTTP_OFFSET = 10_000_000  # bodies the in-process part does not draw


def test_valid_requests_over_http_get_no_5xx(server):
    space = Space(_service())  # (the server's settings: the hand positions of band anchors)
    bad = []
    codes: collections.Counter = collections.Counter()
    with httpx.Client(base_url=server, timeout=120) as http:
        for kind in KINDS:
            for i in range(HTTP_OFFSET, HTTP_OFFSET + HTTP_PER_KIND):
                body = make_body(space, kind, i)
                r = http.post("/v1/plan", json=body)
                codes[r.status_code] += 1
                try:
                    answer = r.json()
                except ValueError:
                    bad.append(reproducer(kind, i, body, f"HTTP {r.status_code}, not JSON: {r.text[:200]}"))
                    continue
                if r.status_code >= 500:
                    bad.append(reproducer(kind, i, body, f"HTTP {r.status_code}: {answer}"))
                elif r.status_code == 200:
                    try:
                        PlanResponse.model_validate(answer)
                        assert answer["status"] in plans.STATUSES
                    except Exception as exc:  # noqa: BLE001
                        bad.append(reproducer(kind, i, body, f"HTTP 200 breaking the contract: {exc}"))
                elif r.status_code != 422 or not answer.get("detail"):
                    bad.append(reproducer(kind, i, body, f"HTTP {r.status_code}: {answer}"))
    assert not bad, f"{len(bad)} of {sum(codes.values())} ({dict(codes)}):\n\n" + "\n\n".join(bad[:SHOWN])
    assert codes[200] >= 0.6 * sum(codes.values()), dict(codes)
