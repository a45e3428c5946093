"""A plan cut short has one meaning: ``timed_out``, never a jump (docs/api.md, docs/model.md §6d).

Plans are cut deterministically by a work budget (``Deadline.after_checks(n)``: n deadline
checks pass, the next one stops the plan), so nothing here depends on the machine's speed; the
real-server tests use a deadline_ms far below one check's reserve, which cuts every plan that
checks at all. No test asserts a duration.
"""

from __future__ import annotations

import json
import os

import httpx
import numpy as np
import pytest
from websockets.sync.client import connect

from exoserve.api import schemas
from exoserve.api.service import Service, to_previous
from exoserve.api.settings import ServiceSettings
from exoserve.deadline import Deadline
from exoserve.errors import InputError
from exoserve.model.config import load_config
from exoserve.planning.plans import Previous
from exoserve.planning.targets import BandTarget
from tests.conftest import GENEROUS_DEADLINE_MS, REPRO, start_server, stop_server
from tests.valid_requests import KINDS, Space, draw_pressures, make_body

CFG = load_config(None)
MAX_RATE = CFG.valves.max_rate  # kPa/s ([valves] max_rate of the packaged parameter file)
FRAME_S = 1.0 / CFG.controller.frame_rate  # s, one frame at [controller] frame_rate
FRAME_STEP = MAX_RATE * FRAME_S  # kPa: how far a bundle moves in one frame
TOL = 1e-9  # kPa
P_MAX = CFG.pressure.max_kpa


@pytest.fixture(scope="module")
def svc() -> Service:
    return Service(ServiceSettings(access_log=False, plan_deadline_ms=GENEROUS_DEADLINE_MS))


@pytest.fixture(scope="module")
def space(svc) -> Space:
    return Space(svc)


def step(answer, previous: Previous) -> tuple[float, float]:
    """The largest change of bundle a's and of bundle b's pressure from ``previous`` [kPa]
    (b: 0 where previous has none)."""
    da = float(np.abs(np.asarray(answer.pressure_a) - previous.pressure_a).max())
    if previous.pressure_b is None:
        return da, 0.0
    return da, float(np.abs(np.asarray(answer.pressure_b) - previous.pressure_b).max())


def _pressures(answer: dict) -> Previous:
    """A JSON answer's pressures [kPa]."""
    return Previous(np.array(answer["pressure_a"]), np.array(answer["pressure_b"]))


def checks_needed(plan) -> int:
    """The least work budget (deadline checks) with which ``plan(deadline)`` is not cut."""
    low, high = 0, 1
    while plan(Deadline.after_checks(high)).status == "timed_out":
        low, high = high, 2 * high
        assert high < 1 << 20, "the plan never finishes"
    while low < high:  # the least n in [low, high] that is not cut
        mid = (low + high) // 2
        if plan(Deadline.after_checks(mid)).status == "timed_out":
            low = mid + 1
        else:
            high = mid
    return low


# -- the deadline's budget --------------------------------------------------------------------------
def test_a_work_budget_lets_n_checks_pass_and_stops_at_the_next():
    from exoserve import deadline

    with deadline.within(Deadline.after_checks(3)) as d:
        for _ in range(3):
            deadline.check()
        assert d.expired() and d.remaining() < 0
        with pytest.raises(deadline.TimedOut):
            deadline.check()
    fresh = Deadline.after_checks(5)
    assert not fresh.expired() and fresh.seconds == float("inf")
    fresh.cancel()
    assert fresh.expired()
    with pytest.raises(ValueError):
        Deadline.after_checks(-1)


# -- item 1: one meaning -----------------------------------------------------------------------------
def test_the_reproducer_is_timed_out_at_every_cut(svc):
    """At every work budget from 0 to what the full plan needs, the answer is timed_out (never
    the clamp's infeasible), within one frame of previous, and names the joint it cannot hold;
    with the full budget it is the uncut plan."""
    req = schemas.PlanRequest.model_validate(REPRO)
    previous = to_previous(req.previous)
    _, uncut = svc.plan(req, deadline=Deadline(None))
    assert uncut.status == "infeasible" and uncut.infeasible_joints == ("r_shoulder_flexion",)
    need = checks_needed(lambda d: svc.plan(req, deadline=d)[1])
    assert need > 0
    for n in range(need):
        answer, res = svc.plan(req, deadline=Deadline.after_checks(n))
        assert res.status == answer["status"] == "timed_out", (n, res.status, res.message)
        assert max(step(res, previous)) <= FRAME_STEP + TOL, n
        assert "work budget" in res.message and "previous command" in res.message
        short = np.abs(res.torque_command - res.joint_torque)
        if short.max() > 1e-7:  # what is not held is said and named
            assert "torque left unbalanced" in res.message and res.infeasible_joints, n
    _, full = svc.plan(req, deadline=Deadline.after_checks(need))
    assert full.status == "infeasible"
    np.testing.assert_allclose(full.pressure_a, uncut.pressure_a, atol=1e-9)


def test_a_rate_limited_plan_cut_short_stays_timed_out(svc):
    """The rate limit's plan cut short (its first or its capped solve) is timed_out, within the
    reach of t's dt (not one frame's)."""
    req = schemas.PlanRequest.model_validate({k: v for k, v in REPRO.items() if k != "previous"})
    previous = to_previous(schemas.PlanRequest.model_validate(REPRO).previous)
    dt = 0.004
    plan = lambda d: svc.plan(req, deadline=d, since=(previous, dt))[1]  # noqa: E731
    need = checks_needed(plan)
    for n in range(need):
        res = plan(Deadline.after_checks(n))
        assert res.status == "timed_out", (n, res.status, res.message)
        assert max(step(res, previous)) <= MAX_RATE * dt + TOL
    assert plan(Deadline.after_checks(need)).status == "rate_limited"


# -- item 2: never a jump ----------------------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS)
def test_cut_answers_stay_within_one_frame_of_previous(svc, space, kind):
    """Random valid requests with a previous (both bundles, or only pressure_a, or t's dt) cut by
    tiny budgets: every timed_out answer is within the valves' reach of the previous command."""
    rng = np.random.default_rng(28)
    cut = 0
    for i in range(200):
        body = make_body(space, kind, i)
        body.pop("deadline_ms", None)
        prev = body.get("previous") or {"pressure_a": draw_pressures(rng, space)}
        mode = i % 3  # 0: both bundles, 1: pressure_a only, 2: t's dt
        if mode != 1 and "pressure_b" not in prev:
            prev["pressure_b"] = draw_pressures(rng, space)
        if mode == 1:
            prev.pop("pressure_b", None)
        body["previous"] = prev
        req = schemas.PlanRequest.model_validate(body)
        previous = to_previous(req.previous)
        since, reach = None, FRAME_STEP
        if mode == 2:
            dt = float(rng.uniform(0.001, 0.05))
            since, reach = (previous, dt), MAX_RATE * dt
        try:
            _, res = svc.plan(req, deadline=Deadline.after_checks(int(rng.integers(0, 6))), since=since)
        except InputError:  # a refused body (e.g. a band pulling too hard) plans nothing
            continue
        if res.status != "timed_out":
            continue
        cut += 1
        da, db = step(res, previous)
        assert da <= reach + TOL and db <= reach + TOL, (i, da, db, res.message)
        assert np.all(np.isfinite(res.pressure_a)) and np.all(np.isfinite(res.pressure_b))
        assert (res.cartesian_compliance is not None) == ("stable: false" not in res.message)
    assert cut >= 15, f"only {cut} plans were cut: the test would mean nothing"


def _least_stable_by_scan(lo, hi, h, margin, n=4001):
    """Independent of the library: the least lambda on a grid of [0, 1] with
    diag(lo + lambda (hi - lo)) + H - margin I positive definite (eigenvalues), or None."""
    for lam in np.linspace(0.0, 1.0, n):
        if np.linalg.eigvalsh(np.diag(lo + lam * (hi - lo)) + h)[0] > margin:
            return lam
    return None


@pytest.mark.parametrize("kind", ("direction", "band", "matrix", "min_stiffness"))
def test_with_no_previous_the_answer_is_the_least_pressure_holding_plan(svc, space, kind):
    """With no previous command, the answer holds the torque command at the least pressure on
    the segment from each joint's softest toward its stiffest that keeps the margin (checked by
    an eigenvalue scan of the segment and a brute-force search of the box's softest corner),
    never the stiffest plan."""
    margin = space.margin
    checked = bound = 0  # bound: where the margin raises the softest plan
    for i in range(60):
        body = make_body(space, kind, i)
        for key in ("previous", "deadline_ms"):
            body.pop(key, None)
        body["stiffness_model"] = "full"
        req = schemas.PlanRequest.model_validate(body)
        try:
            answer, res = svc.plan_fallback(req, None, None)
        except InputError:
            continue
        assert res.status == answer["status"] == "timed_out" and "did not answer" in res.message
        if res.infeasible_joints:
            continue  # a pinned joint's box is one point: nothing to choose
        lo, hi, kq = res.stiffness_min, res.stiffness_max, res.joint_stiffness
        h = res.joint_space_stiffness - np.diag(kq)  # H: K less the muscles' part
        np.testing.assert_allclose(res.joint_torque, res.torque_command, atol=1e-7)  # held
        lam = _least_stable_by_scan(lo, hi, h, margin)
        if lam is None:  # nothing in the box keeps the margin: not this test's case
            continue
        checked += 1
        grid = 1.0 / 4000
        want_lo, want_hi = lo + max(lam - grid, 0.0) * (hi - lo), lo + lam * (hi - lo)
        assert np.all(kq >= want_lo - 1e-7 * (1 + hi)) and np.all(kq <= want_hi + 1e-7 * (1 + hi)), i
        assert res.min_eigenvalue >= margin - 1e-9
        if lam == 0.0:  # the box's softest corner keeps the margin: the least pressure in it
            np.testing.assert_allclose(kq, lo, rtol=1e-9)
        else:
            bound += 1
        if not np.allclose(lo, hi):
            assert not np.allclose(kq, hi), "the stiffest plan"
    assert checked >= 20, checked


def test_fallback_with_a_previous_command_moves_one_frame(svc):
    """Service.plan_fallback takes previous and since as Service.plan does: one frame from
    previous (a stream's last answer) or t's dt from since's pressures; the request's previous
    first; only pressure_a: bundle a only."""
    body = {k: v for k, v in REPRO.items() if k != "previous"}
    req = schemas.PlanRequest.model_validate(body)
    far = Previous(np.full(4, 590.0), np.full(4, 5.0))
    _, res = svc.plan_fallback(req, far, None)
    assert res.status == "timed_out" and max(step(res, far)) <= FRAME_STEP + TOL
    assert max(step(res, far)) > FRAME_STEP - 1e-6  # it moves: the goal is far
    _, res = svc.plan_fallback(req, None, (far, 0.002))
    assert max(step(res, far)) <= MAX_RATE * 0.002 + TOL
    own = schemas.PlanRequest.model_validate(REPRO)
    _, res = svc.plan_fallback(own, far, None)
    assert max(step(res, to_previous(own.previous))) <= FRAME_STEP + TOL
    only_a = Previous(np.full(4, 590.0))
    _, res = svc.plan_fallback(req, only_a, None)
    assert step(res, only_a)[0] <= FRAME_STEP + TOL


@pytest.mark.parametrize("objective", ("min_pressure", "smooth"))
def test_a_trajectory_cut_point_by_point_moves_one_frame_a_point(svc, objective):
    """Every point of a trajectory cut at its own deadline (passed) stays within one frame of
    the point before (the first: of previous) while the poses jump. (Direction and band
    trajectories plan in batches without per-point checks; the valid-input fuzz checks their
    points planned alone.)"""
    from exoserve.planning.plans import TrajectoryPoint
    from exoserve.planning.targets import MatrixTarget

    planner = svc.planners["right"]
    poses = [np.array([0.7, 0.26, 0.78, 0.17]), np.array([0.2, 1.2, 1.4, -0.3])]
    target = MatrixTarget(np.diag([150.0, 200.0, 250.0]))
    points = [TrajectoryPoint(poses[(i // 4) % 2], target) for i in range(16)]
    first = Previous(np.full(4, 300.0), np.full(4, 300.0))
    out = planner.plan_trajectory(points, objective, first, "full", deadline=-1.0)
    cut = 0
    for i, res in enumerate(out):
        before = first if i == 0 else Previous(out[i - 1].pressure_a, out[i - 1].pressure_b)
        if res.status == "timed_out":
            cut += 1
            assert max(step(res, before)) <= FRAME_STEP + TOL, (i, step(res, before))
    assert cut >= 8, [r.status for r in out]


# -- a chain of cut plans ------------------------------------------------------------------------------
def _chain(planner, target, q, budget, frames):
    """Smooth plans from previous all 0 kPa (the Unity package's old default), each cut by
    ``budget`` checks and planned from the answer before: the answers."""
    prev = Previous(np.zeros(4), np.zeros(4))
    out = []
    for _ in range(frames):
        res = planner.plan(q, target, None, "smooth", prev, deadline=Deadline.after_checks(budget))
        assert max(step(res, prev)) <= FRAME_STEP + TOL or res.status != "timed_out"
        out.append(res)
        if res.status != "timed_out":
            break
        prev = Previous(res.pressure_a, res.pressure_b)
    return out


CHAIN_Q = np.array([0.7, 0.26, 0.78, 0.17])
CHAIN_BAND = BandTarget([0.35, -0.25, -0.75], 100.0)


def test_a_chain_of_cut_plans_settles_within_the_valves_travel(svc):
    """Each cut answer is within one frame of the one before, and the chain stops moving within
    the frames the valves need to cross the supply range (it never oscillates)."""
    planner = svc.planners["right"]
    travel = int(np.ceil(P_MAX / FRAME_STEP)) + 2
    answers = _chain(planner, CHAIN_BAND, CHAIN_Q, 10, 3 * travel)
    last = answers[-1]
    if last.status == "timed_out":
        settled = [
            i
            for i in range(len(answers))
            if all(max(step(a, Previous(last.pressure_a, last.pressure_b))) < 1e-9 for a in answers[i:])
        ]
        assert settled and settled[0] <= travel, settled[:1]


def test_a_chain_of_cut_smooth_plans_from_0_kpa_reaches_the_plan(svc):
    """The smooth solve starts at the least-pressure plan and a cut one carries its best stable
    iterate: the chain moves toward the plan and reaches it (the whole plan takes 13 checks
    here, 23 links of 10; ~200 checks before issue 28 item 5, and the chain never settled)."""
    planner = svc.planners["right"]
    answers = _chain(planner, CHAIN_BAND, CHAIN_Q, 10, 60)
    uncut = planner.plan(CHAIN_Q, CHAIN_BAND, None, "smooth", Previous(np.zeros(4), np.zeros(4)))
    last = answers[-1]
    assert last.status != "timed_out" or np.allclose(last.pressure_a, uncut.pressure_a, atol=1e-3)


# -- through a real server ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def live():
    port = os.environ.get("PARTIAL_TEST_PORT")
    proc, url = start_server(port=int(port) if port else None)
    yield url
    stop_server(proc)


def test_the_reproducer_over_http_is_timed_out_when_cut(live):
    full = httpx.post(live + "/v1/plan", json=REPRO, timeout=60).json()
    assert full["status"] == "infeasible", full
    prev = Previous(np.array(REPRO["previous"]["pressure_a"]), np.array(REPRO["previous"]["pressure_b"]))
    for ms in (0.001, 0.5, 1, 2, 5):
        r = httpx.post(live + "/v1/plan", json={**REPRO, "deadline_ms": ms}, timeout=60)
        assert r.status_code == 200, r.text
        a = r.json()
        if a["status"] == "infeasible":  # it finished: the full plan's answer
            np.testing.assert_allclose(a["pressure_a"], full["pressure_a"], atol=1e-9)
            continue
        assert a["status"] == "timed_out", (ms, a["status"], a["message"])
        assert max(step(_pressures(a), prev)) <= FRAME_STEP + 1e-6
        assert a["infeasible_joints"], a  # the joints it cannot hold are still named


def test_a_min_pressure_stream_with_a_tiny_deadline_never_steps_more_than_a_frame(live):
    """Consecutive min_pressure answers on one stream, every one cut (deadline_ms far below the
    answer's reserve), the target alternating soft and stiff: each moves no bundle more than one
    frame from the answer before (the stream keeps it for every objective now), though the pose
    jumps every 5 frames; the first, with
    no answer before it, is the least-pressure holding plan, not the stiffest."""
    ws_url = live.replace("http://", "ws://") + "/v1/plan/stream"
    anchor = [0.35, -0.25, -0.75]
    answers = []
    with connect(ws_url, open_timeout=60) as ws:
        for i in range(40):
            k = 40.0 if (i // 5) % 2 == 0 else 110.0
            q = [0.7, 0.26, 0.78, 0.17] if (i // 5) % 2 == 0 else [0.2, 1.2, 1.4, -0.3]  # a far pose
            msg = {"id": i, "q": q, "target": {"kind": "band", "anchor": anchor, "stiffness": k}}
            ws.send(json.dumps({**msg, "objective": "min_pressure", "deadline_ms": 0.001}))
            answers.append(json.loads(ws.recv(timeout=60)))
    statuses = [a.get("status") for a in answers]
    assert statuses.count("timed_out") >= 30, statuses  # (a plan that needs no solve finishes)
    for before, after in zip(answers, answers[1:], strict=False):
        if after["status"] != "timed_out":
            continue
        prev = Previous(np.array(before["pressure_a"]), np.array(before["pressure_b"]))
        assert max(step(_pressures(after), prev)) <= FRAME_STEP + 1e-6
    jumps = [a for a in answers if "not yet reached" in a["message"]]
    assert jumps, "no answer was held back by the reach: the test would mean nothing"
    # the first has no previous: the least-pressure holding plan, not the stiffest (600 kPa)
    assert max(max(answers[0]["pressure_a"]), max(answers[0]["pressure_b"])) < P_MAX
