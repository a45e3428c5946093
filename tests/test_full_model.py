"""The full stiffness model (muscles + gravity + hand load) against independent oracles.

The oracle of the stiffness the hand feels is a nonlinear static equilibrium written here from
the equations: forward kinematics by hand (rotation matrices of the joint table), gravity from
the bodies' potential energy, the muscles' quadratic forces; Newton on the joint torques at
fixed pressures, then central differences of the hand displacement under +-0.01 N pushes.
"""

from __future__ import annotations

import csv
import math

import cvxpy as cp
import numpy as np
import pytest

from exoserve.errors import InputError
from exoserve.experiments.gymnastics import load_scene, run
from exoserve.model.robot import load_stiffness
from exoserve.planning.objectives import LeastChange, smooth_terms
from exoserve.planning.planner import Planner, Previous, TrajectoryPoint
from exoserve.planning.targets import BandTarget, DirectionTarget, MatrixTarget
from exoserve.stiffness import statics
from exoserve.stiffness.joint_space import compliance_only, is_stable, joint_space_state
from tests import oracles
from tests.conftest import ROOT, random_q
from tests.oracles import unit

AXES = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])  # right arm


def _rot(axis, angle):
    x, y, z = axis
    k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


class HandStatics:
    """The right arm's statics written from its description (no Pinocchio, no URDF)."""

    def __init__(self, exo):
        r = exo.config.robot
        self.g = r.gravity
        self.w = r.shoulder_half_width
        self.l2, self.l4 = r.upper_arm_length, r.forearm_length
        self.m = (r.shoulder_mass, r.upper_arm_mass, r.elbow_mass, r.forearm_mass)
        self.joints = exo.arm("right").joints.joints
        m = exo.config.muscle
        self.cmax = m.max_contraction

    def points(self, q):
        """CoMs of bodies 1-4 and the hand [m]."""
        shoulder = np.array([0.0, -self.w, 0.0])
        r1 = _rot(AXES[0], q[0])
        r2 = r1 @ _rot(AXES[1], q[1])
        elbow = shoulder + r2 @ np.array([0, 0, -self.l2])
        r4 = r2 @ _rot(AXES[2], q[2]) @ _rot(AXES[3], q[3])
        hand = elbow + r4 @ np.array([0, 0, -self.l4])
        return [shoulder, 0.5 * (shoulder + elbow), elbow, 0.5 * (elbow + hand)], hand

    def hand(self, q):
        return self.points(q)[1]

    def muscle_torque(self, q, pa, pb):
        out = []
        for j, qi, a, b in zip(self.joints, q, pa, pb, strict=True):
            fa = (j.k0a + j.k1a * a) * (self.cmax - j.r * (j.qmax - qi)) ** 2
            fb = (j.k0b + j.k1b * b) * (self.cmax - j.r * (qi - j.qmin)) ** 2
            out.append(j.r * (fb - fa))
        return np.array(out)

    def _energy(self, q, user_force):
        """Gravity's potential minus the work of the user's constant hand force [J]."""
        coms, hand = self.points(q)
        return self.g * sum(mi * c[2] for mi, c in zip(self.m, coms, strict=True)) - user_force @ hand

    def residual(self, q, pa, pb, user_force, eps=1e-6):
        """Muscle torques minus the gradient of the potential [N m]: zero at equilibrium."""
        e = np.eye(4) * eps
        grad = np.array(
            [(self._energy(q + d, user_force) - self._energy(q - d, user_force)) / (2 * eps) for d in e]
        )
        return self.muscle_torque(q, pa, pb) - grad

    def equilibrium(self, q0, pa, pb, user_force):
        q = np.array(q0, float)
        for _ in range(30):
            r = self.residual(q, pa, pb, user_force)
            if np.max(np.abs(r)) < 1e-12:
                break
            e = np.eye(4) * 1e-5
            jac = np.array(
                [
                    (self.residual(q + d, pa, pb, user_force) - self.residual(q - d, pa, pb, user_force))
                    / 2e-5
                    for d in e
                ]
            ).T
            q = q - np.linalg.solve(jac, r)
        return q

    def compliance_along(self, q0, pa, pb, device_force, c, push=0.01, expected=None):
        """c . dX / dF [m/N] for pushes of +-push [N] along c at fixed pressures; with an
        ``expected`` compliance [m/N], the push is reduced so that the hand moves at most
        0.1 mm (a tangent stiffness, not the secant of a centimetre-long push)."""
        if expected is not None:
            push = min(push, 1e-4 / expected)
        base = np.zeros(3) if device_force is None else -np.asarray(device_force)
        xp = self.hand(self.equilibrium(q0, pa, pb, base + push * c))
        xm = self.hand(self.equilibrium(q0, pa, pb, base - push * c))
        return float(c @ (xp - xm)) / (2 * push)


@pytest.fixture(scope="module")
def oracle(exo):
    return HandStatics(exo)


@pytest.fixture(scope="module")
def full(right):
    return Planner(right)


def test_gravity_and_load_stiffness_match_finite_differences(arm):
    rng = np.random.default_rng(7)
    for _ in range(10):
        q = random_q(arm, rng)
        f = rng.normal(scale=20.0, size=3)
        st = arm.chain.statics(q)
        eps = 1e-6
        e = np.eye(4) * eps
        dg = np.array(
            [(arm.kinematics(q + d).gravity - arm.kinematics(q - d).gravity) / (2 * eps) for d in e]
        ).T
        np.testing.assert_allclose(st.gravity_stiffness, dg, atol=1e-7)
        jtf = np.array(
            [
                (arm.kinematics(q + d).jacobian.T @ f - arm.kinematics(q - d).jacobian.T @ f) / (2 * eps)
                for d in e
            ]
        ).T
        np.testing.assert_allclose(load_stiffness(st.kinematics.jacobian, st.axes, f), jtf, atol=1e-7)


def test_hand_statics_oracle_agrees_with_pinocchio_positions(right, oracle):
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = random_q(right, rng)
        np.testing.assert_allclose(oracle.hand(q), right.kinematics(q).position, atol=1e-12)


def _feasible_cases(right, rng, count):
    """(q, target, hand_force) with a reachable band or direction target, some with a load."""
    found = 0
    while found < count:
        q = random_q(right, rng, margin=0.05)
        x = right.kinematics(q).position
        force = rng.normal(scale=8.0, size=3) if found % 3 == 1 else None
        if found % 2:
            target = DirectionTarget(unit(rng.normal(size=3)), float(rng.uniform(30, 200)))
        else:
            anchor = x + unit(rng.normal(size=3)) * rng.uniform(0.3, 0.9)
            rest = float(rng.uniform(0.2, 0.5)) if found % 4 == 0 else None
            target = BandTarget(anchor, float(rng.uniform(30, 200)), rest)
        found += 1
        yield q, target, force


def test_planned_full_stiffness_is_what_the_nonlinear_statics_feel(right, full, oracle):
    rng = np.random.default_rng(11)
    checked = 0
    for q, target, force in _feasible_cases(right, rng, 230):
        res = full.plan(q, target, hand_force=force)
        if res.status not in ("ok", "saturated_low", "saturated_high"):
            continue
        device = (
            force if res.band_force is None else (res.band_force if force is None else force + res.band_force)
        )
        c = res.directions[0]
        felt = 1.0 / oracle.compliance_along(q, res.pressure_a, res.pressure_b, device, c)
        assert felt == pytest.approx(float(res.achieved_along[0]), rel=5e-3)
        # the forward model at the returned pressures, every direction
        st = right.stiffness(q, res.pressure_a, res.pressure_b, device)
        for axis in np.eye(3) if checked % 10 == 0 else ():
            want = float(axis @ st.cartesian_compliance @ axis)
            got = oracle.compliance_along(q, res.pressure_a, res.pressure_b, device, axis, expected=want)
            assert got == pytest.approx(want, rel=5e-3)
        checked += 1
    assert checked >= 200


def test_gymnastics_points_plan_what_the_hand_feels(exo, full, oracle):
    scene = load_scene()
    for preload in (None, scene.rest_length):
        for q_deg in scene.points:
            q = np.radians(q_deg)
            res = full.plan(q, BandTarget(np.array(scene.anchor), scene.band_stiffness, preload))
            if res.cartesian_compliance is None:
                continue
            c = res.directions[0]
            felt = 1.0 / oracle.compliance_along(q, res.pressure_a, res.pressure_b, res.band_force, c)
            assert felt == pytest.approx(float(res.achieved_along[0]), rel=5e-3)


def test_joints_model_reproduces_the_published_table1(exo):
    """The joints-only rows without preload of docs/gymnastics/table1_models.csv are the
    paper's Table 1 (docs/gymnastics/table1.csv held them until the command's default became the
    full model)."""
    report = run(load_scene(), exo=exo, stiffness_model="joints")
    with (ROOT / "docs" / "gymnastics" / "table1_models.csv").open() as f:
        rows = [r for r in csv.DictReader(f) if r["model"] == "joints" and r["preload"] == "False"]
    for row, got in zip(rows, report.table1(), strict=True):
        for key in ("k_a_N_per_m", "k_b_N_per_m", "k_c_N_per_m"):
            assert got[key] == pytest.approx(float(row[key]), rel=1e-9)


def test_least_pressure_matches_cvxpy_in_pressure_space(right, full):
    """min sum(pa + pb) over the antagonists' pressures with the stiffness along c >= k:
    matrix_frac(w, diag(Kq(p)) + H) <= 1/k is convex in p (Kq affine in p)."""
    rng = np.random.default_rng(5)
    compared = 0
    for q, target, force in _feasible_cases(right, rng, 60):
        if not isinstance(target, DirectionTarget):
            continue
        res = full.plan(q, target, hand_force=force)
        if res.status != "ok":
            continue
        p = full.prepare(q, force, target, "full")
        c = target.direction
        w = c @ p.jacobian
        ivs = p.intervals
        x = cp.Variable(4)
        kq = cp.hstack([iv.kq0 + iv.sigma * x[i] for i, iv in enumerate(ivs)])
        total = cp.sum(cp.hstack([(1 + iv.v) * x[i] + iv.u for i, iv in enumerate(ivs)]))
        cons = [x >= [iv.p_low for iv in ivs], x <= [iv.p_high for iv in ivs]]
        cons.append(cp.matrix_frac(w, cp.diag(kq) + p.coupling) <= 1.0 / target.stiffness)
        k_sym = cp.diag(kq) + p.coupling - full.planning.stability_margin * np.eye(4)
        cons.append(0.5 * (k_sym + k_sym.T) >> 0)  # the planner's stability margin
        prob = cp.Problem(cp.Minimize(total), cons)
        prob.solve(solver=cp.CLARABEL)
        ours = float(np.sum(res.pressure_a + res.pressure_b))
        assert ours <= prob.value * (1 + 1e-5) + 1e-4
        assert ours == pytest.approx(prob.value, rel=1e-4, abs=1e-2)
        compared += 1
    assert compared >= 10


def test_smooth_is_the_global_optimum_against_brute_force(right):
    """Least squared pressure change (plus rho times total pressure) on the target's level set,
    against a dense scan of three joints with the fourth solved for the target (bisection)."""
    planner = Planner(right)
    rng = np.random.default_rng(9)
    done = 0
    while done < 3:
        q = random_q(right, rng, margin=0.1)
        c = unit(rng.normal(size=3))
        prev = Previous(rng.uniform(0, 600, 4), rng.uniform(0, 600, 4))
        target = DirectionTarget(c, float(rng.uniform(40, 150)))
        res = planner.plan(q, target, objective="smooth", previous=prev, pressure_weight=0.0)
        if res.status != "ok":
            continue
        p = planner.prepare(q, None, target, "full")
        w = c @ p.jacobian
        terms = smooth_terms(p, LeastChange(previous=prev, rho=0.0))
        cc, t = terms.cc, terms.t
        value = lambda d: float(cc @ (d - t) ** 2)  # noqa: E731
        ours = value(res.joint_stiffness)
        best = math.inf
        grid = [np.linspace(lo, hi, 13) for lo, hi in zip(p.d_lo, p.d_hi, strict=True)]
        pivot = int(np.argmax(np.abs(w)))
        others = [i for i in range(4) if i != pivot]
        for a in grid[others[0]]:
            for b in grid[others[1]]:
                for e in grid[others[2]]:
                    d = np.empty(4)
                    d[others] = (a, b, e)
                    lo, hi = p.d_lo[pivot], p.d_hi[pivot]

                    def phi(x, d=d):
                        d[pivot] = x
                        st = joint_space_state(p.jacobian, d, p.coupling)
                        return math.inf if st.compliance is None else float(c @ st.compliance @ c)

                    target_b = 1.0 / target.stiffness
                    if not phi(hi) <= target_b <= phi(lo):
                        continue
                    for _ in range(40):
                        mid = 0.5 * (lo + hi)
                        lo, hi = (mid, hi) if phi(mid) > target_b else (lo, mid)
                    d[pivot] = hi
                    best = min(best, value(d))
        assert ours <= best * (1 + 1e-2) + 1e-6, (ours, best)  # the coarse scan bounds the optimum
        done += 1


def test_smooth_with_pressure_weight_matches_cvxpy_in_pressure_space(right, full):
    """smooth with rho > 0 where the preferred point is too soft (the convex case): the squared
    pressure change plus rho times the total pressure, against cvxpy over the antagonists'
    pressures (each bundle's pressure is affine in the antagonist's; the stiffness bound is a
    matrix_frac constraint, convex in the pressures)."""
    rng = np.random.default_rng(11)
    compared = 0
    rho = full.planning.smooth_pressure_weight
    for q, target, force in _feasible_cases(right, rng, 80):
        if not isinstance(target, DirectionTarget):
            continue
        base = full.plan(q, target, hand_force=force)
        if base.status != "ok":
            continue
        # a previous plan a little softer: the preferred point is softer than the target
        prev = Previous(
            np.clip(base.pressure_a * rng.uniform(0.6, 0.9), 0, 600),
            np.clip(base.pressure_b * rng.uniform(0.6, 0.9), 0, 600),
        )
        res = full.plan(q, target, hand_force=force, objective="smooth", previous=prev)
        if res.status != "ok":
            continue
        p = full.prepare(q, force, target, "full")
        w = target.direction @ p.jacobian
        x = cp.Variable(4)  # the antagonists' pressures [kPa]
        kq = cp.hstack([iv.kq0 + iv.sigma * x[i] for i, iv in enumerate(p.intervals)])
        ag = [iv.u + iv.v * x[i] for i, iv in enumerate(p.intervals)]
        pa = cp.hstack([x[i] if iv.antagonist_is_a else ag[i] for i, iv in enumerate(p.intervals)])
        pb = cp.hstack([ag[i] if iv.antagonist_is_a else x[i] for i, iv in enumerate(p.intervals)])
        ivs = p.intervals
        cons = [x >= [iv.p_low for iv in ivs], x <= [iv.p_high for iv in ivs]]
        cons.append(cp.matrix_frac(w, cp.diag(kq) + p.coupling) <= 1.0 / target.stiffness)
        change = cp.sum_squares(pa - prev.pressure_a) + cp.sum_squares(pb - prev.pressure_b)
        prob = cp.Problem(cp.Minimize(change + rho * cp.sum(pa + pb)), cons)
        prob.solve(solver=cp.CLARABEL)

        def value(r):
            return float(
                np.sum((r.pressure_a - prev.pressure_a) ** 2 + (r.pressure_b - prev.pressure_b) ** 2)
                + rho * np.sum(r.pressure_a + r.pressure_b)
            )

        assert value(res) <= prob.value * (1 + 1e-5) + 1e-3
        assert value(res) == pytest.approx(prob.value, rel=1e-4, abs=1e-2)
        compared += 1
    assert compared >= 8


def test_smooth_trajectory_batch_matches_point_by_point(exo):
    """plan_trajectory(smooth) prepares and evaluates the points as a batch and starts each
    convex solve from the last two plans: the same plans as chaining single plans, to the
    solvers' tolerance, with and without the pressure weight."""
    from exoserve.planning.planner import TrajectoryPoint

    arm = exo.arm("right")
    planner = Planner(arm)
    scene = load_scene()
    band = BandTarget(np.array(scene.anchor), scene.band_stiffness)
    points = [TrajectoryPoint(q, band) for q in scene.path(120)]
    for rho in (None, 0.0):
        batch = planner.plan_trajectory(points, "smooth", pressure_weight=rho)
        prev = None
        for pt, got in zip(points, batch, strict=True):
            one = planner.plan(pt.q, pt.target, objective="smooth", previous=prev, pressure_weight=rho)
            assert got.status == one.status
            np.testing.assert_allclose(got.pressure_a, one.pressure_a, atol=1e-4)
            np.testing.assert_allclose(got.pressure_b, one.pressure_b, atol=1e-4)
            assert float(got.achieved_along[0]) == pytest.approx(float(one.achieved_along[0]), rel=1e-8)
            prev = Previous(one.pressure_a, one.pressure_b)


def test_instability_under_load_is_detected_and_avoided(right):
    """A pose and hand load (found by a random search) where the joints-only plan is statically
    unstable once gravity and load are counted; the full plan meets the target stably."""
    q = np.radians([4.2, 33.8, 8.0, 52.6])
    force = np.array([3.0, 18.0, -13.3])
    target = DirectionTarget(np.array([-0.618, 0.142, -0.774]), 23.3)
    joints = Planner(right, stiffness_model="joints").plan(q, target, hand_force=force)
    assert joints.status == "ok"
    st = right.stiffness(q, joints.pressure_a, joints.pressure_b, force)
    assert not st.stable
    assert st.cartesian_compliance is None and st.ellipsoid is None and st.min_eigenvalue < 0
    full = Planner(right)
    res = full.plan(q, target, hand_force=force)
    assert res.status == "ok" and res.achieved_along[0] == pytest.approx(23.3, rel=1e-9)
    assert res.min_eigenvalue >= full.planning.stability_margin - 1e-9
    assert right.stiffness(q, res.pressure_a, res.pressure_b, force).stable


def test_matrix_target_out_of_reach_is_approximate(right, full):
    q = np.radians([65.0, 20.0, 65.0, 20.0])
    res = full.plan(q, MatrixTarget(np.eye(3) * 100.0))
    assert res.status == "approximate" and res.residual > 1e-6
    assert res.principal_stiffness is not None and res.target_principal_stiffness is not None


def test_matrix_residual_is_that_of_the_returned_stiffness(right, full):
    """The full model's matrix match (its M^-1 from the stability test's Cholesky factor, LAPACK
    dpotri) reports the relative compliance error of the plan it returns: recomputed here from
    the answer's Cartesian compliance (joint_space_state's own factorisation), with hand loads
    that make the coupling H pull some joints' softest stiffnesses unstable."""
    rng = np.random.default_rng(28)
    for k in range(16):
        q = random_q(right, rng)
        a = rng.normal(size=(3, 3))
        target = a @ a.T * 10.0 ** rng.uniform(0.0, 3.0) + np.eye(3)
        force = None if k % 2 else rng.normal(scale=15.0, size=3)
        res = full.plan(q, MatrixTarget(target), hand_force=force)
        if res.cartesian_compliance is None:  # unstable even at the stiffest
            continue
        b_t = np.linalg.inv(target)
        err = np.linalg.norm(res.cartesian_compliance - b_t) / np.linalg.norm(b_t)
        assert res.residual == pytest.approx(err, rel=1e-9, abs=1e-12)
        assert res.status in ("ok", "approximate", "infeasible")


def test_library_equilibrium_matches_the_hand_oracle(right, full, oracle):
    """exoserve.stiffness.statics.equilibrium (Pinocchio) against the hand-written statics."""
    rng = np.random.default_rng(21)
    for q, target, force in list(_feasible_cases(right, rng, 12)):
        res = full.plan(q, target, hand_force=force)
        if res.cartesian_compliance is None:
            continue
        push = -(np.zeros(3) if force is None else force) + rng.normal(scale=0.5, size=3)
        if res.band_force is not None:
            push = push - res.band_force
        ours = statics.equilibrium(right, q, res.pressure_a, res.pressure_b, push)
        theirs = oracle.equilibrium(q, res.pressure_a, res.pressure_b, push)
        assert ours.converged
        np.testing.assert_allclose(ours.q, theirs, atol=1e-8)


def test_push_range_brackets_the_five_percent_band(right, full):
    """At the reported push the secant stiffness is within 5 % of the plan's; a push 30 % larger
    (a third further) leaves the band. Gymnastics point 1, full model."""
    scene = load_scene()
    q = np.radians(scene.points[1])
    res = full.plan(q, BandTarget(np.array(scene.anchor), scene.band_stiffness))
    c, k = res.directions[0], float(res.achieved_along[0])
    pr = statics.push_range(right, q, res.pressure_a, res.pressure_b, None, c, k)
    assert pr.displacement > 0.01 and not pr.limited
    x0 = statics.equilibrium(right, q, res.pressure_a, res.pressure_b, np.zeros(3)).position

    def secant(force):
        best = np.inf
        for sign in (1.0, -1.0):
            eq = statics.equilibrium(right, q, res.pressure_a, res.pressure_b, sign * force * c)
            travel = sign * c @ (eq.position - x0)
            best = min(best, abs(force / travel / k - 1.0)) if eq.converged else best
        return best

    assert secant(0.5 * pr.force) <= 0.05
    worst = max(
        abs(f / (s * c @ (e.position - x0)) / k - 1.0)
        for s in (1.0, -1.0)
        for f in (1.3 * pr.force,)
        for e in (statics.equilibrium(right, q, res.pressure_a, res.pressure_b, s * f * c),)
    )
    assert worst > 0.05


def _branch_lost(oracle, q0, pa, pb, base, direction, f_max, step=0.02):
    """The hand-written statics followed along a growing push [N] base + f direction from the
    equilibrium at f = 0, in steps of ``step`` N (each Newton solve from the last point, then a
    bisection on the last step): (the largest push with a stable equilibrium on that branch,
    its hand position [m], the position at f = 0), or f = None where the branch holds to f_max.
    Stable: the tangent stiffness -dr/dq (central differences) positive definite; a step whose
    Newton solve fails, or jumps more than 0.02 rad, leaves the branch."""

    def jac(q, user):
        e = np.eye(4) * 1e-6
        return np.array(
            [(oracle.residual(q + d, pa, pb, user) - oracle.residual(q - d, pa, pb, user)) / 2e-6 for d in e]
        ).T

    def stable_near(q0, f):
        user = base + f * direction
        q = np.array(q0, float)
        for _ in range(12):
            r = oracle.residual(q, pa, pb, user)
            if np.max(np.abs(r)) < 1e-8:  # (the residual is a central difference: ~1e-9 noise)
                break
            q = q - np.linalg.solve(jac(q, user), r)
        else:
            return None
        if np.max(np.abs(q - q0)) > 0.02:
            return None
        k = -jac(q, user)
        return q if np.linalg.eigvalsh(0.5 * (k + k.T))[0] > 0.0 else None

    q = stable_near(q0, 0.0)
    x0 = oracle.hand(q)
    f = 0.0
    while f < f_max:
        nxt = stable_near(q, f + step)
        if nxt is None:
            good, bad = f, f + step
            for _ in range(14):
                mid = 0.5 * (good + bad)
                trial = stable_near(q, mid)
                if trial is None:
                    bad = mid
                else:
                    good, q = mid, trial
            return good, oracle.hand(q), x0
        q, f = nxt, f + step
    return None, oracle.hand(q), x0


def test_push_range_stops_where_the_equilibrium_is_lost(right, full, oracle):
    """Gymnastics point 2 with the band's pull as the hand load, planned to 186 N/m along the
    band (just stiffer than the least-pressure plan that keeps the stability margin there,
    185.3 N/m, the plan the band got before the softest plan was searched for). Pushed toward
    the anchor, its equilibrium folds after 0.58 cm (the hand-written statics, followed in
    0.02 N steps): a Newton solve from the planned pose lands on another branch past it, where
    the secant stiffness stays within 5 % up to 1.9 cm, the range reported before. The push
    range now ends before the fold, and the fold is reported, toward the anchor; so is the
    fold of the band's own plan there (the softest plan with the margin, 168.6 N/m)."""
    scene = load_scene()
    q = np.radians(scene.points[2])
    band = BandTarget(np.array(scene.anchor), scene.band_stiffness, scene.rest_length)
    x = right.kinematics(q).position
    c, pull = band.direction_from(x), band.pull(x)
    for target in (DirectionTarget(c, 186.0), band):
        res = full.plan(q, target, hand_force=pull if target is not band else None)
        k = float(res.achieved_along[0])
        pr = statics.push_range(right, q, res.pressure_a, res.pressure_b, pull, c, k)
        fold, x_fold, x0 = _branch_lost(oracle, q, res.pressure_a, res.pressure_b, -pull, c, 2.0)
        assert fold is not None  # the branch folds within a 2 N push toward the anchor
        travel = float(c @ (x_fold - x0))
        assert pr.displacement <= travel * (1.0 + 1e-3) and not pr.limited  # the range ends by then
        assert pr.lost_sign == 1.0 and pr.lost_at == pytest.approx(travel, rel=1e-2)  # (a fold: steep)
    assert travel < 0.003  # the band's plan: its equilibrium is lost after 2.8 mm


def _margin_cases(right, planner, rng, count):
    """(q, target, hand_force, prepared point, w = J^T c) for direction and band targets of
    20-200 N/m under random hand loads (10 N per component) where the stability margin can
    bind: the stiffest plan keeps it, the softest of the box (every joint at its least
    stiffness) does not, and the target is not stiffer than the stiffest plan."""
    margin = planner.planning.stability_margin
    found = 0
    while found < count:
        q = random_q(right, rng, margin=0.05)
        x = right.kinematics(q).position
        force = rng.normal(scale=10.0, size=3)
        k = float(rng.uniform(20.0, 200.0))
        if found % 2:
            target = DirectionTarget(unit(rng.normal(size=3)), k)
        else:
            target = BandTarget(x + unit(rng.normal(size=3)) * rng.uniform(0.3, 0.9), k)
        try:
            p = planner.prepare(q, force, target, "full")
        except InputError:
            continue
        if p.clamp or not is_stable(p.d_hi, p.coupling, margin) or is_stable(p.d_lo, p.coupling, margin):
            continue
        c = target.direction if isinstance(target, DirectionTarget) else p.band_direction
        w = c @ p.jacobian
        if k > 1.0 / compliance_only(p.d_hi, p.coupling, w):
            continue
        found += 1
        yield q, target, force, p, w


def test_saturated_low_is_the_softest_plan_with_the_margin(right, full):
    """175 direction and band plans where the stability margin can bind. A saturated_low plan
    is the softest plan that keeps the margin (against a brute-force search, NumPy and SciPy
    only), and where a plan with the margin reaches the target, the target is met. Before the
    softest plan was searched for, 11 of these 175 were saturated_low with a softer plan
    with the margin, 6 of those reaching the target."""
    margin = full.planning.stability_margin
    rng, search = np.random.default_rng(3), np.random.default_rng(0)
    wrong, below, saturated, reached = [], [], 0, 0
    for q, target, force, p, w in _margin_cases(right, full, rng, 175):
        res = full.plan(q, target, hand_force=force)
        k, got = target.stiffness, float(res.achieved_along[0])
        if res.min_eigenvalue < margin * (1.0 - 1e-9):
            below.append((round(k, 1), round(got, 1), res.status, round(res.min_eigenvalue, 3)))
        if res.status in ("ok", "approximate"):
            assert got == pytest.approx(k, rel=1e-6)
            reached += res.message.startswith("the stability margin binds")
            continue
        assert res.status == "saturated_low", res.status
        saturated += 1
        phi, _ = oracles.softest_with_margin(w, p.coupling, p.d_lo, p.d_hi, margin, search)
        if got > (1.0 / phi) * (1.0 + 1e-6):  # a softer plan keeps the margin
            # (target, returned, the softest with the margin [N/m], whether that reaches the target)
            wrong.append((round(k, 1), round(got, 1), round(1.0 / phi, 1), 1.0 / phi <= k))
    assert (wrong, below) == ([], [])
    assert saturated >= 3 and reached >= 3  # both cases are exercised


def test_a_target_softer_than_every_plan_gets_the_softest_with_the_margin(right, full):
    """Where the box's softest plan is stable but breaks the margin and the target is softer
    still, the plan is the softest with the margin (brute force), not the box's softest, in
    single plans, smooth plans and both trajectory paths."""
    margin = full.planning.stability_margin
    rng, search = np.random.default_rng(4), np.random.default_rng(0)
    points = []
    for q, target, force, p, w in _margin_cases(right, full, rng, 400):
        phi_lo = compliance_only(p.d_lo, p.coupling, w)
        if phi_lo == np.inf:
            continue
        k = 0.5 / phi_lo  # half the box's softest plan [N/m]
        if isinstance(target, DirectionTarget):
            soft = DirectionTarget(target.direction, k)
        else:
            soft = BandTarget(target.anchor, k)
        phi, _ = oracles.softest_with_margin(w, p.coupling, p.d_lo, p.d_hi, margin, search)
        points.append((TrajectoryPoint(q, soft, force), 1.0 / phi))
        if len(points) == 8:
            break
    assert len(points) == 8
    batch = full.plan_trajectory([pt for pt, _ in points])
    chained = full.plan_trajectory([pt for pt, _ in points], "smooth")
    for (pt, k_soft), traj, smooth in zip(points, batch, chained, strict=True):
        one = full.plan(pt.q, pt.target, hand_force=pt.hand_force)
        for res in (one, traj, smooth):
            assert res.status == "saturated_low"
            assert res.min_eigenvalue >= margin * (1.0 - 1e-9)
            assert float(res.achieved_along[0]) == pytest.approx(k_soft, rel=1e-6)


def test_gymnastics_point_2_with_preload_is_the_softest_with_the_margin(right, full):
    """With the band's preload, point 2 of the gymnastics scene cannot reach the band's
    100 N/m with the margin: its plan is the softest that keeps it (168.6 N/m; 185.3 before
    the softest plan was searched for)."""
    scene = load_scene()
    q = np.radians(scene.points[2])
    target = BandTarget(np.array(scene.anchor), scene.band_stiffness, scene.rest_length)
    res = full.plan(q, target)
    p = full.prepare(q, None, target, "full")
    margin = full.planning.stability_margin
    phi, _ = oracles.softest_with_margin(
        p.band_direction @ p.jacobian, p.coupling, p.d_lo, p.d_hi, margin, np.random.default_rng(0)
    )
    assert res.status == "saturated_low" and res.min_eigenvalue >= margin * (1.0 - 1e-9)
    assert float(res.achieved_along[0]) == pytest.approx(1.0 / phi, rel=1e-6)
    assert float(res.achieved_along[0]) == pytest.approx(168.64, abs=0.01)
