"""Trajectories planned as a batch against the same points planned one by one.

Every batched piece has its single-point twin as the oracle: Pinocchio's statics per call, the
load Hessian, the Cholesky stability test, the active set of
:func:`exoserve.planning.least_pressure_coupled.least_pressure`, the input checks and their messages, and
finally whole plans (both stiffness models, hand forces, pulling bands, infeasible and unstable
points mixed in).
"""

from __future__ import annotations

import numpy as np
import pytest

from exoserve.errors import InputError
from exoserve.model.robot import load_stiffness, load_stiffnesses
from exoserve.planning import batch_planner
from exoserve.planning.least_pressure_batch import FEW, least_pressures
from exoserve.planning.least_pressure_coupled import least_pressure
from exoserve.planning.planner import Planner, TrajectoryPoint
from exoserve.planning.plans import EDGE_TOLERANCE
from exoserve.planning.targets import BandTarget, DirectionTarget
from exoserve.stiffness.joint_space import are_stable, is_stable
from tests.conftest import random_q
from tests.oracles import unit

PLAN_FIELDS = (
    "pressure_a",
    "pressure_b",
    "joint_torque",
    "torque_command",
    "joint_stiffness",
    "stiffness_min",
    "stiffness_max",
    "cartesian_compliance",
    "cartesian_stiffness",
    "position",
    "directions",
    "achieved_along",
    "target_along",
    "joint_space_stiffness",
    "min_eigenvalue",
    "band_force",
)


def mixed_points(arm, rng, n: int) -> list[TrajectoryPoint]:
    """Direction and band targets (some pulling), some with a hand force; stiffnesses from
    2 to 500 N/m so that points saturate either way; heavy hand loads make some infeasible."""
    out = []
    for i in range(n):
        q = random_q(arm, rng)
        k = float(np.exp(rng.uniform(np.log(2.0), np.log(500.0))))
        if i % 2:
            target = DirectionTarget(unit(rng.normal(size=3)), k)
        else:
            anchor = arm.kinematics(q).position + rng.normal(scale=0.5, size=3)
            target = BandTarget(anchor, k, rest_length=0.1 if i % 4 == 0 else None)
        force = rng.normal(scale=3.0 if i % 7 else 40.0, size=3) if i % 3 == 0 else None
        out.append(TrajectoryPoint(q, target, force))
    return out


def test_statics_batch_matches_statics_per_point(right):
    rng = np.random.default_rng(90)
    q = np.array([random_q(right, rng) for _ in range(50)])
    batch = right.chain.statics_batch(q)
    for i in range(len(q)):
        one = right.chain.statics(q[i])
        np.testing.assert_allclose(batch.position[i], one.kinematics.position, rtol=0, atol=1e-14)
        np.testing.assert_allclose(batch.jacobian[i], one.kinematics.jacobian, rtol=0, atol=1e-14)
        np.testing.assert_allclose(batch.gravity[i], one.kinematics.gravity, rtol=0, atol=1e-12)
        np.testing.assert_allclose(batch.gravity_stiffness[i], one.gravity_stiffness, rtol=0, atol=1e-12)
        np.testing.assert_allclose(batch.axes[i], one.axes, rtol=0, atol=1e-14)


def test_load_stiffnesses_match_load_stiffness(right):
    rng = np.random.default_rng(91)
    q = np.array([random_q(right, rng) for _ in range(40)])
    forces = rng.normal(scale=20.0, size=(40, 3))
    forces[::5] = 0.0  # no force: zero
    st = right.chain.statics_batch(q)
    batch = load_stiffnesses(st.jacobian, st.axes, forces)
    for i in range(len(q)):
        one = load_stiffness(st.jacobian[i], st.axes[i], forces[i])
        np.testing.assert_allclose(batch[i], one, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(batch[i], batch[i].T)


def test_are_stable_matches_is_stable():
    rng = np.random.default_rng(92)
    n = 4000
    h = rng.normal(size=(n, 4, 4))
    h = h + np.swapaxes(h, 1, 2)
    d = rng.uniform(0.0, 6.0, size=(n, 4))
    for margin in (0.0, 0.5):
        got = are_stable(d, h, margin)
        want = np.array([is_stable(d[i], h[i], margin) for i in range(n)])
        np.testing.assert_array_equal(got, want)
        assert 0.1 * n < got.sum() < 0.9 * n  # both answers occur
    d[0, 0] = np.nan
    assert not are_stable(d[:1], h[:1])[0]  # NaN is not stable


def _direction_problems(planner: Planner, points):
    """The least-pressure problems of the points whose target lies inside the reachable range."""
    bt = batch_planner._prepare_batch(planner, points, "full")
    bt = bt.take(np.flatnonzero(bt.ok))
    b = 1.0 / bt.k
    inside = (b >= bt.b_min * (1.0 - EDGE_TOLERANCE)) & (b <= bt.b_max * (1.0 + EDGE_TOLERANCE))
    idx = np.flatnonzero(inside)
    iv = bt.iv
    beta = iv.total_pressure_slope()
    return (
        beta[idx],
        bt.wj[idx],
        bt.coupling[idx],
        b[idx],
        np.asarray(iv.kq_min)[idx],
        np.asarray(iv.kq_max)[idx],
    )


@pytest.mark.parametrize("margin", [0.0, None])
def test_least_pressures_take_the_single_point_steps(right, margin):
    """The batched active set gives the single-point solver's optimum wherever it says solved,
    and solves almost every point itself."""
    planner = Planner(right)
    margin = planner.planning.stability_margin if margin is None else margin
    rng = np.random.default_rng(93)
    points = mixed_points(right, rng, 600)
    # targets inside the reachable range: stiffnesses between the softest and stiffest plans
    beta, w, h, b, lo, hi = _direction_problems(planner, points)
    assert len(b) > 100
    sol = least_pressures(beta, w, h, b, lo, hi, margin)
    converged = np.zeros(len(b), bool)
    for i in range(len(b)):
        one = least_pressure(beta[i], w[i], h[i], float(b[i]), lo[i], hi[i], margin)
        converged[i] = one.converged
        if sol.solved[i]:
            assert one.converged
            np.testing.assert_allclose(sol.d[i], one.d, rtol=1e-10, atol=0)
    # the points the single solver does not converge on either (a binding margin: the planner
    # solves those by SQP) are the ones handed back, up to the rare all-held case
    assert converged.sum() > 0.8 * len(b)
    assert np.sum(converged & ~sol.solved) <= FEW + 0.02 * len(b)  # and the last few iterating


def test_least_pressures_hand_back_what_they_cannot_solve(right):
    """Every joint held at a bound (a joint with no weight along c, the rest at their lower
    bound exactly on target) and an unstable optimum are left to the single-point solver."""
    planner = Planner(right)
    rng = np.random.default_rng(94)
    beta, w, h, b, lo, hi = _direction_problems(planner, mixed_points(right, rng, 200))
    w, b = w[:3].copy(), b[:3].copy()
    w[0, 1:] = 0.0  # one acting joint: free at first, then held at its bound
    b[0] = w[0, 0] ** 2 / (lo[0, 0] + h[0, 0, 0])  # exactly the softest plan's compliance
    margin = 1e9  # no plan has that much margin: every optimum counts as unstable
    sol = least_pressures(beta[:3], w, h[:3], b, lo[:3], hi[:3], margin)
    assert not sol.solved.any()


@pytest.mark.parametrize("model", ["full", "joints"])
def test_trajectory_batch_equals_point_by_point(right, model):
    """Mixed points, some infeasible, planned as one trajectory: each answer is the single
    plan's, to rounding, and the batch plans most of them."""
    planner = Planner(right, stiffness_model=model)
    rng = np.random.default_rng(95)
    points = mixed_points(right, rng, 300)
    batch = batch_planner.plan_directions_batch(planner, points, model)
    assert sum(r is not None for r in batch) > 0.8 * len(points)
    traj = planner.plan_trajectory(points)
    statuses = {r.status for r in traj}
    assert {"ok", "saturated_low", "saturated_high", "infeasible"} <= statuses
    for i, (pt, r) in enumerate(zip(points, traj, strict=True)):
        one = planner.plan(pt.q, pt.target, pt.hand_force)
        assert (r.status, r.message) == (one.status, one.message), i
        for field in PLAN_FIELDS:
            got, want = getattr(r, field), getattr(one, field)
            if want is None:
                assert got is None, (i, field)
                continue
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9, err_msg=f"point {i} {field}")


def _error(fn) -> str:
    with pytest.raises(InputError) as exc:
        fn()
    return str(exc.value)


@pytest.mark.parametrize(
    "bad",
    [
        "nan_angle",
        "angle_out_of_range",
        "short_q",
        "stiffness_over_limit",
        "zero_length_band",
        "pull_too_strong",
        "hand_force_too_big",
        "nan_hand_force",
    ],
)
def test_batch_errors_name_the_point_as_single_plans_do(right, bad):
    planner = Planner(right)
    rng = np.random.default_rng(96)
    target = DirectionTarget([1.0, 0.0, 0.0], 50.0)
    points = [TrajectoryPoint(random_q(right, rng), target) for _ in range(40)]
    q = random_q(right, rng)
    k = 50.0
    bad_point = {
        "nan_angle": lambda: TrajectoryPoint(np.array([0.1, np.nan, 0.3, 0.2]), points[0].target),
        "angle_out_of_range": lambda: TrajectoryPoint(np.array([9.0, 0.2, 0.3, 0.2]), points[0].target),
        "short_q": lambda: TrajectoryPoint(np.array([0.1, 0.2, 0.3]), points[0].target),
        "stiffness_over_limit": lambda: TrajectoryPoint(q, DirectionTarget([0.0, 1.0, 0.0], 1e8)),
        "zero_length_band": lambda: TrajectoryPoint(q, BandTarget(right.kinematics(q).position, k)),
        "pull_too_strong": lambda: TrajectoryPoint(
            q, BandTarget(right.kinematics(q).position + [5.0, 0.0, 0.0], 400.0, rest_length=0.0)
        ),
        "hand_force_too_big": lambda: TrajectoryPoint(q, points[0].target, np.array([0.0, 0.0, 1e4])),
        "nan_hand_force": lambda: TrajectoryPoint(q, points[0].target, np.array([0.0, np.nan, 0.0])),
    }[bad]()
    points[23] = bad_point
    got = _error(lambda: planner.plan_trajectory(points))
    single = _error(lambda: planner.plan(bad_point.q, bad_point.target, bad_point.hand_force))
    assert got == f"point 23: {single}"


def test_smooth_batch_plans_an_infeasible_point_alone_and_chains_on(right):
    """A smooth trajectory with a point no pressure can hold (a heavy hand load): that point is
    planned by the point-by-point path, the others on the batch, each from the one before; the
    same plans as chaining single plans."""
    from exoserve.experiments.gymnastics import load_scene
    from exoserve.planning.planner import Previous

    planner = Planner(right)
    scene = load_scene()
    qs = scene.path(60)
    band = BandTarget(np.array(scene.anchor), scene.band_stiffness)
    points = [TrajectoryPoint(q, band) for q in qs]
    points[30] = TrajectoryPoint(qs[30], band, np.array([0.0, 0.0, -200.0]))
    assert not batch_planner._prepare_batch(planner, points, "full").ok[30]
    chained = planner.plan_trajectory(points, "smooth")
    assert chained[30].status == "infeasible"
    prev = None
    for pt, got in zip(points, chained, strict=True):
        one = planner.plan(pt.q, pt.target, pt.hand_force, objective="smooth", previous=prev)
        assert got.status == one.status
        np.testing.assert_allclose(got.pressure_a, one.pressure_a, atol=1e-4)
        np.testing.assert_allclose(got.pressure_b, one.pressure_b, atol=1e-4)
        prev = Previous(one.pressure_a, one.pressure_b)
