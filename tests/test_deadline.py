"""Every plan stops at its deadline with the best stable plan found by then (status
``timed_out``, never ``ok``), and no native call runs unbounded.

Deadlines here are either already passed when the plan starts or cancelled, so that what is
checked never depends on how fast the machine is: no test asserts a duration.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from exoserve import deadline
from exoserve.deadline import Deadline, TimedOut
from exoserve.errors import InputError
from exoserve.planning.plans import STATUSES, Previous
from exoserve.planning.qp import MAX_INNER_ITERATIONS, MAX_OUTER_ITERATIONS, QPSolvers
from exoserve.planning.targets import BandTarget, DirectionTarget, MatrixTarget, MinStiffnessTarget

# The reproducer: proxsuite ran 60-100 s on its Gauss-Newton steps (left arm).
WORST_Q = np.array([0.373827, 1.734422, 1.478462, -0.071316])
WORST_K = np.array(
    [[4.511281, 1.035364, 2.311062], [1.035364, 5.754182, -3.086749], [2.311062, -3.086749, 3.906478]]
)
# robot frame = the request's frame (robot)
WORST_FORCE = np.array([2.470826, 26.575709, -28.32224])
Q = np.array([0.7, 0.26, 0.78, 0.17])
PREVIOUS = Previous(np.full(4, 150.0), np.full(4, 250.0))


def passed() -> Deadline:
    """A deadline that has passed already (every solver loop stops at its first check)."""
    d = Deadline(0.0)
    d.cancel()
    return d


@pytest.fixture(scope="module")
def left_planner(exo):
    from exoserve.planning.planner import Planner

    return Planner(exo.arm("left"))


# one frame of the valves [kPa]: [valves] max_rate / [controller] frame_rate (packaged file)
FRAME_STEP = 3000.0 / 90.0


def assert_honest_timed_out(r, model="full", previous=None):
    assert r.status == "timed_out", (r.status, r.message)
    assert "deadline" in r.message
    for arr in (r.pressure_a, r.pressure_b, r.joint_torque, r.joint_stiffness):
        assert np.all(np.isfinite(arr))
    assert np.all((r.pressure_a >= 0) & (r.pressure_a <= 600) & (r.pressure_b >= 0) & (r.pressure_b <= 600))
    if previous is not None:  # within one frame of the valves from the previous command
        assert np.abs(r.pressure_a - previous.pressure_a).max() <= FRAME_STEP + 1e-9
        assert np.abs(r.pressure_b - previous.pressure_b).max() <= FRAME_STEP + 1e-9
        # torque held where the reach allows; what is not held is said
        short = r.torque_command - r.joint_torque
        if np.abs(short).max() > 1e-7:
            assert "torque left unbalanced" in r.message
        stable = r.cartesian_compliance is not None
        assert stable == (r.min_eigenvalue > 0) or model == "joints"
        return
    # torque-balanced: the pressures hold the torque command
    np.testing.assert_allclose(r.joint_torque, r.torque_command, atol=1e-7)
    if model == "full":  # stable: what the hand feels is a spring, not a fall
        assert r.min_eigenvalue is not None and r.min_eigenvalue > 0
        assert np.all(np.linalg.eigvalsh(r.joint_space_stiffness) > 0)


CASES = {
    "direction": (lambda: DirectionTarget([1.0, 0.3, -0.2], 150.0), "min_pressure", None),
    "band": (lambda: BandTarget([0.35, -0.25, -0.75], 100.0), "min_pressure", None),
    "band_smooth": (lambda: BandTarget([0.35, -0.25, -0.75], 100.0), "smooth", PREVIOUS),
    "motion": (lambda: DirectionTarget([0.0, 0.0, 1.0], 200.0, along="motion"), "min_pressure", None),
    "matrix": (lambda: MatrixTarget(np.diag([150.0, 200.0, 250.0])), "min_pressure", None),
    "matrix_smooth": (lambda: MatrixTarget(np.diag([150.0, 200.0, 250.0])), "smooth", PREVIOUS),
    "min_stiffness": (
        lambda: MinStiffnessTarget([[1, 0, 0], [0, 1, 0], [0, 0, 1]], [80.0, 80.0, 80.0]),
        "min_pressure",
        None,
    ),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_passed_deadline_answers_timed_out_with_a_stable_balanced_plan(planner, case):
    make, objective, previous = CASES[case]
    # In the joints model, direction/band least pressure is a closed form and a matrix of full
    # rank one QP (bounded by its caps): no loop to stop.
    models = ("full",) if case in ("direction", "band", "matrix", "matrix_smooth") else ("full", "joints")
    for model in models:
        r = planner.plan(Q, make(), None, objective, previous, model, deadline=passed())
        assert_honest_timed_out(r, model, previous)
        # what is reported is what these pressures give (the forward model)
        if r.achieved_along is not None and model == "full":
            st = planner.arm.stiffness(Q, r.pressure_a, r.pressure_b, r.band_force, model)
            c = r.directions[0]
            k = 1.0 / float(c @ st.cartesian_compliance @ c) if r.along == "force" else None
            if k is not None:
                np.testing.assert_allclose(r.achieved_along[0], k, rtol=1e-9)


def test_the_worst_reported_plan_is_bounded_and_honest(left_planner):
    """Without a deadline the issue's reproducer now ends at the iteration caps (it ran a
    minute); with one that has passed it answers timed_out with the best stable plan."""
    target = MatrixTarget(WORST_K)
    r = left_planner.plan(WORST_Q, target, WORST_FORCE)
    assert r.status == "approximate", r.message  # a 4-joint arm sets 4 of 6 entries
    assert r.residual is not None and np.isfinite(r.residual)
    t = left_planner.plan(WORST_Q, target, WORST_FORCE, deadline=passed())
    assert_honest_timed_out(t)
    assert t.residual is not None and np.isfinite(t.residual)


def test_the_iterate_is_kept_where_it_is_stable(left_planner):
    """A plan stopped mid-way keeps its iterate: with a deadline cancelled from another thread
    after the solver has started (the event: its first deadline check), the answer moves from
    the previous command toward the solver's iterate, not toward the stiffest plan."""
    started = threading.Event()
    cancel_now = threading.Event()
    d = Deadline(None)
    real_check = deadline.check
    checks = 0

    def check(best=None):
        nonlocal checks
        checks += 1
        if checks == 3:  # a few Gauss-Newton steps in: let the other thread cancel
            started.set()
            assert cancel_now.wait(30)
        real_check(best)

    def canceller():
        assert started.wait(30)
        d.cancel()
        cancel_now.set()

    worker = threading.Thread(target=canceller)
    worker.start()
    try:
        deadline.check = check  # the module's function, as every solver calls it
        r = left_planner.plan(WORST_Q, MatrixTarget(WORST_K), WORST_FORCE, previous=PREVIOUS, deadline=d)
    finally:
        deadline.check = real_check
        worker.join()
    assert_honest_timed_out(r, previous=PREVIOUS)
    assert "best stable iterate" in r.message  # moved toward (no previous: least pressure)


def test_timed_out_is_a_status_of_the_contract():
    assert "timed_out" in STATUSES
    from exoserve.api.schemas import PlanResponse

    assert "timed_out" in str(PlanResponse.model_fields["status"].annotation)


def test_a_cancelled_deadline_stops_a_trajectory_within_one_point(planner):
    from exoserve.planning.plans import TrajectoryPoint

    pts = [TrajectoryPoint(Q, MatrixTarget(np.diag([150.0, 200.0, 250.0]))) for _ in range(5)]
    with deadline.within(passed()), pytest.raises(TimedOut):
        planner.plan_trajectory(pts, stiffness_model="full", deadline=1.0)
    # each point within its own (passed) deadline, the trajectory without a limit
    out = planner.plan_trajectory(pts, stiffness_model="full", deadline=-1.0)
    assert [r.status for r in out] == ["timed_out"] * 5


def test_proxsuite_is_capped():
    qp = QPSolvers(4)
    assert qp.max_iter == MAX_OUTER_ITERATIONS <= 1000 and qp.max_iter_in == MAX_INNER_ITERATIONS <= 100
    # an ill-conditioned box least squares (condition number ~1e13, as the reproducer
    # met) ends at the caps, inexact, its iterate in the box
    rng = np.random.default_rng(3)
    u, _ = np.linalg.qr(rng.normal(size=(4, 4)))
    h = u @ np.diag([1e-13, 1e-9, 1e-6, 1.0]) @ u.T
    g = rng.normal(size=4) * 1e-3
    lo, hi = np.full(4, -10.0), np.zeros(4)
    x = qp.solve(h, g, None, None, None, None, lo, hi)
    assert np.all(x >= lo) and np.all(x <= hi)


def test_the_service_refuses_a_longer_deadline_than_its_max_deadline_ms():
    from exoserve.api.service import Service
    from exoserve.api.settings import ServiceSettings

    svc = Service(ServiceSettings(plan_deadline_ms=20, max_deadline_ms=100))
    assert svc.deadline_seconds(None) == pytest.approx(0.02)
    assert svc.deadline_seconds(5) == pytest.approx(0.005)
    assert svc.deadline_seconds(100) == pytest.approx(0.1)  # longer than plan_deadline_ms: offline work
    with pytest.raises(InputError, match="deadline_ms must be at most 100 ms"):
        svc.deadline_seconds(101)
    assert svc.model_info["limits"]["plan_deadline_ms"] == 20
    assert svc.model_info["limits"]["max_deadline_ms"] == 100
    # never below plan_deadline_ms
    assert Service(ServiceSettings(plan_deadline_ms=200, max_deadline_ms=100)).deadline_seconds(200) == 0.2


def test_a_deadline_handed_to_another_process_ends_at_the_same_instant(left_planner):
    """A lane process gets the deadline as an absolute time.monotonic() (one clock for the
    machine's processes on Linux): one that passed while the request was queued stops the plan
    at once, and the answer reports the deadline asked for, not the time that was left."""
    import time

    d = Deadline.until(time.monotonic() - 1.0, 0.05)
    assert d.expired() and d.seconds == 0.05 and d.remaining() < -0.9
    r = left_planner.plan(WORST_Q, MatrixTarget(WORST_K), WORST_FORCE, deadline=d)
    assert_honest_timed_out(r)
    assert "(50 ms)" in r.message
    later = Deadline.until(time.monotonic() + 3600.0, 3600.0)
    assert not later.expired() and 3599.0 < later.remaining() <= 3600.0
    later.cancel()  # from any thread: a client that hung up
    assert later.expired()


def test_a_planner_that_shares_the_core_still_stops_at_its_deadline(left_planner):
    """Lane processes yield the core at their deadline checks (deadline.share_the_core): the
    checks still raise at a passed deadline, the plans are the same, and it can be undone."""
    try:
        deadline.share_the_core(0.0)  # yield at every check
        assert deadline.check is not deadline._check
        with deadline.within(passed()), pytest.raises(TimedOut):
            deadline.check()
        deadline.check()  # no deadline: nothing to raise
        shared = left_planner.plan(Q, MatrixTarget(np.diag([150.0, 200.0, 250.0])))
    finally:
        deadline.share_the_core(None)
    assert deadline.check is deadline._check
    alone = left_planner.plan(Q, MatrixTarget(np.diag([150.0, 200.0, 250.0])))
    np.testing.assert_array_equal(shared.pressure_a, alone.pressure_a)
    assert shared.status == alone.status


def test_a_check_stops_when_the_next_check_would_come_too_late():
    """A check looks one interval ahead (the last one, at most LOOKAHEAD_MAX): a plan whose
    next check would come after its deadline stops now, just before it, not one interval
    after; a deadline far away is never cut short by more than LOOKAHEAD_MAX."""
    import time

    with deadline.within(Deadline.until(time.monotonic() + 3600.0, 3600.0)):
        deadline._current.last = time.monotonic() - 10.0  # a long interval: capped
        deadline.check()  # 1 h left: no raise
        # the next check is due about as long after this one as this one after the last
        deadline._current.last = time.monotonic() - 2.0
        deadline.check()
    soon = Deadline.until(time.monotonic() + deadline.LOOKAHEAD_MAX / 2, 1.0)
    with deadline.within(soon), pytest.raises(TimedOut):
        deadline._current.last = time.monotonic() - 1.0  # intervals longer than what is left
        deadline.check()
