"""The natural-stiffness planner against the forward model and independent solvers (SciPy)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from exoserve.errors import InputError, InvalidTarget, NonFiniteInput, ShapeError
from exoserve.planning.least_pressure import least_inverse_sum
from exoserve.planning.planner import Planner, Previous, TrajectoryPoint
from exoserve.planning.qp import InverseSum, QPSolvers
from exoserve.planning.targets import BandTarget, DirectionTarget, MatrixTarget, MinStiffnessTarget
from tests.conftest import random_q
from tests.oracles import (
    along,
    extreme_pressures,
    reachable_problems,
    reachable_range,
    slsqp_pressure_space,
    unit,
)


def check_plan_against_forward_model(arm, q, res, c, hand_force=None):
    st = arm.stiffness(q, res.pressure_a, res.pressure_b, stiffness_model="joints")
    kin = arm.kinematics(q)
    tau = kin.gravity + (0 if hand_force is None else kin.jacobian.T @ hand_force)
    np.testing.assert_allclose(st.joint_torque, tau, atol=1e-9)
    np.testing.assert_allclose(res.joint_torque, tau, atol=1e-9)
    assert np.all(res.pressure_a >= 0) and np.all(res.pressure_a <= 600)
    assert np.all(res.pressure_b >= 0) and np.all(res.pressure_b <= 600)
    return along(st.cartesian_compliance, c)


def test_random_reachable_targets_are_met_exactly(planner, right):
    rng = np.random.default_rng(30)
    met = 0
    while met < 220:
        q = random_q(right, rng)
        force = rng.normal(scale=2.0, size=3) if met % 3 == 0 else None
        if met % 2:
            c = unit(rng.normal(size=3))
            target_factory = lambda k, c=c: DirectionTarget(c, k)  # noqa: E731
        else:
            anchor = right.kinematics(q).position + rng.normal(scale=0.4, size=3)
            c = unit(anchor - right.kinematics(q).position)
            target_factory = lambda k, a=anchor: BandTarget(a, k)  # noqa: E731
        try:
            k_min, k_max, _ = reachable_range(right, q, c, force)
        except ZeroDivisionError:
            continue
        ivs_ok = all(iv.feasible for iv in right.joints.intervals(q, reachable_range(right, q, c, force)[2]))
        if not ivs_ok or not k_max > k_min * 1.001:
            continue
        k = math.exp(rng.uniform(math.log(k_min), math.log(k_max)))
        res = planner.plan(q, target_factory(k), hand_force=force)
        assert res.status == "ok", res.message
        achieved = check_plan_against_forward_model(right, q, res, c, force)
        assert achieved == pytest.approx(k, rel=1e-6)
        assert res.achieved_along[0] == pytest.approx(k, rel=1e-6)
        assert res.target_along[0] == k
        met += 1


@pytest.mark.parametrize("case", ["a", "c"])
def test_saturation_equals_independent_bounds(planner, right, case):
    rng = np.random.default_rng(31 if case == "a" else 32)
    for _ in range(40):
        q = random_q(right, rng)
        kin = right.kinematics(q)
        c = unit(rng.normal(size=3))
        pa, pb = extreme_pressures(right, q, kin.gravity, case)
        bound = along(right.stiffness(q, pa, pb, stiffness_model="joints").cartesian_compliance, c)
        k = bound * (0.2 if case == "a" else 5.0)
        res = planner.plan(q, DirectionTarget(c, k))
        assert res.status == ("saturated_low" if case == "a" else "saturated_high")
        assert res.achieved_along[0] == pytest.approx(bound, rel=1e-9)
        assert "reaches" in res.message
        check_plan_against_forward_model(right, q, res, c)


def test_least_pressure_matches_slsqp(planner, right):
    total = lambda pa, pb: float(np.sum(pa) + np.sum(pb))  # noqa: E731
    for q, c, k in reachable_problems(right, np.random.default_rng(33), 12, random_q):
        res = planner.plan(q, DirectionTarget(c, k))
        pa, pb, k_ref, f_ref = slsqp_pressure_space(right, q, c, k, total)
        assert k_ref == pytest.approx(res.achieved_along[0], rel=1e-6)
        ours = total(res.pressure_a, res.pressure_b)
        assert ours <= f_ref + 1e-6 * f_ref, (ours, f_ref)


def test_smooth_matches_slsqp(planner, right):
    rng = np.random.default_rng(34)
    for q, c, k in reachable_problems(right, rng, 8, random_q):
        prev = Previous(rng.uniform(0, 600, 4), rng.uniform(0, 600, 4))
        res = planner.plan(q, DirectionTarget(c, k), objective="smooth", previous=prev, pressure_weight=0.0)

        def dist(pa, pb, prev=prev):
            return float(np.sum((pa - prev.pressure_a) ** 2) + np.sum((pb - prev.pressure_b) ** 2))

        _, _, k_ref, f_ref = slsqp_pressure_space(right, q, c, k, dist)
        assert res.achieved_along[0] == pytest.approx(k, rel=1e-6)
        assert k_ref == pytest.approx(k, rel=1e-5)
        ours = dist(res.pressure_a, res.pressure_b)
        assert ours <= f_ref * (1 + 1e-6) + 1e-6, (ours, f_ref)


def test_closed_form_equals_proxsuite_sqp():
    rng = np.random.default_rng(35)
    solvers = QPSolvers(4)
    for _ in range(100):
        beta = rng.uniform(0.1, 3, 4)
        w = rng.uniform(0, 2, 4) * (rng.random(4) > 0.1)
        if not w.any():
            continue
        lo, hi = rng.uniform(0.01, 0.3, 4), rng.uniform(0.4, 1.0, 4)
        b = rng.uniform(w @ lo, w @ hi)
        s = np.array(least_inverse_sum(beta.tolist(), w.tolist(), b, lo.tolist(), hi.tolist()))
        x, _ = solvers.sqp(
            InverseSum(beta / hi),
            (w * hi / b)[None],
            np.ones(1),
            None,
            None,
            lo / hi,
            np.ones(4),
            (lo + hi) / 2 / hi,
        )
        np.testing.assert_allclose(s, x * hi, rtol=1e-6, atol=1e-9)
        assert w @ s == pytest.approx(b, rel=1e-12)


def test_smooth_changes_pressure_less_over_a_trajectory(planner, right):
    qs = [np.radians(v) for v in ((15, 10, 20, 0), (40, 15, 45, 10), (65, 20, 65, 20), (90, 25, 80, 30))]
    path = [qs[0] + t * (qs[-1] - qs[0]) for t in np.linspace(0, 1, 25)]
    anchor = np.array([0.35, -0.25, -0.75])
    points = [TrajectoryPoint(q, BandTarget(anchor, 60.0 + 30 * math.sin(i / 3))) for i, q in enumerate(path)]

    def change(results):
        p = np.array([np.concatenate([r.pressure_a, r.pressure_b]) for r in results])
        return float(np.sum(np.diff(p, axis=0) ** 2))

    lazy = planner.plan_trajectory(points, "min_pressure")
    smooth = planner.plan_trajectory(points, "smooth")
    for a, b, pt in zip(lazy, smooth, points, strict=True):
        if a.status == "ok":
            assert b.status == "ok"
            assert b.achieved_along[0] == pytest.approx(pt.target.stiffness, rel=1e-6)
    assert not np.allclose([r.pressure_a for r in lazy], [r.pressure_a for r in smooth])
    assert change(smooth) < change(lazy)


def test_trajectory_batch_equals_point_by_point(planner, right):
    """The batched trajectory path (stacked joint, N points at once) against single plans."""
    rng = np.random.default_rng(36)
    pts = []
    for i in range(60):
        q = random_q(right, rng)
        k = float(np.exp(rng.uniform(np.log(2.0), np.log(500.0))))  # some saturate either way
        target = (
            DirectionTarget(unit(rng.normal(size=3)), k)
            if i % 2
            else BandTarget(right.kinematics(q).position + rng.normal(scale=0.5, size=3), k)
        )
        force = rng.normal(scale=3.0, size=3) if i % 3 == 0 else None
        pts.append(TrajectoryPoint(q, target, force))
    traj = planner.plan_trajectory(pts)
    assert {r.status for r in traj} >= {"ok", "saturated_low", "saturated_high"}
    for pt, r in zip(pts, traj, strict=True):
        one = planner.plan(pt.q, pt.target, pt.hand_force)
        assert r.status == one.status and r.message == one.message
        for field in (
            "pressure_a",
            "pressure_b",
            "joint_torque",
            "joint_stiffness",
            "cartesian_stiffness",
            "achieved_along",
            "position",
            "stiffness_min",
            "stiffness_max",
        ):
            np.testing.assert_allclose(getattr(r, field), getattr(one, field), rtol=1e-10, atol=1e-10)


def test_trajectory_with_an_infeasible_point_is_planned_point_by_point(planner, right):
    q = np.radians([40, 15, 45, 10])
    pts = [
        TrajectoryPoint(q, DirectionTarget([1, 0, 0], 50.0)),
        TrajectoryPoint(q, DirectionTarget([1, 0, 0], 50.0), np.array([0, 0, -200.0])),
    ]
    traj = planner.plan_trajectory(pts)
    assert traj[1].status == "infeasible" and traj[0].status != "infeasible"
    one = planner.plan(q, DirectionTarget([1, 0, 0], 50.0))
    np.testing.assert_allclose(traj[0].pressure_a, one.pressure_a, rtol=1e-12)


def test_matrix_target_reachable_is_reached(planner, right):
    rng = np.random.default_rng(37)
    for _ in range(20):
        q = random_q(right, rng)
        kin = right.kinematics(q)
        ivs = right.joints.intervals(q, kin.gravity)
        kq = np.array([rng.uniform(iv.kq_min, iv.kq_max) for iv in ivs])
        bc = (kin.jacobian / kq) @ kin.jacobian.T
        k_target = np.linalg.inv(bc)
        res = planner.plan(q, MatrixTarget(0.5 * (k_target + k_target.T)))
        assert res.status == "ok" and res.residual < 1e-6
        np.testing.assert_allclose(res.cartesian_compliance, bc, rtol=1e-5, atol=1e-9)
        np.testing.assert_allclose(res.joint_stiffness, kq, rtol=1e-5)


def test_matrix_target_unreachable_is_least_squares(planner, right):
    rng = np.random.default_rng(38)
    for _ in range(20):
        q = random_q(right, rng)
        kin = right.kinematics(q)
        a = rng.normal(size=(3, 3))
        k_target = a @ a.T * 50 + np.eye(3) * 20
        res = planner.plan(q, MatrixTarget(k_target))
        # Independent: SciPy's bounded least squares on the compliance entries, in s.
        ivs = right.joints.intervals(q, kin.gravity)
        lo = np.array([1 / iv.kq_max for iv in ivs])
        hi = np.array([1 / iv.kq_min for iv in ivs])
        b_t = np.linalg.inv(k_target)
        rows, rhs = [], []
        for i in range(3):
            for j in range(3):
                rows.append(kin.jacobian[i] * kin.jacobian[j])
                rhs.append(b_t[i, j])
        ref = lsq_linear(np.array(rows), np.array(rhs), bounds=(lo, hi), tol=1e-14, lsmr_tol=1e-14)
        ref_err = np.linalg.norm(np.array(rows) @ ref.x - rhs) / np.linalg.norm(rhs)
        ours = np.linalg.norm(res.cartesian_compliance - b_t) / np.linalg.norm(b_t)
        assert ours == pytest.approx(ref_err, rel=1e-4, abs=1e-9)
        assert res.residual == pytest.approx(ours, rel=1e-4, abs=1e-9)
        if ours > 1e-6:
            assert res.status == "approximate" and res.message


def test_lower_bounds_hold_with_least_pressure(planner, right):
    rng = np.random.default_rng(39)
    for _ in range(15):
        q = random_q(right, rng)
        dirs = np.array([unit(rng.normal(size=3)) for _ in range(2)])
        k_lo = np.array([reachable_range(right, q, c)[0] for c in dirs])
        k_hi = np.array([reachable_range(right, q, c)[1] for c in dirs])
        bounds = k_lo + 0.3 * (k_hi - k_lo)
        res = planner.plan(q, MinStiffnessTarget(dirs, bounds))
        st = right.stiffness(q, res.pressure_a, res.pressure_b, stiffness_model="joints")
        achieved = [along(st.cartesian_compliance, c) for c in dirs]
        if res.status == "ok":
            assert np.all(np.array(achieved) >= bounds * (1 - 1e-6))
        # Removing either bound cannot need more pressure (the objective is least pressure).
        single = planner.plan(q, MinStiffnessTarget(dirs[:1], bounds[:1]))
        assert np.sum(single.pressure_a + single.pressure_b) <= np.sum(res.pressure_a + res.pressure_b) + 1e-6


def test_lower_bound_out_of_reach_saturates(planner, right):
    q = np.radians([40, 15, 45, 10])
    res = planner.plan(q, MinStiffnessTarget([[1, 0, 0], [0, 0, 1]], [1e5, 1.0]))
    assert res.status == "saturated_high" and "#0" in res.message
    assert res.achieved_along[1] >= 1.0


def test_infeasible_torque_is_reported(planner, right):
    q = np.radians([40, 15, 45, 10])
    res = planner.plan(q, DirectionTarget([1, 0, 0], 50.0), hand_force=np.array([0, 0, -200.0]))
    assert res.status == "infeasible"
    assert res.infeasible_joints and res.infeasible_joints[0] in right.joint_names
    assert "cannot hold" in res.message
    assert np.all((res.pressure_a >= 0) & (res.pressure_a <= 600))


@pytest.mark.parametrize(
    ("make", "error", "text"),
    [
        (lambda: DirectionTarget([0, 0, 0], 10.0), InvalidTarget, "non-zero"),
        (lambda: DirectionTarget([1, 0, 0], -5.0), InvalidTarget, "positive"),
        (lambda: DirectionTarget([1, float("nan"), 0], 5.0), NonFiniteInput, "NaN"),
        (lambda: DirectionTarget([1, 0], 5.0), ShapeError, "3-vector"),
        (lambda: BandTarget([0, 0, 0], float("inf")), NonFiniteInput, "finite"),
        (lambda: MatrixTarget([[1, 2, 0], [0, 1, 0], [0, 0, 1]]), InvalidTarget, "symmetric"),
        (lambda: MatrixTarget(np.diag([1.0, -1.0, 1.0])), InvalidTarget, "positive definite"),
        (lambda: MatrixTarget(np.eye(2)), ShapeError, "3x3"),
        (lambda: MatrixTarget(np.diag([0.0, 9e307, 0.0])), InvalidTarget, "too large|positive"),
        (lambda: MatrixTarget(np.diag([1e-3, 1e12, 1.0])), InvalidTarget, "ill-conditioned"),
        (lambda: MinStiffnessTarget([[1, 0, 0]], [1.0, 2.0]), ShapeError, "1 directions"),
    ],
)
def test_bad_targets_raise_named_errors(make, error, text):
    with pytest.raises(error, match=text):
        make()


def test_bad_plan_inputs(planner):
    q = np.radians([40, 15, 45, 10])
    t = DirectionTarget([1, 0, 0], 50.0)
    with pytest.raises(InputError, match="objective"):
        planner.plan(q, t, objective="fastest")
    with pytest.raises(NonFiniteInput, match="hand_force"):
        planner.plan(q, t, hand_force=[0, float("inf"), 0])
    with pytest.raises(InputError, match="previous.pressure_a"):
        planner.plan(q, t, objective="smooth", previous=Previous(np.full(4, 900.0)))
    with pytest.raises(InvalidTarget, match="zero length"):
        planner.plan(q, BandTarget(planner.arm.kinematics(q).position, 50.0))
    with pytest.raises(InputError, match="point 1"):
        planner.plan_trajectory([TrajectoryPoint(q, t), TrajectoryPoint(np.array([9.0, 0, 0, 0]), t)])


def test_left_arm_mirrors_right(exo):
    q = np.radians([40, 15, 45, 10])
    m = np.diag([1.0, -1.0, 1.0])
    anchor = np.array([0.35, -0.25, -0.75])
    r = Planner(exo.arm("right"), stiffness_model="joints").plan(q, BandTarget(anchor, 60.0))
    lft = Planner(exo.arm("left"), stiffness_model="joints").plan(q, BandTarget(m @ anchor, 60.0))
    np.testing.assert_allclose(lft.pressure_a, r.pressure_a, atol=1e-9)
    np.testing.assert_allclose(lft.cartesian_stiffness, m @ r.cartesian_stiffness @ m, rtol=1e-9, atol=1e-9)
