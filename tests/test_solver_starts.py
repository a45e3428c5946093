"""The solvers' starts and shortcuts change the work, not the answer (issue 28, item 5).

* smooth's convex solve reaches the same optimum from the least-pressure plan, the box's softest
  end and its stiffest end (it stalled from both ends before);
* the exact box QP of the full model's matrix match against proxsuite;
* the stiffness bounds evaluated together against one at a time;
* a smooth plan cut at its deadline carries a plan that meets the target, never nothing.
"""

from __future__ import annotations

import numpy as np
import pytest

from exoserve.deadline import Deadline, TimedOut, within
from exoserve.planning import least_change, least_pressure_coupled
from exoserve.planning.direction import AlongProblem, solve_smooth
from exoserve.planning.matrix import box_qp
from exoserve.planning.objectives import LeastChange, smooth_terms
from exoserve.planning.planner import Planner
from exoserve.planning.plans import Previous
from exoserve.planning.problem import AtLeastAlong, acting, at_least
from exoserve.planning.qp import QPSolvers
from exoserve.planning.targets import BandTarget
from exoserve.stiffness.exoskeleton import Exoskeleton
from exoserve.stiffness.joint_space import compliance_only, is_stable
from tests.conftest import random_q


@pytest.fixture(scope="module")
def full():
    return Planner(Exoskeleton.default().arm("right"))


def _smooth_problems(full, count: int, seed: int):
    """(terms, problem, beta) of smooth band plans from previous all at 0 kPa (the convex case:
    the preferred point too soft) at random poses."""
    rng = np.random.default_rng(seed)
    arm = full.arm
    out = []
    while len(out) < count:
        q = random_q(arm, rng)
        hand = arm.kinematics(q).position
        band = BandTarget(hand + rng.normal(size=3) * 0.3, float(10 ** rng.uniform(1.0, 3.0)))
        try:
            p = full.prepare(q, None, band, "full")
        except Exception:  # noqa: BLE001 - a pose the planner refuses: draw another
            continue
        if p.clamp or not is_stable(p.d_hi, p.coupling):
            continue
        w = acting(p.band_direction @ p.jacobian, p.jacobian)
        b = 1.0 / band.stiffness
        if not compliance_only(p.d_hi, p.coupling, w) < b:
            continue  # stiffer than the stiffest plan: no solve
        terms = smooth_terms(p, LeastChange(Previous(np.zeros(4), np.zeros(4)), rho=0.0))
        problem = AlongProblem(w=w, h=p.coupling, b=b, lo=p.d_lo, hi=p.d_hi, margin=0.0)
        preferred = np.minimum(np.maximum(terms.t - terms.beta_rho / (2.0 * terms.cc), p.d_lo), p.d_hi)
        if not compliance_only(preferred, p.coupling, w) > b or not is_stable(p.d_lo, p.coupling):
            continue
        out.append((terms, problem, p.beta))
    return out


def test_the_convex_smooth_solve_reaches_one_optimum_from_every_start(full):
    """From the least-pressure plan, the softest and the stiffest plan: the same D (a convex
    problem has one optimum), where the solve converges from each."""
    compared = 0
    for terms, pr, beta in _smooth_problems(full, 25, 28):
        lp = least_pressure_coupled.least_pressure(beta, pr.w, pr.h, pr.b, pr.lo, pr.hi)
        sols = [
            least_change.least_change_convex(
                terms.cc, terms.t, terms.beta_rho, pr.w, h=pr.h, b=pr.b, lo=pr.lo, hi=pr.hi, start=s
            )
            for s in ([lp.d] if lp.converged else []) + [pr.lo, pr.hi]
        ]
        done = [s for s in sols if s.converged]
        assert done, "no start converged"
        for s in done[1:]:
            np.testing.assert_allclose(s.d, done[0].d, rtol=1e-6)
            assert s.value == pytest.approx(done[0].value, rel=1e-9)
        compared += len(done) > 1
    assert compared >= 10


def test_box_qp_matches_proxsuite():
    rng = np.random.default_rng(5)
    qp = QPSolvers(4)
    for _ in range(300):
        a = rng.normal(size=(6, 4)) * 10 ** rng.uniform(-2, 2, 4)
        hess, g = a.T @ a, a.T @ rng.normal(size=6)
        lo, hi = -(10 ** rng.uniform(-3, 0, 4)), 10 ** rng.uniform(-3, 0, 4)
        x, y = box_qp(hess, g, lo, hi), qp.solve(hess, g, None, None, None, None, lo, hi)
        assert np.all(x >= lo) and np.all(x <= hi)
        fx, fy = 0.5 * x @ hess @ x + g @ x, 0.5 * y @ hess @ y + g @ y
        assert fx <= fy + 1e-9 * max(abs(fy), 1e-12)


def test_stiffness_bounds_together_equal_one_at_a_time():
    rng = np.random.default_rng(6)
    h = rng.normal(size=(4, 4))
    h = 0.5 * (h + h.T)
    d = np.full(4, 10.0)
    ws = rng.normal(size=(5, 4))
    bs = 10 ** rng.uniform(-3, -1, 5)
    vals, grads, hess = AtLeastAlong(h, ws, bs)(d)
    for j in range(5):
        v, g, hh = at_least(h, ws[j], bs[j])(d)
        assert vals[j] == pytest.approx(v, rel=1e-12)
        np.testing.assert_allclose(grads[j], g, rtol=1e-10)
        np.testing.assert_allclose(hess[j], hh, rtol=1e-9, atol=1e-12 * np.abs(hh).max())


def test_a_cut_smooth_plan_carries_a_plan_that_meets_the_target(full):
    """Cut after every number of checks up to the whole plan: once the least-pressure plan is
    known (its own active set's first checks), TimedOut.best is always a plan stable with the
    margin (that plan, then the solve's iterates)."""
    q = np.array([0.7, 0.26, 0.78, 0.17])
    band = BandTarget([0.35, -0.25, -0.75], 100.0)
    p = full.prepare(q, None, band, "full")
    goal = LeastChange(Previous(np.zeros(4), np.zeros(4)), rho=full.rho(None))
    c = p.band_direction
    margin = full.margin("full")
    cut, given = 0, False
    for n in range(0, 60):
        try:
            with within(Deadline.after_checks(n)):
                solve_smooth(full, p, c, band.stiffness, goal)
        except TimedOut as exc:
            cut += 1
            given = given or exc.best is not None
            if given:
                assert exc.best is not None
                assert is_stable(exc.best, p.coupling, margin)
        else:
            break
    assert given and cut >= 5


def test_the_plain_float_barrier_along_one_direction_equals_the_general_one(full):
    """barrier.solve_along (floats, one bound along c) against barrier.solve with the
    total-pressure objective and the at_least constraint: the same plan and the same verdict,
    with the stability margin binding or not."""
    from exoserve.planning import barrier
    from exoserve.planning.problem import total_pressure

    compared = binds = 0
    for _, pr, beta in _smooth_problems(full, 30, 31):
        top = float(np.linalg.eigvalsh(pr.h + np.diag(pr.hi))[0])  # the margin at the stiffest plan
        for margin in (0.0, 0.2, 0.5 * top, 0.9 * top):
            if not is_stable(pr.hi, pr.h, margin):
                continue
            general = barrier.solve(
                total_pressure(beta, float(beta @ pr.hi)),
                [at_least(pr.h, pr.w, pr.b)],
                lo=pr.lo,
                hi=pr.hi,
                h=pr.h,
                margin=margin,
                start=pr.hi,
            )
            ours = barrier.solve_along(
                beta, pr.w, pr.h, b=pr.b, lo=pr.lo, hi=pr.hi, margin=margin, start=pr.hi
            )
            assert ours.converged == general.converged
            np.testing.assert_allclose(ours.d, general.d, rtol=1e-6, atol=1e-9)
            assert float(beta @ ours.d) == pytest.approx(float(beta @ general.d), rel=1e-9)
            compared += 1
            binds += not is_stable(ours.d, pr.h, margin * 1.001)  # on the margin
    assert compared >= 60 and binds >= 10, (compared, binds)


def test_giving_up_starts_at_the_edge_of_stability_keeps_every_answer_that_keeps_the_margin(full):
    """Smooth's non-convex case (the preferred point too stiff) from far previous pressures: the
    search that gives up starts heading for the edge of stability from points that break the
    margin (least_change with ``margin``) answers as the search without it wherever that one's
    answer keeps the margin."""
    from exoserve.planning.direction import _starts

    rng = np.random.default_rng(32)
    arm, margin = full.arm, 0.2
    compared = 0
    for _ in range(400):
        if compared >= 25:
            break
        q = random_q(arm, rng)
        band = BandTarget(
            arm.kinematics(q).position + rng.normal(size=3) * 0.3, float(10 ** rng.uniform(0.0, 2.0))
        )
        try:
            p = full.prepare(q, rng.normal(size=3) * 15.0, band, "full")  # a hand force [N]
        except Exception:  # noqa: BLE001 - a pose the planner refuses: draw another
            continue
        if p.clamp or not is_stable(p.d_hi, p.coupling, margin):
            continue
        w = acting(p.band_direction @ p.jacobian, p.jacobian)
        b = 1.0 / band.stiffness
        if not compliance_only(p.d_hi, p.coupling, w) < b:
            continue
        previous = Previous(rng.choice([0.0, 600.0], 4), rng.choice([0.0, 600.0], 4))
        terms = smooth_terms(p, LeastChange(previous, rho=0.0))
        preferred = np.minimum(np.maximum(terms.t - terms.beta_rho / (2.0 * terms.cc), p.d_lo), p.d_hi)
        if not compliance_only(preferred, p.coupling, w) < b:
            continue  # the convex case
        problem = AlongProblem(w=w, h=p.coupling, b=b, lo=p.d_lo, hi=p.d_hi, margin=margin)
        starts = _starts(full, p, problem, preferred)
        args = (terms.cc, terms.t, terms.beta_rho, w)
        kw = {"h": p.coupling, "b": b, "lo": p.d_lo, "hi": p.d_hi, "starts": starts}
        plain = least_change.least_change(*args, **kw)
        if not (plain.converged and is_stable(plain.d, p.coupling, margin)):
            continue
        ours = least_change.least_change(*args, **kw, margin=margin)
        assert ours.converged
        np.testing.assert_allclose(ours.d, plain.d, rtol=1e-7)
        compared += 1
    assert compared >= 10, compared
