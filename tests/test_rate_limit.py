"""Plans that keep up with the valves (exoserve.planning.rate_limit): a plan never asks a bundle
for more change than the valves can make by the next frame, and says so when that binds."""

from __future__ import annotations

import numpy as np
import pytest

from exoserve.errors import InputError
from exoserve.planning.planner import Planner, Previous
from exoserve.planning.rate_limit import RATE_LIMITED, RateLimit, reachable, unbalanced_torque
from exoserve.planning.targets import BandTarget

ANCHOR = np.array([0.35, -0.25, -0.75])
DT = 1.0 / 90.0


@pytest.fixture(scope="module", params=["full", "joints"])
def planner(request, exo):
    return Planner(exo.arm("right"), stiffness_model=request.param)


def _steps(planner, n, seed):
    """n (q0, q1, target) pairs: a pose, one a frame later (up to 6 deg a joint), a band."""
    rng = np.random.default_rng(seed)
    joints = planner.joints
    lo, hi = joints.qmin + 0.05, joints.qmax - 0.05
    for _ in range(n):
        q0 = rng.uniform(lo, hi)
        q1 = np.clip(q0 + np.radians(rng.uniform(-6.0, 6.0, 4)), lo, hi)
        target = BandTarget(ANCHOR, float(rng.uniform(40.0, 200.0)), float(rng.uniform(0.1, 0.4)))
        yield q0, q1, target


@pytest.mark.parametrize("rate", [300.0, 3000.0, 30000.0])
def test_rate_limited_plans_never_exceed_the_rate_and_say_so(planner, rate):
    joints = planner.joints
    seen = 0
    for q0, q1, target in _steps(planner, 25, seed=int(rate)):
        first = planner.plan(q0, target)
        previous = Previous(first.pressure_a, first.pressure_b)
        free = planner.plan(q1, target)
        res = planner.plan(q1, target, rate_limit=RateLimit(previous, DT, rate))
        step = rate * DT + 1e-9
        change = np.concatenate([res.pressure_a - first.pressure_a, res.pressure_b - first.pressure_b])
        assert np.abs(change).max() <= step
        needed = np.concatenate([free.pressure_a - first.pressure_a, free.pressure_b - first.pressure_b])
        if np.abs(needed).max() <= step:  # the valves keep up: the plan itself
            assert res.status == free.status and np.array_equal(res.pressure_a, free.pressure_a)
            assert res.uncapped_status is None  # not capped: nothing before a cap
            continue
        seen += 1
        assert res.status == RATE_LIMITED and "capped at the valves' reach" in res.message
        # the status before the cap is the unlimited plan's, as a field and in the message
        assert res.uncapped_status == free.status and f"without the cap: {free.status};" in res.message
        # what it reports is what the pressures give (the forward model)
        q = np.array(joints.check_angles(q1))
        torque = joints.torque(q, res.pressure_a, res.pressure_b)
        np.testing.assert_allclose(res.joint_torque, torque, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(unbalanced_torque(res), res.torque_command - torque, atol=1e-9)
        if res.achieved_along is not None:
            state = planner.arm.stiffness(
                q, res.pressure_a, res.pressure_b, target.pull(res.position), planner.stiffness_model
            )
            c = target.direction_from(res.position)
            if state.cartesian_compliance is not None:
                np.testing.assert_allclose(
                    res.achieved_along[0], 1.0 / (c @ state.cartesian_compliance @ c), rtol=1e-9
                )
    assert seen > 0  # the cap bound somewhere


def test_the_capped_plan_is_the_reachable_one_closest_to_the_target(exo):
    """Joints model (the band's stiffness is exact there): no reachable pressures that hold the
    torque give a stiffness along the band closer to the target (random search, the oracle)."""
    planner = Planner(exo.arm("right"), stiffness_model="joints")
    joints, rng = planner.joints, np.random.default_rng(11)
    checked = 0
    for q0, q1, target in _steps(planner, 30, seed=5):
        first = planner.plan(q0, target)
        limit = RateLimit(Previous(first.pressure_a, first.pressure_b), DT, 1500.0)
        res = planner.plan(q1, target, rate_limit=limit)
        if res.status != RATE_LIMITED or res.infeasible_joints:
            continue
        checked += 1
        lo_a, hi_a, lo_b, hi_b = limit.bounds(joints.p_min, joints.p_max)
        q = np.array(joints.check_angles(q1))
        kin = planner.arm.chain.kinematics(q)
        tau = kin.gravity + kin.jacobian.T @ target.pull(kin.position)
        c = target.direction_from(kin.position)
        best = abs(res.achieved_along[0] - target.stiffness)
        # random reachable plans: each joint's antagonist anywhere the agonist is reachable too
        segs = []
        for i, iv in enumerate(joints.intervals(q, tau)):
            box_a, box_b = (lo_a[i], hi_a[i]), (lo_b[i], hi_b[i])
            (ant_lo, ant_hi), (ag_lo, ag_hi) = (box_a, box_b) if iv.antagonist_is_a else (box_b, box_a)
            low, high = max(ant_lo, (ag_lo - iv.u) / iv.v), min(ant_hi, (ag_hi - iv.u) / iv.v)
            assert low <= high, i
            segs.append((iv, low, high))
        for _ in range(300):
            pa, pb = [], []
            for iv, low, high in segs:
                a, b = iv.pressures(rng.uniform(low, high))
                pa.append(a)
                pb.append(b)
            bc = planner.arm.stiffness(q, pa, pb, stiffness_model="joints").cartesian_compliance
            assert abs(1.0 / (c @ bc @ c) - target.stiffness) >= best - 1e-7
    assert checked > 0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"dt": 0.0}, "dt"),
        ({"dt": float("nan")}, "dt"),
        ({"max_rate": -1.0}, "max_rate"),
        ({"previous": Previous(np.zeros(4))}, "pressure_b"),
    ],
)
def test_a_bad_rate_limit_is_an_input_error(kwargs, match):
    args = {"previous": Previous(np.zeros(4), np.zeros(4)), "dt": DT, "max_rate": 3000.0, **kwargs}
    with pytest.raises(InputError, match=match):
        RateLimit(**args)


def test_previous_pressures_outside_the_supply_are_refused(exo):
    planner = Planner(exo.arm("right"))
    bad = RateLimit(Previous(np.full(4, 700.0), np.zeros(4)), DT, 3000.0)
    with pytest.raises(InputError, match="previous"):
        planner.plan(np.radians([40, 15, 45, 10]), BandTarget(ANCHOR, 100.0, 0.15), rate_limit=bad)


def test_a_plan_within_the_slack_of_the_reach_is_kept_and_one_beyond_it_is_capped(exo):
    """``RateLimit.slack`` [kPa]: the rendering session keeps a plan that misses the lead's
    reach by less (the lead then misses it by as much) instead of planning again; a plan that
    misses it by more is capped as without slack. The valves' rate itself has no slack."""
    planner = Planner(exo.arm("right"))
    q = np.radians([30.0, 10.0, 40.0, 20.0])
    target = BandTarget(ANCHOR, 100.0, 0.2)
    free = planner.plan(q, target)
    step = 20.0
    miss = 0.3  # each bundle's plan this far [kPa] outside the reach, on the side with room
    up = free.pressure_a + step + miss <= 600.0
    shift = np.where(up, step + miss, -(step + miss))
    previous = Previous(free.pressure_a + shift, free.pressure_b)
    assert np.all((previous.pressure_a >= 0.0) & (previous.pressure_a <= 600.0))
    kept = planner.plan(q, target, rate_limit=RateLimit(previous, DT, step / DT, slack=0.5))
    assert kept.status == free.status != RATE_LIMITED
    assert np.array_equal(kept.pressure_a, free.pressure_a)
    for slack in (0.0, 0.2):
        capped = planner.plan(q, target, rate_limit=RateLimit(previous, DT, step / DT, slack=slack))
        assert capped.status == RATE_LIMITED
        assert np.all(np.abs(capped.pressure_a - previous.pressure_a) <= step + 1e-9)


@pytest.mark.parametrize("slack", [-0.1, float("nan"), float("inf")])
def test_a_bad_slack_is_an_input_error(slack):
    previous = Previous(np.zeros(4), np.zeros(4))
    with pytest.raises(InputError, match="slack"):
        RateLimit(previous, DT, 300.0, slack=slack)


def test_the_reach_box_on_floats_is_numpys_to_the_bit():
    """RateLimit.box (the per-frame path, on floats) against reachable() on arrays, with and
    without the lag's decay, pressures at and beyond a step from the supply's ends."""
    rng = np.random.default_rng(29)
    for _ in range(300):
        pa = rng.choice([0.0, 600.0, 5.0, 595.0, *rng.uniform(0.0, 600.0, 4)], 4)
        pb = rng.uniform(0.0, 600.0, 4)
        decay = float(rng.choice([0.0, 0.3, 0.97]))
        limit = RateLimit(Previous(pa, pb), float(rng.uniform(0.001, 0.05)), 3000.0, decay)
        step = limit.max_rate * limit.dt
        want = (*reachable(pa, step, decay, 0.0, 600.0), *reachable(pb, step, decay, 0.0, 600.0))
        for got, ref in zip(limit.box(0.0, 600.0), want, strict=True):
            assert [x.hex() for x in got] == [float(x).hex() for x in ref]
        for got, ref in zip(limit.bounds(0.0, 600.0), want, strict=True):
            assert np.array_equal(got, ref)
