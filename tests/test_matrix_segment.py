"""The matrix match's optima on a segment (joints model, rank h - 1): the secondary objective's
least point on it, exactly, where the SQP's QPs ran into proxsuite's caps (issue 28, item 5).

* :func:`~exoserve.planning.matrix.line_minimum` against a dense scan of the segment (a convex
  and a non-convex objective) and against the SQP on E x = E x0 where that SQP converges;
* three replayed bench bodies (bench/bench_plan_cpu.py) whose SQP ran all its 60 steps: now one
  step, the same match or a closer one.
"""

from __future__ import annotations

import numpy as np
import pytest

from exoserve.api.schemas import PlanRequest
from exoserve.api.service import Service
from exoserve.api.settings import ServiceSettings
from exoserve.planning.matrix import line_minimum
from exoserve.planning.qp import InverseSum, QPSolvers, SquaredResiduals


def _segment(rng, h=4):
    """(x0, unit n, lo, hi): a box in (0, 1], x0 in it (some joints on a bound), n random with
    entries at rounding level beside the joints on a bound now and then."""
    lo = rng.uniform(0.05, 0.6, size=h)
    hi = np.ones(h)
    x0 = rng.uniform(lo, hi)
    on = rng.random(h) < 0.3
    x0[on] = np.where(rng.random(h) < 0.5, lo, hi)[on]
    n = rng.normal(size=h)
    if rng.random() < 0.5:
        n[on] = rng.choice([0.0, 2.2e-16, -4.9e-16], size=int(on.sum()))
    return x0, n / np.linalg.norm(n), lo, hi


def _objective(rng, h=4):
    if rng.random() < 0.5:
        return InverseSum(rng.uniform(0.1, 1.0, size=h))
    alpha = rng.uniform(-200.0, 200.0, size=(2, h))
    gam = rng.uniform(-60.0, 60.0, size=(2, h))
    ref = rng.uniform(0.0, 600.0, size=(2, h))
    return SquaredResiduals(alpha, gam, ref, np.ones((2, h)), 1.0)


def _dense_minimum(obj, x0, n, lo, hi, count=20001):
    """The least objective over a dense scan of the points x0 + z n in the box (1e-12 slack)."""
    zs = np.linspace(-3.0, 3.0, count)
    xs = x0 + zs[:, None] * n
    inside = np.all((xs >= lo - 1e-12) & (xs <= hi + 1e-12), axis=1)
    return min(obj.value(np.minimum(np.maximum(x, lo), hi)) for x in xs[inside])


def test_the_segment_minimum_is_the_least_point_on_the_segment():
    """On the segment (to the clip's 1e-12), in the box, never above x0, and at or below a
    dense scan of 20,001 points along the segment."""
    rng = np.random.default_rng(2808)
    for _ in range(150):
        x0, n, lo, hi = _segment(rng)
        obj = _objective(rng)
        x, evaluations = line_minimum(obj, x0, n, lo, hi)
        assert np.all(x >= lo) and np.all(x <= hi)
        along = (x - x0) @ n
        np.testing.assert_allclose(x, np.minimum(np.maximum(x0 + along * n, lo), hi), atol=1e-12)
        assert obj.value(x) <= obj.value(x0)
        dense = _dense_minimum(obj, x0, n, lo, hi)
        assert obj.value(x) <= dense + 1e-9 * abs(dense)
        assert evaluations < 1200


def test_the_segment_minimum_agrees_with_the_sqp_where_that_converges():
    """The SQP on E x = E x0 (E the rows orthogonal to n) that solve_joints ran before: where
    its QPs met their tolerance and it stopped before its 60 steps, the segment's minimum is
    no costlier (the same point, for the convex objective)."""
    rng = np.random.default_rng(2809)
    solvers = QPSolvers(4)
    compared = 0
    for _ in range(120):
        x0, n, lo, hi = _segment(rng)
        obj = _objective(rng)
        e = np.linalg.svd(np.eye(4) - np.outer(n, n))[2][:3]
        xs, steps = solvers.sqp(obj, e, e @ x0, C=None, u=None, lo=lo, hi=hi, x0=x0, tolerance=1e-9)
        if steps >= 60 or not solvers.exact:
            continue
        x, _ = line_minimum(obj, x0, n, lo, hi)
        assert obj.value(x) <= obj.value(xs) + 1e-9 * abs(obj.value(xs))
        if isinstance(obj, InverseSum):
            np.testing.assert_allclose(x, xs, atol=1e-6)
        compared += 1
    assert compared >= 60


# Bench bodies (bench/bench_plan_cpu.py, --replay matrix:INDEX) whose joints-model optima form a
# segment that the SQP could not settle on: its QPs stopped at proxsuite's caps at all 60 steps
# (85-125 ms of CPU). 40210's segment is the single point of the QP's answer (a joint's row of the
# match couples it to another at its bound by 3e-6). Each with the residual the SQP's answer had.
_SEGMENT_BODIES = {
    40210: (
        {
            "arm": "left",
            "frame": "unity",
            "q": [0.2547278284000163, 1.800942, 0.0, 0.409055],
            "target": {
                "kind": "matrix",
                "stiffness": [
                    [10122.857605166242, -3320.1902444085044, -6336.571774046109],
                    [-3320.1902444085044, 3424.316315587585, 1346.6871302888517],
                    [-6336.571774046109, 1346.6871302888517, 12753.131711562448],
                ],
            },
            "objective": "min_pressure",
            "stiffness_model": "full",
        },
        34.285534127088084,
    ),
    76642: (
        {
            "arm": "left",
            "frame": "robot",
            "q": [1.5240928481232898, 1.374087, 0.0, -0.3490658503988659],
            "target": {
                "kind": "matrix",
                "stiffness": [
                    [34.361191, -75.762887, 334.519587],
                    [-75.762887, 353.731666, -1512.960935],
                    [334.519587, -1512.960935, 6792.198598],
                ],
            },
            "objective": "smooth",
            "stiffness_model": "full",
            "previous": {"pressure_a": [0.0] * 4, "pressure_b": [0.0] * 4},
        },
        0.7381872356095037,
    ),
    55180: (
        {
            "arm": "right",
            "frame": "unity",
            "q": [0.941964, 1.505157, 0.0, -0.111558],
            "target": {
                "kind": "matrix",
                "stiffness": [
                    [22.332024, 12.403834, -7.059215],
                    [12.403834, 38.047921, -22.926171],
                    [-7.059215, -22.926171, 24.786937],
                ],
            },
            "objective": "smooth",
            "stiffness_model": "joints",
            "hand_force": [1000.0, -5.847687, 8.784894],
            "previous": {
                "pressure_a": [39.13586254666015, 503.8136968720361, 349.54416185880075, 0.0],
                "pressure_b": [401.5095166846489, 304.7639317271909, 421.3204652349516, 455.48035350136433],
            },
            "pressure_weight": 0.0,
        },
        0.812646320788187,
    ),
}


@pytest.mark.parametrize("index", sorted(_SEGMENT_BODIES))
def test_replayed_segment_matches_take_one_step_and_match_no_worse(index):
    """The plan's iterations: the QP, at most one step along the segment, and the full
    model's Gauss-Newton (the SQP added 60); its residual that of the SQP's answer or closer."""
    body, residual_before = _SEGMENT_BODIES[index]
    service = Service(ServiceSettings(plan_deadline_ms=60_000))
    answer, res = service.plan(PlanRequest.model_validate(body))
    assert answer["status"] == "approximate"
    joints_steps = 2
    full_steps = 0 if body["stiffness_model"] == "joints" else 10
    assert res.iterations <= joints_steps + full_steps
    assert res.residual <= residual_before * (1.0 + 1e-12)
