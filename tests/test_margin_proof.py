"""Smooth's least change stops its starts where a proof says the margin fallback answers anyway
(issue 28: the doomed solve was the largest part of the margin class's slowest smooth plans).

* the proof (:func:`least_change.no_cheaper_with_margin`) never claims what a plan that keeps
  the margin contradicts, over random non-convex problems;
* where it fires the least change's verdict is the one of all its starts;
* direction:10365 of bench/bench_plan_cpu.py: it fires after the first of 17 starts and the
  answer is the fallback's, bit for bit the answer with the proof off;
* band:2233: a best that breaks the margin at the first start, but a later start finds a
  cheaper plan that keeps it: the proof does not fire, and the answer is that plan.
"""

from __future__ import annotations

import numpy as np
import pytest

from exoserve.planning import least_change
from exoserve.planning.planner import Planner
from exoserve.stiffness.exoskeleton import Exoskeleton
from exoserve.stiffness.joint_space import is_stable
from tests.test_solver_starts import _non_convex_problems

MARGIN = 0.2  # [N m/rad], the parameter file's

# direction:10365 and band:2233 of bench/bench_plan_cpu.py
_FIRES = {
    "arm": "left",
    "frame": "unity",
    "q": [1.1100885403214984, 0.9838382083085085, 0.350512, 0.3307345597902049],
    "target": {"kind": "direction", "direction": [-1.2758281886484968, 0.0, 0.0], "stiffness": 2.752606},
    "objective": "smooth",
    "stiffness_model": "full",
    "hand_force": [-0.0, 3.793204, 17.107815],
    "previous": {
        "pressure_a": [199.677912, 0.0, 488.068624, 392.357116],
        "pressure_b": [146.0696488115918, 600.0, 110.97567148899854, 496.61853423393154],
    },
}
_HOLDS_OFF = {
    "arm": "right",
    "frame": "unity",
    "q": [0.557276, 1.5452032592270974, 0.0, 1.070690952297132],
    "target": {
        "kind": "band",
        "anchor": [0.6933277280082896, -0.2754550132538942, 0.17193528116091789],
        "stiffness": 1.0,
    },
    "objective": "smooth",
    "stiffness_model": "full",
    "hand_force": [3.8362041289317257, -8.791585166749934, 5.43128171334621],
    "previous": {"pressure_a": [535.8068935276643, 295.7571795744242, 233.1138063610083, 257.3916425243174]},
}
_FALLBACK = "smooth: no plan closer to the previous point keeps the stability margin"


@pytest.fixture(scope="module")
def full():
    return Planner(Exoskeleton.default().arm("right"))


@pytest.fixture(scope="module")
def service():
    from exoserve.api.service import Service
    from exoserve.api.settings import ServiceSettings

    return Service(ServiceSettings(access_log=False, plan_deadline_ms=60_000))


def test_the_proof_never_claims_what_a_plan_that_keeps_the_margin_contradicts(full):
    """Over random non-convex smooth problems (far previous pressures, hand forces), every
    local optimum that a start converges to and that keeps the margin is a plan on phi = b
    with the margin: the proof, asked whether any such plan is cheaper than a value just above
    its objective, must say no. Where the proof fires at a start's optimum that breaks the
    margin, the best of all starts breaks it too (the caller's verdict is the same)."""
    kept = fired = 0
    for args, kw, starts in _non_convex_problems(full, seed=28, margin=MARGIN, rhos=(0.0, 0.05), draws=300):
        ends = [least_change.least_change(*args, **kw, starts=[s], margin=MARGIN) for s in starts]
        best = least_change.least_change(*args, **kw, starts=starts, margin=MARGIN)
        for sol in ends:
            if not sol.converged:
                continue
            proved = least_change.no_cheaper_with_margin(
                *args, **kw, margin=MARGIN, value=sol.value * (1.0 + 1e-9)
            )
            if is_stable(sol.d, kw["h"], MARGIN):
                assert not proved, (sol.d, sol.value)
                kept += 1
            elif proved:
                fired += 1
                assert best.converged and best.value <= sol.value * (1.0 + 1e-9)
                assert not is_stable(best.d, kw["h"], MARGIN)
    assert kept >= 20 and fired >= 3, (kept, fired)


def _plan(service, body):
    from exoserve.api.schemas import PlanRequest

    answer, _ = service.plan(PlanRequest.model_validate(body))
    return answer


def _counted(monkeypatch):
    """Count the least change's Newton runs and the proof's verdicts."""
    runs, verdicts = [], []
    real_run, real_proof = least_change._kkt_newton, least_change.no_cheaper_with_margin

    def run(*args, **kwargs):
        runs.append(1)
        return real_run(*args, **kwargs)

    def proof(*args, **kwargs):
        verdicts.append(real_proof(*args, **kwargs))
        return verdicts[-1]

    monkeypatch.setattr(least_change, "_kkt_newton", run)
    monkeypatch.setattr(least_change, "no_cheaper_with_margin", proof)
    return runs, verdicts


def _same_answer(a, b):
    assert a["status"] == b["status"] and a["message"] == b["message"]
    for key in ("pressure_a", "pressure_b", "joint_stiffness"):
        assert np.array_equal(np.asarray(a[key]), np.asarray(b[key])), key


def test_where_the_proof_fires_the_answer_is_the_fallbacks_as_with_every_start(service, monkeypatch):
    """direction:10365: the first start converges to a plan that breaks the margin, and the
    proof says no plan that keeps it is cheaper: the other starts are not run, and the answer
    is the least-pressure plan with the margin, bit for bit the answer with the proof off."""
    with monkeypatch.context() as m:
        runs, verdicts = _counted(m)
        ours = _plan(service, _FIRES)
        ours_runs = len(runs)
    assert verdicts and verdicts[-1]
    assert ours["status"] == "ok" and ours["message"].endswith(_FALLBACK)
    with monkeypatch.context() as m:
        runs, _ = _counted(m)
        m.setattr(least_change, "no_cheaper_with_margin", lambda *a, **k: False)
        every = _plan(service, _FIRES)
    _same_answer(ours, every)
    assert ours_runs < len(runs), (ours_runs, len(runs))


def test_near_the_boundary_the_proof_holds_off_and_the_least_change_answers(service, monkeypatch):
    """band:2233: the first start's optimum breaks the margin, but a later start's optimum is
    cheaper and keeps it. The proof is asked and does not fire; every start runs and the
    least-change plan is the answer, as with the proof off."""
    with monkeypatch.context() as m:
        runs, verdicts = _counted(m)
        ours = _plan(service, _HOLDS_OFF)
        ours_runs = len(runs)
    assert verdicts and not any(verdicts)
    assert ours["status"] == "ok" and _FALLBACK not in ours["message"]
    with monkeypatch.context() as m:
        runs, _ = _counted(m)
        m.setattr(least_change, "no_cheaper_with_margin", lambda *a, **k: False)
        every = _plan(service, _HOLDS_OFF)
    _same_answer(ours, every)
    assert ours_runs == len(runs)
