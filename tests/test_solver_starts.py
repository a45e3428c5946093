"""The solvers' starts and shortcuts change the work, not the answer (issue 28, item 5).

* smooth's convex solve reaches the same optimum from the least-pressure plan, the box's softest
  end and its stiffest end (it stalled from both ends before);
* the exact box QP of the full model's matrix match against proxsuite;
* the stiffness bounds evaluated together against one at a time;
* a smooth plan cut at its deadline carries a plan that meets the target, never nothing.
"""

from __future__ import annotations

import itertools
import math
import struct

import numpy as np
import pytest

from exoserve.deadline import Deadline, TimedOut, within
from exoserve.planning import least_change, least_pressure_coupled
from exoserve.planning.direction import AlongProblem, solve_smooth
from exoserve.planning.matrix import _primal_active_set, box_qp
from exoserve.planning.objectives import LeastChange, smooth_terms
from exoserve.planning.planner import Planner
from exoserve.planning.plans import Previous
from exoserve.planning.problem import AtLeastAlong, acting, at_least
from exoserve.planning.qp import QPSolvers
from exoserve.planning.targets import BandTarget
from exoserve.stiffness.exoskeleton import Exoskeleton
from exoserve.stiffness.joint_space import compliance_only, is_stable
from tests.bits import bits
from tests.conftest import random_q


@pytest.fixture(scope="module")
def full():
    return Planner(Exoskeleton.default().arm("right"))


def _band_point(full, rng, stiffness):
    """(prepared point, band target, w) of a band plan at a random pose, its anchor about 0.3 m
    from the hand, its stiffness from ``stiffness()`` [N/m]; None where the planner refuses the
    pose, a joint is clamped or the stiffest plan is unstable."""
    q = random_q(full.arm, rng)
    hand = full.arm.kinematics(q).position
    band = BandTarget(hand + rng.normal(size=3) * 0.3, stiffness())
    try:
        p = full.prepare(q, None, band, "full")
    except Exception:  # noqa: BLE001 - a pose the planner refuses: draw another
        return None
    if p.clamp or not is_stable(p.d_hi, p.coupling):
        return None
    return p, band, acting(p.band_direction @ p.jacobian, p.jacobian)


def _smooth_problems(full, count: int, seed: int):
    """(terms, problem, beta) of smooth band plans from previous all at 0 kPa (the convex case:
    the preferred point too soft) at random poses."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        drawn = _band_point(full, rng, lambda: float(10 ** rng.uniform(1.0, 3.0)))
        if drawn is None:
            continue
        p, band, w = drawn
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


def test_box_qp_from_any_face_settles_on_the_same_answer():
    """A start face (Gauss-Newton's last) changes the active set's path, not its answer; the
    face handed back is the one the minimiser lies on (held exactly at the bounds it names)."""
    rng = np.random.default_rng(28)
    for _ in range(300):
        a = rng.normal(size=(6, 4)) * 10 ** rng.uniform(-2, 2, 4)
        hess, g = a.T @ a, a.T @ rng.normal(size=6)
        lo, hi = -(10 ** rng.uniform(-3, 0, 4)), 10 ** rng.uniform(-3, 0, 4)
        cold = box_qp(hess, g, lo, hi)
        face = rng.integers(-1, 2, 4).tolist()
        warm = box_qp(hess, g, lo, hi, face)
        np.testing.assert_allclose(warm, cold, rtol=1e-9, atol=1e-12 * float(np.max(hi - lo)))
        for i, role in enumerate(face):
            if role:
                assert warm[i] == (hi[i] if role == 1 else lo[i])
            else:
                assert lo[i] <= warm[i] <= hi[i]


def _every_face_minimum(hess, g, lo, hi):
    """The box QP's minimiser by brute force: each of the 3^n faces' stationary point, the
    least one inside the box (the oracle, written out apart from box_qp's own enumeration)."""
    n = g.size
    best, best_x = np.inf, None
    for roles in itertools.product((-1, 0, 1), repeat=n):
        free = [i for i in range(n) if roles[i] == 0]
        x = np.where(np.array(roles) == 1, hi, lo).astype(float)
        if free:
            fixed = [i for i in range(n) if roles[i] != 0]
            rhs = -g[free] - hess[np.ix_(free, fixed)] @ x[fixed]
            try:
                x[free] = np.linalg.solve(hess[np.ix_(free, free)], rhs)
            except np.linalg.LinAlgError:
                continue
        tol = 1e-12 * (hi - lo)
        if np.all(x >= lo - tol) and np.all(x <= hi + tol):
            value = 0.5 * x @ hess @ x + g @ x
            if value < best:
                best, best_x = value, np.clip(x, lo, hi)
    return best_x


# One Gauss-Newton step of bench body matrix:50010 (its 11th): from the face all at hi, the
# quick active set cycles (a multiplier at rounding level beside bounds at 0), as at all 60 steps.
_STEP_50010 = (
    [
        [5086.735895447002, 7312.886882235656, 4845.203184269131, 1711.0723130541305],
        [7312.886882235656, 10572.403865531362, 6924.119097513165, 2478.2037598825964],
        [4845.203184269131, 6924.119097513165, 4644.496299616125, 1616.9734751224212],
        [1711.0723130541305, 2478.2037598825964, 1616.9734751224212, 581.2459151097922],
    ],
    [-0.31235623541062035, -0.846246470626805, -0.2230841052232046, -0.24170437810585366],
    [-0.10463087855961084, -0.010233837737514843, -0.08211901021327714, -0.049105302213207136],
    [0.1785609942325312, 0.0, 0.185027027933732, 0.0],
)


def _ill_conditioned_box_qp(rng):
    """Box QPs like the full model's matrix steps: columns scaled over six decades, half the
    upper bounds at 0 (joints at their softest), the gradient over four decades."""
    a = rng.normal(size=(6, 4)) * 10 ** rng.uniform(-3, 3, 4)
    lo, hi = -(10 ** rng.uniform(-3, 0, 4)), 10 ** rng.uniform(-3, 0, 4)
    hi[rng.random(4) < 0.5] = 0.0
    return a.T @ a, a.T @ rng.normal(size=6) * 10 ** rng.uniform(-2, 2), lo, hi


def _settle(hess, g, lo, hi):
    """box_qp's primal active set alone, on its ridged Hessian (None where it did not end)."""
    ridge = 1e-13 * float(np.max(np.diag(hess)))
    hl = (hess + ridge * np.eye(g.size)).tolist()
    settled = _primal_active_set(hl, g.tolist(), lo.tolist(), hi.tolist(), 1e-12 * float(np.max(np.abs(g))))
    return None if settled is None else np.clip(np.array(settled[0]), lo, hi)


def _check_least(hess, g, lo, hi, x):
    ridge = 1e-13 * float(np.max(np.diag(hess)))
    want = _every_face_minimum(hess + ridge * np.eye(g.size), g, lo, hi)
    f_want = 0.5 * want @ hess @ want + g @ want
    scale = max(abs(f_want), float(np.max(np.abs(g))) * float(np.max(hi - lo)), 1e-300)
    assert np.all(x >= lo) and np.all(x <= hi)
    assert 0.5 * x @ hess @ x + g @ x <= f_want + 1e-9 * scale


def test_box_qp_where_its_quick_active_set_cycles_is_the_least_face_minimum():
    """Where the quick active set cycles, the primal active set (feasible steps, one bound at a
    time) settles the step: the least of every face's stationary point (brute force), for the
    recorded matrix:50010 step and for random ill-conditioned steps from the faces Gauss-Newton
    starts them on (all at hi, all at lo, any)."""
    hess, g, lo, hi = (np.array(v) for v in _STEP_50010)
    settled = _settle(hess, g, lo, hi)
    assert settled is not None
    _check_least(hess, g, lo, hi, settled)
    _check_least(hess, g, lo, hi, box_qp(hess, g, lo, hi, [1, 1, 1, 1]))
    rng = np.random.default_rng(50010)
    for _ in range(300):
        hess, g, lo, hi = _ill_conditioned_box_qp(rng)
        for face in ([1] * 4, [-1] * 4, rng.integers(-1, 2, 4).tolist()):
            _check_least(hess, g, lo, hi, box_qp(hess, g, lo, hi, face))
        settled = _settle(hess, g, lo, hi)
        assert settled is not None
        _check_least(hess, g, lo, hi, settled)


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


def _bounds_problems(full, count: int, seed: int):
    """Stiffness lower bounds along 1-6 directions (the first along the band) at the smooth
    problems' poses, each with the margin 0, a half and 0.9 of the stiffest plan's:
    (terms, problem, beta, ws, bs, margin, the barrier's keyword arguments)."""
    rng = np.random.default_rng(seed)
    for terms, pr, beta in _smooth_problems(full, count, seed):
        ws = np.vstack([pr.w] + [pr.w + rng.normal(size=4) * np.abs(pr.w).max() for _ in range(5)])
        ws = ws[: 1 + int(rng.integers(6))]
        bs = np.array([compliance_only(pr.hi, pr.h, w) for w in ws]) * rng.uniform(1.05, 4.0, len(ws))
        top = float(np.linalg.eigvalsh(pr.h + np.diag(pr.hi))[0])
        for margin in (0.0, 0.5 * top, 0.9 * top):
            if is_stable(pr.hi, pr.h, margin):
                kw = {"lo": pr.lo, "hi": pr.hi, "h": pr.h, "margin": margin, "start": pr.hi}
                yield terms, pr, beta, ws, bs, margin, kw


def test_the_plain_float_barrier_with_several_bounds_equals_the_general_one(full):
    """barrier.solve_bounds (floats; min_stiffness's solver) against barrier.solve with
    AtLeastAlong, 1-6 bounds, both objectives (total pressure; smooth's separable quadratic),
    with the stability margin binding or not: the same plan and the same verdict."""
    from exoserve.planning import barrier
    from exoserve.planning.problem import total_pressure

    compared = binds = 0
    for terms, pr, beta, ws, bs, margin, kw in _bounds_problems(full, 24, 33):
        for smooth in (False, True):
            scale = float(beta @ pr.hi)
            if smooth:
                cc, t, br = terms.cc, terms.t, terms.beta_rho
                q_scale = max(float(cc @ (pr.hi - pr.lo) ** 2), 1e-12)

                def value(d, cc=cc, t=t, br=br, q_scale=q_scale):
                    e = d - t
                    grad = (2.0 * cc * e + br) / q_scale
                    return (
                        (float(cc @ (e * e)) + float(br @ d)) / q_scale,
                        grad,
                        np.diag(2.0 * cc / q_scale),
                    )

                ours = barrier.solve_bounds(list(br), (list(cc), list(t), q_scale), ws, bs, **kw)
                general = barrier.solve(
                    value, AtLeastAlong(pr.h, ws, bs), pr.lo, pr.hi, h=pr.h, margin=margin, start=pr.hi
                )
            else:
                ours = barrier.solve_bounds(list(beta / scale), None, ws, bs, **kw)
                general = barrier.solve(
                    total_pressure(beta, scale),
                    AtLeastAlong(pr.h, ws, bs),
                    pr.lo,
                    pr.hi,
                    h=pr.h,
                    margin=margin,
                    start=pr.hi,
                )
            assert ours.converged == general.converged
            np.testing.assert_allclose(ours.d, general.d, rtol=1e-6, atol=1e-9)
            for w, b in zip(ws, bs, strict=True):  # every bound met
                assert compliance_only(ours.d, pr.h, w) <= b * (1.0 + 1e-9)
            compared += 1
            binds += margin > 0.0 and not is_stable(ours.d, pr.h, margin * 1.001)
    assert compared >= 60 and binds >= 5, (compared, binds)


def test_giving_up_starts_at_the_edge_of_stability_keeps_every_answer_that_keeps_the_margin(full):
    """Smooth's non-convex case (the preferred point too stiff) from far previous pressures: the
    search that gives up starts heading for the edge of stability from points that break the
    margin (least_change with ``margin``) answers as the search without it wherever that one's
    answer keeps the margin."""
    margin = 0.2
    compared = 0
    for args, kw, starts in _non_convex_problems(full, seed=32, margin=margin, draws=400):
        if compared >= 25:
            break
        plain = least_change.least_change(*args, **kw, starts=starts)
        if not (plain.converged and is_stable(plain.d, kw["h"], margin)):
            continue
        ours = least_change.least_change(*args, **kw, starts=starts, margin=margin)
        assert ours.converged
        np.testing.assert_allclose(ours.d, plain.d, rtol=1e-7)
        compared += 1
    assert compared >= 10, compared


def _non_convex_problems(full, seed: int, margin: float = 0.0, rhos=(0.0,), draws: int = 400):
    """(args, kw, starts) of smooth band plans at random poses with hand forces, from far
    previous pressures (each bundle at 0 or 600 kPa), where the preferred point is too stiff
    (least_change's multi-start case) and the stiffest plan keeps ``margin`` [N m/rad]; rho
    [kPa per kPa] drawn from ``rhos``; out of ``draws`` random draws."""
    from exoserve.planning.direction import _starts

    rng = np.random.default_rng(seed)
    arm = full.arm
    for _ in range(draws):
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
        rho = float(rng.choice(rhos)) if len(rhos) > 1 else rhos[0]
        terms = smooth_terms(p, LeastChange(previous, rho=rho))
        preferred = np.minimum(np.maximum(terms.t - terms.beta_rho / (2.0 * terms.cc), p.d_lo), p.d_hi)
        if not compliance_only(preferred, p.coupling, w) < b:
            continue  # the convex case
        problem = AlongProblem(w=w, h=p.coupling, b=b, lo=p.d_lo, hi=p.d_hi, margin=margin)
        starts = _starts(full, p, problem, preferred)
        args = (terms.cc, terms.t, terms.beta_rho, w)
        yield args, {"h": p.coupling, "b": b, "lo": p.d_lo, "hi": p.d_hi}, starts


# Two convex smooth solves replayed from random bench bodies (bench/bench_plan_cpu.py): from
# the least-pressure plan (phi = b) the primal-dual Newton method stood still (one joint free,
# its multiplier clamped at 0: no step) or crept (every step cut to ~1e-11) for all 60
# iterations, and the next start (the stiffest plan) converged in 7 and 10.
_STUCK_CONVEX = [
    {
        "c": [734.6543158157621, 150.54699412886458, 341.44472882684846, 127.91242859251203],
        "t": [23.65666299840671, 10.553169323654497, 39.24146935162231, 52.49787852721927],
        "beta": [595.0191297393478, 346.99400006485956, 432.11033629689706, 318.2866988123803],
        "w": [-0.056975156071508375, 0.4714397434049014, -0.03654710833115215, -0.2119261218198994],
        "h": [
            [2.4367369487599855, -0.0660795208795496, 0.6765555398743772, 0.007671214864848357],
            [-0.0660795208795496, 2.4367369487599855, -6.530533173601799e-20, -0.7131471840661547],
            [0.6765555398743772, -6.530533173601799e-20, 0.3796669552733227, -0.009256954673558828],
            [0.007671214864848357, -0.7131471840661547, -0.009256954673558828, 0.7131471840661548],
        ],
        "b": 0.005,
        "lo": [7.0412614947801435, 5.520876890044862, 5.76691242333269, 2.6017099996778943],
        "hi": [23.037151011389476, 67.18649164964256, 34.16571367570558, 71.11848145504203],
        "start": [7.0412614947801435, 67.18649164964256, 5.76691242333269, 32.3586622970172],
    },
    {
        "c": [204.30585220905715, 277.456231507439, 151.70450511577656, 125.35841467307853],
        "t": [45.7232854860349, 0.3176451472440184, 27.11711896927326, 2.4886282780312725],
        "beta": [376.70728598354555, 413.72518781486036, 332.9012665193521, 316.6777811484562],
        "w": [-0.09983065777960308, -0.5801527844966698, 0.0834284621593868, 0.3205025896748161],
        "h": [
            [-0.4831425608273322, -10.223097788391456, 2.2355297469769213, 3.8923710206259368],
            [-10.223097788391456, -6.182633321958245, -1.3479510313494325, 3.13325220037241],
            [2.2355297469769213, -1.3479510313494325, -5.964213102782978, -0.9793435119987717],
            [3.8923710206259368, 3.13325220037241, -0.9793435119987717, -4.590078588571901],
        ],
        "b": 0.024713443910837258,
        "lo": [9.036777828775683, 16.374829511639984, 3.670854672842739, 8.27922512475462],
        "hi": [43.69337902794414, 32.220755796762845, 58.77138730916448, 72.25546619160451],
        "start": [31.244874016445333, 32.220755796762845, 12.191101362007531, 37.961467267568],
    },
]


def _assert_a_plan_on_the_level_set(d: np.ndarray, x: dict) -> None:
    """d [N m/rad] meets phi = b [m/N], lies in the box and keeps the 0.2 N m/rad margin."""
    assert compliance_only(d, x["h"], x["w"]) == pytest.approx(x["b"], rel=1e-8)
    assert np.all(d >= x["lo"] * (1 - 1e-12)) and np.all(d <= x["hi"] * (1 + 1e-12))
    assert is_stable(d, x["h"], 0.2)


@pytest.mark.parametrize("case", range(len(_STUCK_CONVEX)))
def test_a_convex_smooth_start_that_stands_still_or_creeps_is_given_up_and_the_next_converges(case):
    """A start of smooth's convex solve that stands still (no step, no change of the
    multiplier) or creeps (every step cut below 1/100) is given up early, not after all 60
    iterations; smooth_convex then answers the optimum from its next start, the same D as the
    solve from the stiffest plan alone, and it is a KKT point: phi = b, in the box, stable."""
    from exoserve.planning.direction import smooth_convex
    from exoserve.planning.objectives import SmoothTerms

    x = {k: np.array(v) if k != "b" else v for k, v in _STUCK_CONVEX[case].items()}
    args = (x["c"], x["t"], x["beta"], x["w"])
    kw = {"h": x["h"], "b": x["b"], "lo": x["lo"], "hi": x["hi"], "margin": 0.2}
    stuck = least_change.least_change_convex(*args, **kw, start=x["start"])
    assert not stuck.converged
    assert stuck.iterations < least_change._MAX_NEWTON // 2  # given up, not run out
    alone = least_change.least_change_convex(*args, **kw, start=x["hi"])
    assert alone.converged
    terms = SmoothTerms(cc=x["c"], t=x["t"], beta_rho=x["beta"])
    problem = AlongProblem(w=x["w"], h=x["h"], b=x["b"], lo=x["lo"], hi=x["hi"], margin=0.2)
    case_ = smooth_convex(terms, problem, [x["start"]])
    assert case_.convex and case_.solution is not None and case_.solution.converged
    np.testing.assert_allclose(case_.solution.d, alone.d, rtol=1e-9)
    d = case_.solution.d
    _assert_a_plan_on_the_level_set(d, x)


# A non-convex smooth solve replayed from a random bench body (bench/bench_plan_cpu.py,
# direction:60, margin 0.2): from the preferred point (the first start) the whole Newton step
# after a bound's release was refused by the merit (its penalty had grown to 1e8) and one
# correction back onto phi = b was not enough, so the start crept at 1/8-1/16 of each step
# and was given up at its 25th iteration; the stiffest start's faces cycled (no step) for 13
# iterations. 17 starts took 28 ms of CPU.
_CREPT = {
    "c": [196.42172784256752, 178.21154892826064, 214.5712940848834, 326.90210295106397],
    "t": [11.159088676466293, 15.32029618515175, 44.17628505573992, 7.132852147914049],
    "beta": [372.4979591440642, 362.58882773848694, 368.7410593327402, 425.3261012262281],
    "w": [-0.2858860341689435, 0.2834026818655988, -0.24180180141845958, -0.20308190387157135],
    "h": [
        [2.160885910065636, -1.5078093483327542, 0.5147404208055739, 0.43231466450468514],
        [-1.5078093483327542, 2.26075667759265, -0.08970640969265413, -0.34121352175972114],
        [0.5147404208055739, -0.08970640969265413, 0.3570177056583619, 0.18025213488968495],
        [0.43231466450468514, -0.34121352175972114, 0.18025213488968495, 0.22493052813732542],
    ],
    "b": 0.02127697918300783,
    "lo": [3.1792577578732804, 3.74186666317422, 3.7201608004961213, 6.481946596528693],
    "hi": [50.41585754951889, 55.030643410851255, 44.885912896840686, 34.598098718464534],
    "preferred": [10.210879017495616, 14.302997278545963, 43.31703437893022, 6.482311668995965],
}


def _crept():
    x = {k: np.array(v) if k != "b" else v for k, v in _CREPT.items()}
    return (
        (x["c"], x["t"], x["beta"], x["w"]),
        {
            "h": x["h"],
            "b": x["b"],
            "lo": x["lo"],
            "hi": x["hi"],
            "margin": 0.2,
        },
        x,
    )


def test_a_start_whose_whole_step_needs_several_corrections_converges(monkeypatch):
    """The replayed start converges (to a KKT point on phi = b, in the box, stable) where one
    correction of a refused whole step left it creeping; its optimum is the multi-start's."""
    args, kw, x = _crept()
    sol = least_change._kkt_newton(*args, **kw, start=x["preferred"])
    assert sol.converged
    d = sol.d
    _assert_a_plan_on_the_level_set(d, x)
    best = least_change.least_change(*args, **kw, starts=[x["preferred"], x["hi"]])
    assert best.value == pytest.approx(sol.value, rel=1e-9)
    monkeypatch.setattr(least_change, "_CORRECTIONS", 1)  # the one correction of before
    assert not least_change._kkt_newton(*args, **kw, start=x["preferred"]).converged


def test_a_start_whose_faces_cycle_without_a_step_is_given_up_at_once():
    """From the stiffest plan of the replayed problem the method, after one step, only moves
    joints on and off their bounds: it is given up once a face comes back, before the
    _NO_STEP count runs out (it ran out at the 16th iteration before)."""
    args, kw, x = _crept()
    sol = least_change._kkt_newton(*args, **kw, start=x["hi"])
    assert not sol.converged
    assert sol.iterations < least_change._NO_STEP


def test_the_shared_search_answers_the_best_of_its_starts_run_alone(full):
    """least_change gives up starts that repeat another's path: one as close as 1e-4 to an
    earlier start, one that reaches a face's stationary point where an earlier start released
    a bound, one within 1e-3 of an optimum found. Against every start run alone (nothing
    shared), its optimum is the best of theirs (or better), and it converges wherever one of
    them does."""
    compared = 0
    problems = itertools.islice(_non_convex_problems(full, seed=2801, rhos=(0.0, 1e-3), draws=3000), 60)
    for args, kw, starts in problems:
        alone = [least_change._kkt_newton(*args, **kw, start=s) for s in starts]
        best_alone = min((s.value for s in alone if s.converged), default=np.inf)
        ours = least_change.least_change(*args, **kw, starts=starts)
        assert ours.converged == np.isfinite(best_alone)
        if ours.converged:
            assert ours.value <= best_alone * (1.0 + 1e-9)
            assert compliance_only(ours.d, kw["h"], args[3]) == pytest.approx(kw["b"], rel=1e-8)
            compared += 1
    assert compared >= 25, compared


def test_soften_set_lands_on_phi_equal_b_from_the_stiff_side(full):
    """soften_set's regula falsi finds the tau of a bisection run to 2^-50 (within 1e-5 of the
    joints' range), with phi at most b and within 1e-9 of it (or a bracket 2^-20 wide)."""
    from exoserve.planning.small_linalg import floats, phi_factor

    checked = 0
    problems = itertools.islice(_non_convex_problems(full, seed=2802, rhos=(0.0, 1e-3), draws=3000), 10)
    for args, kw, _ in problems:
        w, h, b, lo = args[3], kw["h"], kw["b"], kw["lo"]
        base = np.minimum(np.maximum(args[1], lo), kw["hi"])  # the preferred point (rho 0) or near
        if not compliance_only(base, h, w) < b:
            continue
        for joints in [(0,), (1, 2), (0, 1, 2, 3)]:
            d = least_change.soften_set(joints, base, w, h=h, b=b, lo=lo)
            gap = np.where(np.isin(np.arange(4), joints), base - lo, 0.0)
            low, top = 1.0, 0.0  # the reference: bisection
            if phi_factor(floats(base - gap), floats(h), floats(w))[0] < b:
                assert d is None
                continue
            for _ in range(50):
                mid = 0.5 * (low + top)
                if phi_factor(floats(base - mid * gap), floats(h), floats(w))[0] > b:
                    low = mid
                else:
                    top = mid
            assert d is not None
            phi = compliance_only(d, h, w)
            assert phi <= b * (1.0 + 1e-12)
            np.testing.assert_allclose(d, base - top * gap, rtol=0, atol=1e-5 * float(np.max(kw["hi"] - lo)))
            checked += 1
    assert checked >= 10, checked


# A convex smooth solve replayed from a random bench body (bench/bench_plan_cpu.py, direction:2852,
# previous all at 0 kPa, margin 0.2), from the stiffest plan: the first multiplier estimate was
# 1e8 and the merit's penalty with it, so every whole step that left phi = b by a little was
# refused; the solve crept at 1/32-1/64 of each step for all 60 iterations and the plan fell back
# to least pressure with the margin.
_CREPT_CONVEX = {
    "c": [156.48311858790447, 581.0809102443716, 341.44472882684846, 144.40282494715055],
    "t": [2.5644449474879916, 2.487906195011359, 2.6314796278374715, 2.8521877844449497],
    "beta": [350.39875265849287, 540.9421434194368, 432.11033629689706, 328.48528305350044],
    "w": [0.23971748189920355, 0.17957526267845192, -0.03849388912228262, -0.3479628855058603],
    "h": [
        [-2.2691974621240716, 0.9849236158386089, -1.5805089947261934, 1.9757897504555135],
        [0.9849236158386089, -0.3539727484348969, -0.21200841132556658, 2.1497213748994786],
        [-1.5805089947261934, -0.21200841132556658, -1.589515788104005, 1.8364766832506518],
        [1.9757897504555135, 2.1497213748994786, 1.8364766832506518, -1.408399989285368],
    ],
    "b": 0.05812032814272306,
    "lo": [3.4826264646141567, 2.5003645364625187, 2.6451494996107066, 3.306707577185916],
    "hi": [63.56342478165444, 27.605811698149193, 35.697943336250844, 61.0300895319978],
    "start": [63.56342478165444, 27.605811698149193, 35.697943336250844, 61.0300895319978],
}


def test_a_convex_start_whose_whole_step_needs_corrections_converges(monkeypatch):
    """The replayed convex solve converges to a KKT point (phi = b, in the box, keeping the
    margin) with the whole step corrected back onto phi = b; without corrections it runs out
    of iterations, unconverged."""
    x = {k: np.array(v) if k != "b" else v for k, v in _CREPT_CONVEX.items()}
    args = (x["c"], x["t"], x["beta"], x["w"])
    kw = {"h": x["h"], "b": x["b"], "lo": x["lo"], "hi": x["hi"], "margin": 0.2}
    sol = least_change.least_change_convex(*args, **kw, start=x["start"])
    assert sol.converged
    d = sol.d
    _assert_a_plan_on_the_level_set(d, x)
    monkeypatch.setattr(least_change, "_CORRECTIONS", 0)
    assert not least_change.least_change_convex(*args, **kw, start=x["start"]).converged


# Smooth convex solves replayed from random bench bodies (bench/bench_plan_cpu.py, margin 0.2):
# direction:1211 (c_1 = 0: a joint without a preferred change), whose solve from the stiffest
# plan (its first multiplier estimate 1e8) stepped to the edge of stability and crept along it,
# converging only at its 60th step; and direction:1051, whose solves from every start converged
# onto a point on the edge of stability with phi = 1.7 b, for all 60 steps each.
_SLOW_CONVEX = {
    "1211": {
        "c": [153.72760134160723, 0.0, 129.84330471895368, 160.05578472552708],
        "t": [3.1549503305794357, 0.0, 76.34319472265946, 58.32271317599937],
        "beta": [348.82241752231005, 0.0, 319.497688710669, 337.8812884639943],
        "w": [0.328734222330609, -0.05728596468197135, 0.2303517191939804, -0.03366755217333564],
        "h": [
            [-7.30840533672037, 2.797709739094475, -4.4255266528223, 1.3144386536618924],
            [2.797709739094475, -10.412111199950841, 4.1044645941142255, 6.91161507308413],
            [-4.4255266528223, 4.1044645941142255, -4.4255266528223, 1.3144386536618924],
            [1.3144386536618924, 6.91161507308413, 1.3144386536618924, -9.704489468796273],
        ],
        "b": 0.13339291550225768,
        "lo": [7.043621348145869, 18.708436170083548, 3.4160887888769103, 4.4162253684333805],
        "hi": [60.38194028327781, 18.708436170083548, 69.73725842088926, 53.87928403360847],
    },
    "1051": {
        "c": [786.0062808911359, 550.836428681839, 131.9034084214664, 272.06957213736166],
        "t": [-1.480280445473751, 3.151229591591178, 2.1252153793354536, -0.6710480574294957],
        "beta": [0.5580110226691475, 0.4828896705257376, 0.29246853864697264, 0.3635148290799849],
        "w": [-0.23141963307562777, 0.0, -0.13244758563414782, 0.19420285144933908],
        "h": [
            [-3.032716609409034, 3.993905266780967, -2.0528552182219744, 0.9389172686844753],
            [3.993905266780967, -6.514434962728075, 1.43863105427953, 4.4344991742133235],
            [-2.0528552182219744, 1.43863105427953, 0.48544531508748, 2.6840810522032164],
            [0.9389172686844753, 4.4344991742133235, 2.6840810522032164, -4.515324360393318],
        ],
        "b": 0.037840095644667775,
        "lo": [14.981215648412379, 3.214839404757501, 4.402503934993444, 10.323660171864239],
        "hi": [19.866926028199938, 29.026076168015674, 65.45028551290991, 36.117555546476204],
    },
}


def _slow_convex(name: str, margin: float = 0.2):
    from exoserve.planning.objectives import SmoothTerms

    x = {k: np.array(v) if k != "b" else v for k, v in _SLOW_CONVEX[name].items()}
    terms = SmoothTerms(cc=x["c"], t=x["t"], beta_rho=x["beta"])
    problem = AlongProblem(w=x["w"], h=x["h"], b=x["b"], lo=x["lo"], hi=x["hi"], margin=margin)
    args = (x["c"], x["t"], x["beta"], x["w"])
    kw = {"h": x["h"], "b": x["b"], "lo": x["lo"], "hi": x["hi"], "margin": margin}
    return terms, problem, args, kw, x


def test_the_convex_solve_starts_on_phi_equal_b_between_the_stiffest_and_the_preferred_plan():
    """smooth_convex's first own start is the stiffest plan softened toward the preferred point
    until phi = b: from it the replayed solve converges within a few steps, to the optimum the
    solve from the stiffest plan reaches only at its last steps (without the margin, where
    nothing gives that start up), a KKT point on phi = b that keeps the margin."""
    from exoserve.planning.direction import _segment_start, smooth_convex

    terms, problem, args, kw, x = _slow_convex("1211")
    case = smooth_convex(terms, problem)
    assert case.convex and case.solution is not None
    seg = _segment_start(problem, case.preferred)
    assert seg is not None
    assert compliance_only(seg, x["h"], x["w"]) <= x["b"] * (1 + 1e-8)  # from the stiff side
    assert np.all(seg >= case.preferred) and np.all(seg <= x["hi"])
    assert case.solution.iterations <= 6
    slow = least_change.least_change_convex(*args, **dict(kw, margin=0.0), start=x["hi"])
    assert slow.converged and slow.iterations >= 40  # the defect: from the stiffest plan
    np.testing.assert_allclose(case.solution.d, slow.d, rtol=1e-8)
    _assert_a_plan_on_the_level_set(case.solution.d, x)


def test_a_convex_start_that_heads_for_the_edge_of_stability_is_given_up(monkeypatch):
    """From points that break the margin, steps that fail to halve |phi - b| again and again
    (the replayed solve converged onto the edge of stability, phi = 1.7 b there) give the
    start up early; without that test it ran all 60 steps and still did not converge, so the
    answer (no convex solution: the caller's general method, then the fallback) is the same."""
    from exoserve.planning.direction import smooth_convex

    terms, problem, args, kw, x = _slow_convex("1051")
    for start in (x["hi"], None):
        if start is None:
            from exoserve.planning.direction import _segment_start

            start = _segment_start(problem, smooth_convex(terms, problem).preferred)
        sol = least_change.least_change_convex(*args, **kw, start=start)
        assert not sol.converged and sol.iterations < 15
        monkeypatch.setattr(least_change, "_EDGE", (0.5, 10**9))
        crept = least_change.least_change_convex(*args, **kw, start=start)
        assert not crept.converged and crept.iterations == least_change._MAX_NEWTON
        monkeypatch.undo()
    assert smooth_convex(terms, problem).solution is None


def test_with_a_too_soft_preferred_point_every_least_change_optimum_is_the_convex_one(full):
    """Where the preferred point is too soft, every KKT point of phi = b in the box is the
    convex problem's optimum (the reason smooth answers the margin fallback at once where that
    optimum breaks the margin): the general method from the stiffest plan, the preferred
    point and every joint softened alone from the stiffest plan converges, where it does, to
    the convex solve's optimum."""
    from exoserve.planning.direction import smooth_convex

    checked = 0
    for terms, problem, _ in _smooth_problems(full, 12, seed=2807):
        case = smooth_convex(terms, problem)
        assert case.convex and case.solution is not None
        args = (terms.cc, terms.t, terms.beta_rho, problem.w)
        kw = {"h": problem.h, "b": problem.b, "lo": problem.lo, "hi": problem.hi}
        starts = [problem.hi, case.preferred]
        for j in range(4):
            s = least_change.soften_set((j,), problem.hi, problem.w, h=problem.h, b=problem.b, lo=problem.lo)
            if s is not None:
                starts.append(s)
        for start in starts:
            sol = least_change._kkt_newton(*args, **kw, start=start)
            if sol.converged:
                checked += 1
                assert sol.value == pytest.approx(case.solution.value, rel=1e-7)
                np.testing.assert_allclose(sol.d, case.solution.d, rtol=1e-5, atol=1e-6)
    assert checked >= 12


def _margin_problems(full, count: int, seed: int):
    """(beta, w, h, b, lo, hi, margin, soft, cheap) of random band plans where the stability
    margin binds as in direction._least_pressure_with_margin: the least-pressure plan that keeps
    the margin (barrier.solve_along) is stiffer than the target, the softest plan with the margin
    softer, so the target is planned on the margin (stability_margin.least_pressure_reaching)."""
    from exoserve.planning import barrier, stability_margin

    rng = np.random.default_rng(seed)
    out = []
    for _ in range(4000):
        if len(out) >= count:
            break
        drawn = _band_point(full, rng, lambda: 100.0)
        if drawn is None:
            continue
        p, _, w = drawn
        h, lo, hi = p.coupling, p.d_lo, p.d_hi
        top = float(np.linalg.eigvalsh(h + np.diag(hi))[0])  # the margin at the stiffest plan
        margin = top * float(rng.uniform(0.3, 0.95))
        if is_stable(lo, h, margin):
            continue  # the margin does not bind anywhere in the box
        soft = stability_margin.softest_with_margin(w, h, lo, hi, margin)
        phi_hi = compliance_only(hi, h, w)
        b = phi_hi + float(rng.uniform(0.05, 0.95)) * (soft.value - phi_hi)
        along = barrier.solve_along(p.beta, w, h, b=b, lo=lo, hi=hi, margin=margin, start=hi)
        if not (along.converged and compliance_only(along.d, h, w) < b * (1.0 - 1e-6)):
            continue  # the least-pressure plan with the margin reaches the target: no reaching
        out.append((p.beta, w, h, b, lo, hi, margin, soft.d, along.d))
    return out


def _assert_on_the_margin(d, h, w, b, lo, hi, margin) -> None:
    """A reaching answer: strictly inside the stability margin, on phi = b, in the box."""
    assert is_stable(d, h, margin)
    assert compliance_only(d, h, w) == pytest.approx(b, rel=1e-9)
    assert np.all(d >= lo) and np.all(d <= hi)


def test_the_finish_of_the_reaching_barrier_lands_on_its_optimum_or_a_cheaper_one(full, monkeypatch):
    """least_pressure_reaching (not convex) with the active-set Newton finish against its barrier
    alone (the finish off): the same local optimum, or one that costs less pressure, never more;
    on phi = b and strictly inside the margin; converged both ways; fewer Newton steps in all
    (the barrier took 60 steps a centring without converging on some plans, 300 in all)."""
    from exoserve.planning import stability_margin

    problems = _margin_problems(full, 30, 35)
    assert len(problems) >= 20, len(problems)
    same = steps_on = steps_off = 0
    for beta, w, h, b, lo, hi, margin, soft, cheap in problems:
        kw = {"lo": lo, "hi": hi, "margin": margin, "soft": soft, "cheap": cheap}
        monkeypatch.setattr(stability_margin, "_FINISH_GAP", 0.0)
        off = stability_margin.least_pressure_reaching(beta, w, h, b, **kw)
        monkeypatch.setattr(stability_margin, "_FINISH_GAP", 1e-2)
        on = stability_margin.least_pressure_reaching(beta, w, h, b, **kw)
        assert on.converged and off.converged
        assert float(beta @ on.d) <= float(beta @ off.d) * (1.0 + 1e-12)
        _assert_on_the_margin(on.d, h, w, b, lo, hi, margin)
        same += float(np.max(np.abs(on.d - off.d))) <= 1e-6
        steps_on += on.iterations
        steps_off += off.iterations
    assert same >= 0.9 * len(problems), (same, len(problems))
    assert steps_on < 0.9 * steps_off, (steps_on, steps_off)


def test_the_reaching_barrier_factors_each_point_once(full, monkeypatch):
    """least_pressure_reaching: its Newton step's gradient and Hessian come from the factors of
    D + H - m I and D + H the line search found at the point it accepted (the step's terms
    factored them again: ~2 of its ~6 factorisations a step), and a centring that starts where
    the last one stopped reuses the step's terms there (they do not depend on t). Every
    factorisation of D + H - m I, D + H or the Newton matrix outside the segment's moves (the
    bisection, whose last midpoints round to one point, and Newton's move of the answer onto
    phi = b) is counted by the point it factors: one repeat a solve at most (its start, the
    bisection's point, is the barrier's first evaluation)."""
    import sys

    from exoserve.planning import stability_margin

    seen: dict[tuple, int] = {}

    def counting(real, tag):
        def wrapped(*args):
            m, d = (args[0], args[1]) if tag == "chol" else (args[1], args[0])
            if sys._getframe(1).f_code.co_name not in ("_toward", "_onto_level"):
                key = (tag if tag != "chol" else "chol", tuple(map(tuple, m)), tuple(d))
                seen[key] = seen.get(key, 0) + 1
            return real(*args)

        return wrapped

    for name, tag in (("cholesky", "chol"), ("phi_factor", "phi")):
        monkeypatch.setattr(stability_margin, name, counting(getattr(stability_margin, name), tag))
    problems = _margin_problems(full, 20, 37)
    assert len(problems) >= 15, len(problems)
    steps = 0
    for beta, w, h, b, lo, hi, margin, soft, cheap in problems:
        seen.clear()
        sol = stability_margin.least_pressure_reaching(
            beta, w, h, b, lo=lo, hi=hi, margin=margin, soft=soft, cheap=cheap
        )
        assert sol.converged
        steps += sol.iterations
        repeats = sum(count - 1 for count in seen.values())
        assert repeats <= 1, repeats
    assert steps > 20 * len(problems)  # (the barrier ran: its steps were counted)


def test_the_finish_of_the_convex_barrier_changes_the_work_not_the_answer(full, monkeypatch):
    """barrier.solve_bounds with a linear objective (solve_along; min_stiffness's 1-6 bounds),
    with the active-set Newton finish and its first t at 10x against the barrier alone from 1x:
    the same plans (convex: one optimum), every bound met and the margin kept strictly, and
    fewer Newton steps in all."""
    from exoserve.planning import barrier

    compared = steps_on = steps_off = binds = 0
    for _, pr, beta, ws, bs, margin, kw in _bounds_problems(full, 24, 37):
        linear = list(beta / float(beta @ pr.hi))
        monkeypatch.setattr(barrier, "_FINISH_GAP", 0.0)
        monkeypatch.setattr(barrier, "_T0", 1.0)
        off = barrier.solve_bounds(linear, None, ws, bs, **kw)
        monkeypatch.setattr(barrier, "_FINISH_GAP", 1e-2)
        monkeypatch.setattr(barrier, "_T0", 10.0)
        on = barrier.solve_bounds(linear, None, ws, bs, **kw)
        assert on.converged and off.converged
        np.testing.assert_allclose(on.d, off.d, rtol=1e-7, atol=1e-9)
        assert is_stable(on.d, pr.h, margin)
        for w, b in zip(ws, bs, strict=True):  # (met as the barrier computes it: to rounding here)
            assert compliance_only(on.d, pr.h, w) <= b * (1.0 + 1e-12)
        compared += 1
        binds += margin > 0.0 and not is_stable(on.d, pr.h, margin * 1.001)
        steps_on += on.iterations
        steps_off += off.iterations
    assert compared >= 40 and binds >= 5, (compared, binds)
    assert steps_on < 0.8 * steps_off, (steps_on, steps_off)


# band:3485 of bench/bench_plan_cpu.py: joint 1 pinned (lo = hi), the margin binds in the box
_PINNED = {
    "w": [-0.189219783747972, 0.29648285997696755, 0.29263461869441587, -0.17433564360109882],
    "h": [
        [-4.262962956281284, -4.3030063383937485, 4.893938455262142, 1.3874249362313267],
        [-4.3030063383937485, -12.40910413162241, -0.38063367782627855, 6.9247544302327375],
        [4.893938455262142, -0.38063367782627855, -6.655813977465235, 0.08066753850956064],
        [1.3874249362313267, 6.9247544302327375, 0.08066753850956064, -7.064867873664433],
    ],
    "lo": [3.3890940975297346, 18.708436170083548, 4.135180069961395, 7.190243098918147],
    "hi": [68.8786469198089, 18.708436170083548, 40.336969465159896, 41.64076833646825],
}


def test_a_pinned_joints_double_eigenvalue_curve_is_one_candidate_and_the_softest_plan_is_found():
    """The curve where lambda_min(D + H) = margin is double, parametrised by a pinned joint
    (lo_i = hi_i), is one point: the scan's 96 copies of it were each a local maximum and each
    zoomed on (288 candidates from 3 such curves). Now each candidate once; and the softest plan
    is still the brute force's (tests/oracles.py: a scan of the stable set's boundary, SLSQP)."""
    from exoserve.planning import stability_margin
    from tests import oracles

    w, h, lo, hi = (np.array(_PINNED[k]) for k in ("w", "h", "lo", "hi"))
    margin = 0.2
    assert not is_stable(lo, h, margin)  # the margin binds
    cands = stability_margin._corank2_candidates(w, h, lo, hi, margin)
    assert cands.shape[0] == np.unique(cands, axis=0).shape[0], cands.shape
    soft = stability_margin._softest_with_margin(w, h, lo, hi, margin)
    assert is_stable(soft.d, h, margin)
    phi_brute, _ = oracles.softest_with_margin(w, h, lo, hi, margin, np.random.default_rng(5))
    assert soft.value >= phi_brute * (1.0 - 1e-9)


def test_the_curves_compliance_is_the_solves():
    """_curve_compliances (a Cholesky written out over all rows at once) gives the batched
    solve's phi where D + H is positive definite and -inf where it is not, or a row is NaN or
    outside the box."""
    from exoserve.planning import stability_margin

    rng = np.random.default_rng(11)
    seen_not_pd = 0
    for _ in range(50):
        a = rng.normal(size=(4, 4))
        h = a @ a.T * rng.uniform(0.1, 10.0) - np.diag(rng.uniform(0.0, 20.0, 4))
        h = 0.5 * (h + h.T)
        d = rng.uniform(0.0, 60.0, size=(200, 4))
        d[::17] = np.nan
        w = rng.normal(size=4) * 0.3
        lo, hi = np.full(4, 1.0), np.full(4, 55.0)
        ref = stability_margin._compliances_in_box(d, h, w, lo, hi)
        got = stability_margin._curve_compliances(d, h, w, lo, hi)
        inside = np.all((d >= lo) & (d <= hi), axis=1)
        pd = np.zeros(d.shape[0], bool)
        pd[inside] = np.linalg.eigvalsh(h + d[inside][:, :, None] * np.eye(4))[:, 0] > 0.0
        seen_not_pd += int(np.sum(inside & ~pd))
        assert np.all(np.isneginf(got[~pd]))
        np.testing.assert_allclose(got[pd], ref[pd], rtol=1e-9)
    assert seen_not_pd > 0  # (the -inf branch was exercised)


# band:4919 of bench/bench_plan_cpu.py: the target planned on the margin
_FAR_CENTRE = {
    "beta": [19.702763219536052, 17.761589603803696, 15.92207825755601, 16.150033368251353],
    "w": [0.06387886739510838, 0.48166722425450115, -0.09732433573129844, -0.2512912192195799],
    "h": [
        [-2.519126786097625, 3.712499164832855, -1.588844919783284, -0.836159239412807],
        [3.712499164832855, -8.883423160236708, 2.9706308089329925, 5.6819943650962115],
        [-1.588844919783284, 2.9706308089329925, 1.5248620317733879, 4.61685422990285],
        [-0.836159239412807, 5.6819943650962115, 4.61685422990285, -1.291257124229739],
    ],
    "lo": [9.853037954189546, 4.66832802449727, 8.221167346835115, 8.573456939243508],
    "hi": [51.168900997207885, 60.287658798761164, 76.41465895106954, 59.65056590624385],
    "soft": [51.168900997207885, 12.362326016050956, 8.221167346903309, 12.818868634756868],
    "cheap": [9.85303795418957, 16.374210409851482, 8.221167346835136, 8.573456939243622],
}


def test_the_reaching_finish_from_a_centre_far_from_its_kkt_point_lands_on_the_optimum():
    """band:4919: the barrier of least_pressure_reaching crawls along the thin sliver between
    phi >= b and the margin, and its centred iterates stay ~0.8 N m/rad from the KKT point; the
    finish's whole Newton steps diverge there, so the barrier ran to its end (313 steps) and
    stopped at beta.D 796.25, 0.4 % above the optimum. With the damped Newton retry the answer
    is the local optimum SLSQP finds from four starts (none cheaper), on phi = b, with the margin."""
    from scipy.optimize import minimize

    from exoserve.planning import stability_margin

    beta, w, h, lo, hi, soft, cheap = (
        np.array(_FAR_CENTRE[k]) for k in ("beta", "w", "h", "lo", "hi", "soft", "cheap")
    )
    b, margin = 1.1749348453339337, 0.2
    got = stability_margin.least_pressure_reaching(
        beta, w, h, b, lo=lo, hi=hi, margin=margin, soft=soft, cheap=cheap
    )
    assert got.converged
    assert is_stable(got.d, h, margin)
    assert compliance_only(got.d, h, w) == pytest.approx(b, rel=1e-9)
    cons = [
        {"type": "ineq", "fun": lambda d: w @ np.linalg.solve(h + np.diag(d), w) - b},  # (finite)
        {"type": "ineq", "fun": lambda d: np.linalg.eigvalsh(h + np.diag(d))[0] - margin},
    ]
    best = np.inf
    for x0 in (soft, cheap, 0.5 * (soft + cheap), got.d):
        res = minimize(
            lambda d: beta @ d,
            x0,
            jac=lambda d: beta,
            constraints=cons,
            bounds=list(zip(lo, hi, strict=True)),
            method="SLSQP",
            options={"ftol": 1e-14, "maxiter": 500},
        )
        if res.success:
            best = min(best, float(res.fun))
    assert np.isfinite(best)
    assert float(beta @ got.d) <= best * (1.0 + 1e-9)


# direction:2823 of bench/bench_plan_cpu.py: the target planned on the margin
_HELD_BREAKS = {
    "beta": [17.61733602525481, 30.601819830931635, 18.580242393396848, 21.55945658599212],
    "w": [0.0, 0.31385575047593695, 0.0, -0.12747132049633533],
    "h": [
        [7.80300661331001, 0.3227983760312967, 0.4348016437648099, -6.76790695142502],
        [0.3227983760312967, 3.7644886034176963, 1.4876484265754912, -1.6109183168518049],
        [0.4348016437648099, 1.4876484265754912, 0.4348016437648099, -6.76790695142502],
        [-6.76790695142502, -1.6109183168518049, -6.76790695142502, -3.7193150672733077],
    ],
    "lo": [6.4803735917572, 18.708436170083548, 7.976677418316448, 10.224640333050491],
    "hi": [64.47983000567896, 18.708436170083548, 41.876406239655786, 32.314997093169715],
    "soft": [10.331098141340114, 18.708436170083548, 11.461367830404285, 10.224640333050491],
    "cheap": [6.480373591757222, 18.708436170083548, 7.976677418316504, 12.422679619881379],
}


def test_the_reaching_finish_does_not_start_with_a_joint_held_where_that_breaks_stability(monkeypatch):
    """direction:2823: at the centred iterate joint 4 is within sqrt(gap) of its box's lower
    bound, and held there D + H is not positive definite, so each finish's Newton run failed at
    its start: both tries failed and the barrier ran all seven centrings (111 Newton steps).
    Started with that joint free, the first finish succeeds: the barrier's own optimum (the
    finish off), on phi = b, with the margin, in well under the 111 steps (54 with t x50 a
    centring; 73 with t x10, whose finish is first tried after the fourth centring, at 1e-3)."""
    from exoserve.planning import kkt_polish, stability_margin

    beta, w, h, lo, hi, soft, cheap = (
        np.array(_HELD_BREAKS[k]) for k in ("beta", "w", "h", "lo", "hi", "soft", "cheap")
    )
    b, margin = 0.05191858916010468, 0.2
    kw = {"lo": lo, "hi": hi, "margin": margin, "soft": soft, "cheap": cheap}
    calls = []
    real = kkt_polish.finish

    def counted(*args, **kwargs):
        out = real(*args, **kwargs)
        calls.append(out is not None)
        return out

    monkeypatch.setattr(kkt_polish, "finish", counted)
    got = stability_margin.least_pressure_reaching(beta, w, h, b, **kw)
    assert got.converged
    assert calls == [True]  # (the first try succeeds)
    assert got.iterations <= 80, got.iterations
    assert is_stable(got.d, h, margin)
    assert compliance_only(got.d, h, w) == pytest.approx(b, rel=1e-9)
    monkeypatch.setattr(stability_margin, "_FINISH_GAP", 0.0)
    alone = stability_margin.least_pressure_reaching(beta, w, h, b, **kw)
    assert alone.converged
    np.testing.assert_allclose(got.d, alone.d, rtol=1e-7)


def test_solve_along_from_deeper_inside_gives_the_same_plans_in_fewer_steps(full):
    """barrier.solve_along starts at the first of the points between its start (the stiffest
    plan) and the softest plan that is strictly feasible: against solve_bounds from the
    stiffest plan itself (1e-3 of the box from its corner, where the first centring spent about
    half its steps leaving the corner), the same plans (convex: one optimum), the bound met, the
    margin kept, and fewer Newton steps in all."""
    from exoserve.planning import barrier

    compared = binds = steps_new = steps_old = 0
    for _, pr, beta, ws, bs, margin, kw in _bounds_problems(full, 24, 41):
        w, b = ws[0], float(bs[0])
        linear = list(beta / float(beta @ pr.hi))
        old = barrier.solve_bounds(linear, None, [w], [b], **kw)
        new = barrier.solve_along(beta, w, pr.h, b, lo=pr.lo, hi=pr.hi, margin=margin, start=pr.hi)
        assert new.converged and old.converged
        np.testing.assert_allclose(new.d, old.d, rtol=1e-7, atol=1e-9)
        assert is_stable(new.d, pr.h, margin)
        assert compliance_only(new.d, pr.h, w) <= b * (1.0 + 1e-12)
        compared += 1
        binds += margin > 0.0 and not is_stable(new.d, pr.h, margin * 1.001)
        steps_new += new.iterations
        steps_old += old.iterations
    assert compared >= 40 and binds >= 5, (compared, binds)
    assert steps_new < 0.85 * steps_old, (steps_new, steps_old)


def test_the_pivot_basis_solves_the_kkt_system_and_reads_the_reduced_hessians_eigenvalues():
    """least_change's Newton step: (W + s I) p + a lambda = g, a.p = r by the basis Z = [e_j -
    r_j e_k] of a's null space (p = p_n + Z u) is the KKT system's solution (Gaussian elimination
    on the whole matrix), and S Z^T W Z S (S = (Z^T Z)^(-1/2)) has the eigenvalues of the
    reduced Hessian in an orthonormal basis (Householder's), from which the shift is read."""
    from exoserve.planning.small_linalg import cholesky, gauss_solve, null_space_of_row

    rng = np.random.default_rng(2813)
    solved = 0
    for t in range(4_000):
        m = 1 + t % 4
        x = rng.normal(size=(m, m))
        w_mat = (0.5 * (x + x.T) + np.diag(rng.uniform(0.0, 3.0, m))).tolist()
        a = rng.normal(size=m).tolist()
        g, r, shift = rng.normal(size=m).tolist(), float(rng.normal()), float(rng.uniform(0.0, 2.0)) * (t % 2)
        basis = least_change._pivot_basis(a)
        z_mat = least_change._pivot_projected(w_mat, basis, 0.0)
        if m > 1:
            householder = null_space_of_row(a)
            reduced = np.array(householder).T @ np.array(w_mat) @ np.array(householder)
            np.testing.assert_allclose(
                np.linalg.eigvalsh(least_change._orthonormal_reduced(z_mat, basis)),
                np.linalg.eigvalsh(reduced),
                atol=1e-12 * (1.0 + np.abs(reduced).max()),
            )
        z_chol = None if m == 1 else cholesky(least_change._pivot_projected(w_mat, basis, shift))
        ours = least_change._kkt_solve(w_mat, a, g, r, shift=shift, basis=basis, z_chol=z_chol)
        if m > 1 and z_chol is None:
            assert ours is None  # (the caller eliminates the whole matrix then)
            continue
        kkt = [[w_mat[i][j] + (shift if i == j else 0.0) for j in range(m)] + [a[i]] for i in range(m)]
        expected = gauss_solve([*kkt, [*a, 0.0]], [*g, r])
        np.testing.assert_allclose(ours, expected, rtol=1e-9, atol=1e-9 * (1.0 + np.abs(expected).max()))
        solved += 1
    assert solved > 2_000, solved


@pytest.mark.parametrize("m", [2, 3, 4])
def test_the_written_out_reduced_matrix_and_kkt_solve_are_the_loops_to_the_bit(m):
    """_pivot_projected4 and _kkt_solve4 (and their m = 2, 3 kin) against the loops they write
    out, at every pivot, with and without a shift, with signed zeros among the entries (the
    loops add 0.0 off the diagonal, which turns -0.0 into 0.0, and sum() starts from 0): the
    same bits."""
    from exoserve.planning.small_linalg import cholesky

    def signed_zeros(x: np.ndarray, share: float) -> np.ndarray:  # entries set to +-0.0
        zero = rng.random(x.shape) < share
        return np.where(zero, np.where(rng.random(x.shape) < 0.5, -0.0, 0.0), x)

    projected, solve = least_change._PROJECTED[m], least_change._KKT_SOLVES[m]
    rng = np.random.default_rng(2817 + m)
    solved = signed = 0
    for t in range(20_000):
        x = rng.normal(size=(m, m)) * 10.0 ** rng.uniform(-4.0, 4.0)
        w_mat = 0.5 * (x + x.T) + np.diag(rng.uniform(0.0, 3.0, m))
        a = rng.normal(size=m) * 10.0 ** rng.uniform(-3.0, 3.0)
        g, p_k = rng.normal(size=m), float(rng.normal())
        if t % 2:  # mostly zeros: sums of signed zeros
            upper, zeroed = np.triu_indices(m), signed_zeros(w_mat, 0.7)
            w_mat[upper] = zeroed[upper]  # (by index: adding the triangles would lose the signs)
            w_mat[upper[::-1]] = zeroed[upper]
            pivot = int(np.argmax(np.abs(a)))
            a, g = signed_zeros(a, 0.7), signed_zeros(g, 0.7)
            a[pivot] = 1.0 + abs(a[pivot])  # a pivot that is not zero
            p_k = -0.0 if t % 4 == 1 else p_k
        w_l, a_l = w_mat.tolist(), a.tolist()
        shift = float(rng.uniform(0.0, 2.0)) * (t % 3 == 0)
        k, r = least_change._pivot_basis(a_l)
        z_mat = projected(w_l, k, r, shift)
        assert bits(z_mat) == bits(least_change._pivot_projected_loop(w_l, k, r, shift))
        assert bits(least_change._pivot_projected(w_l, (k, r), shift)) == bits(z_mat)
        signed += any(math.copysign(1.0, v) < 0 and v == 0.0 for row in z_mat for v in row)
        z_chol = cholesky(z_mat)
        if z_chol is None:
            continue
        kw = {"shift": shift, "basis": (k, r), "z_chol": z_chol}
        ours = solve(w_l, a_l, g.tolist(), p_k, **kw)
        assert bits(ours) == bits(least_change._kkt_solve_loop(w_l, a_l, g.tolist(), p_k, **kw))
        signed += any(math.copysign(1.0, v) < 0 and v == 0.0 for v in ours)
        solved += 1
    assert solved > 2_000 and signed > 100, (solved, signed)


def test_the_least_change_with_the_written_out_kernels_takes_the_loops_paths(full, monkeypatch):
    """The non-convex least change and the convex solve with the 4-joint kernels written out
    (the factorisations, and the Newton method's objective, Hessian, reduced matrix and KKT
    solve) end where they end with the loops, to the bit and in as many iterations: the kernels
    are the same floats, so every give-up rule decides alike. The compiled Newton method
    (least_change._NATIVE) ends there too."""
    from exoserve.planning import small_linalg as sl

    problems = list(itertools.islice(_non_convex_problems(full, seed=2814, rhos=(0.0, 1e-3), draws=600), 25))
    convex = _smooth_problems(full, 15, seed=2815)
    assert len(problems) >= 15, len(problems)

    newton = least_change._kkt_newton
    every_start: list = []  # every start's end, not only the best's

    def recorded(*args, **kw):
        sol = newton(*args, **kw)
        every_start.append((sol.d.tolist(), sol.value, sol.converged, sol.iterations))
        return sol

    monkeypatch.setattr(least_change, "_kkt_newton", recorded)

    def run():
        every_start.clear()
        out = []
        for args, kw, starts in problems:
            sol = least_change.least_change(*args, **kw, starts=starts)
            out.append((sol.d.tolist(), sol.value, sol.converged, sol.iterations))
        out += every_start
        for terms, problem, beta in convex:
            start = least_pressure_coupled.least_pressure(
                beta, problem.w, problem.h, problem.b, lo=problem.lo, hi=problem.hi
            ).d
            sol = least_change.least_change_convex(
                terms.cc,
                terms.t,
                terms.beta_rho,
                problem.w,
                h=problem.h,
                b=problem.b,
                lo=problem.lo,
                hi=problem.hi,
                start=start,
            )
            out.append((sol.d.tolist(), sol.value, sol.converged, sol.iterations))
        return out

    native = run()  # the compiled method (exoserve/planning/_least_change_newton.c)
    monkeypatch.setattr(least_change, "_NATIVE", False)
    written_out = run()
    for ours, theirs in zip(native, written_out, strict=True):
        assert [struct.pack("<d", x) for x in ours[0]] == [struct.pack("<d", x) for x in theirs[0]]
        assert ours[1:] == theirs[1:]
    for name in ("phi_factor", "cholesky", "chol_solve", "chol_inverse", "phi_floats"):
        loop = getattr(sl, f"_{name}_loop")  # the general loops, at every size
        monkeypatch.setattr(least_change, f"{name}4", loop)
        monkeypatch.setattr(least_change, name, loop)
    monkeypatch.setattr(least_change, "chol_solve3", sl._chol_solve_loop)
    monkeypatch.setattr(least_change, "chol_solve2", sl._chol_solve_loop)
    monkeypatch.setattr(least_change, "_WRITTEN_OUT", False)  # the Newton method's own arithmetic
    loops = run()
    assert sum(converged for _, _, converged, _ in loops) >= 20
    for ours, theirs in zip(written_out, loops, strict=True):
        assert [struct.pack("<d", x) for x in ours[0]] == [struct.pack("<d", x) for x in theirs[0]]
        assert ours[1:] == theirs[1:]


def _recording_newton(monkeypatch) -> list:
    """least_change's Newton method wrapped: each start's end (its iterations, converged,
    value) appended to the list returned."""
    newton = least_change._kkt_newton
    ends: list = []

    def recorded(*args, **kw):
        sol = newton(*args, **kw)
        ends.append((sol.iterations, sol.converged, sol.value))
        return sol

    monkeypatch.setattr(least_change, "_kkt_newton", recorded)
    return ends


def test_the_least_change_budget_bounds_its_newton_steps_and_answers_the_best_it_ran(full, monkeypatch):
    """A budget of Newton steps (least_change's ``budget``) ends the search there: the starts
    take at most that many steps together, the answer says ``cut``, and it is the best optimum
    among the starts run (unconverged where none converged). A budget the search does not reach
    changes nothing, to the bit."""
    ends = _recording_newton(monkeypatch)
    cut_runs = unreached = 0
    problems = itertools.islice(_non_convex_problems(full, seed=2816, rhos=(0.0, 1e-3), draws=2000), 40)
    for args, kw, starts in problems:
        ends.clear()
        whole = least_change.least_change(*args, **kw, starts=starts, budget=10**6)
        total = sum(it for it, _, _ in ends)
        assert not whole.cut
        ends.clear()
        same = least_change.least_change(*args, **kw, starts=starts, budget=total)
        assert bits(same.d.tolist()) == bits(whole.d.tolist()) and same.value == whole.value
        assert same.converged == whole.converged and not same.cut
        unreached += 1
        budget = max(1, total // 3)
        if budget >= total:
            continue
        ends.clear()
        ours = least_change.least_change(*args, **kw, starts=starts, budget=budget)
        assert sum(it for it, _, _ in ends) <= budget
        assert ours.cut
        values = [v for _, converged, v in ends if converged]
        if values:
            assert ours.converged and ours.value == min(values)
        else:
            assert not ours.converged
        cut_runs += 1
    assert unreached >= 30 and cut_runs >= 20, (unreached, cut_runs)


def test_a_smooth_plan_cut_by_the_least_change_budget_says_so(full, monkeypatch):
    """Where the budget of smooth's least change ends its search, the plan's message says so:
    the closest plan of the starts it ran (a budget of 20 steps), or, where none had converged,
    the least-pressure plan (a budget of 1). A target met without the budget is met with it (a
    plan's status is about its target)."""
    said = {"closest": 0, "least-pressure": 0}
    rng = np.random.default_rng(2817)
    arm = full.arm
    for _ in range(3000):
        if min(said.values()) >= 4:
            break
        q = random_q(arm, rng)
        anchor = arm.kinematics(q).position + rng.normal(size=3) * 0.3
        band = BandTarget(anchor, float(10 ** rng.uniform(0.0, 2.0)))
        previous = Previous(rng.choice([0.0, 600.0], 4), rng.choice([0.0, 600.0], 4))
        force = rng.normal(size=3) * 15.0
        options = {"hand_force": force, "objective": "smooth", "previous": previous}
        options["stiffness_model"] = "full"
        try:
            whole = full.plan(q, band, **options)
        except Exception:  # noqa: BLE001 - a pose the planner refuses: draw another
            continue
        for budget in (1, 20):
            monkeypatch.setattr(least_change, "_BUDGET", budget)
            try:
                cut = full.plan(q, band, **options)
            finally:
                monkeypatch.setattr(least_change, "_BUDGET", 150)
            if f"least-change search stopped at its budget of {budget} Newton steps" not in cut.message:
                assert "least-change search stopped" not in cut.message
                continue
            closest = "this is the closest plan to the previous point of the starts it ran" in cut.message
            least = "without a plan; this is the least-pressure plan" in cut.message
            assert closest != least, cut.message
            said["closest" if closest else "least-pressure"] += 1
            if whole.status == "ok":  # the target met, with the budget too
                assert cut.status == "ok", (cut.status, cut.message)
                np.testing.assert_allclose(cut.achieved_along, whole.achieved_along, rtol=1e-6)
    assert min(said.values()) >= 4, said
