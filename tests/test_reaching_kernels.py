"""The reaching barrier's written-out pieces (:mod:`exoserve.planning.stability_margin`, issue 28's
CPU tail).

* ``_reach_terms4``, ``_dot4`` and ``_log_diag4`` (the barrier's gradient and Hessian, its
  objective and its log-determinant at n = 4) give the loops' floats bit for bit, so the barrier
  takes the same path: its line search and stopping rules compare floats.
* ``_onto_level`` (Newton's method along the segment, for the answer's last move onto phi = b)
  lands where ``_toward``'s bisection does, to rounding, and never past the level.
* ``softest_lower_bound`` bounds the softest plan with the margin from below, so where it is
  softer than the target the least-pressure plan with the margin runs its barrier first and
  skips the softest plan's search where that plan meets the target."""

from __future__ import annotations

import numpy as np

from exoserve.planning import stability_margin as sm
from exoserve.planning.small_linalg import chol_inverse, cholesky, floats, phi_factor
from tests.bits import bits


def _spd(rng: np.random.Generator, scale: float) -> list[list[float]]:
    a = rng.normal(size=(4, 4)) * scale
    return floats(a @ a.T + 0.1 * scale * scale * np.eye(4))


def test_the_written_out_barrier_terms_give_the_loopsbits():
    rng = np.random.default_rng(28)
    for _ in range(500):
        scale = 10.0 ** rng.uniform(-2.0, 2.0)
        inv = chol_inverse(cholesky(_spd(rng, scale)))
        n_inv = chol_inverse(cholesky(_spd(rng, scale)))
        y = floats(rng.normal(size=4) * 10.0 ** rng.uniform(-3.0, 1.0))
        br = float(10.0 ** rng.uniform(-6.0, 1.0))
        assert bits(sm._reach_terms4(y, inv, n_inv, br)) == bits(sm._reach_terms(y, inv, n_inv, br))
        a, b = floats(rng.normal(size=4)), floats(rng.normal(size=4) * scale)
        assert bits(sm._dot4(a, b)) == bits(sm._dot(a, b))
        chol = cholesky(_spd(rng, scale))
        assert bits(sm._log_diag4(chol)) == bits(sm._log_diag(chol))


def test_the_kkt_finishs_written_out_dot_gives_sums_bits():
    """kkt_polish._dot4 (the KKT residual's and y's dot products at 4 joints, written out)
    against sum() of the products, bit for bit, signed zeros included (sum starts from 0)."""
    from exoserve.planning import kkt_polish

    rng = np.random.default_rng(30)
    for _ in range(2000):
        a = floats(rng.normal(size=4) * 10.0 ** rng.uniform(-8.0, 8.0, 4))
        b = floats(rng.normal(size=4) * 10.0 ** rng.uniform(-8.0, 8.0, 4))
        if rng.uniform() < 0.2:
            a[int(rng.integers(4))] = -0.0
        assert bits(kkt_polish._dot4(a, b)) == bits(sum(x * y for x, y in zip(a, b, strict=True)))
        assert bits(kkt_polish._dot(a, b)) == bits(kkt_polish._dot4(a, b))
    zeros = [-0.0, 0.0, -0.0, 0.0]
    assert bits(kkt_polish._dot4(zeros, [1.0] * 4)) == bits(sum(x * 1.0 for x in zeros))


def test_newton_onto_the_level_lands_where_the_bisection_does_and_never_past_it():
    """Random segments from a plan softer than b to a stiffer one (phi decreasing along it):
    phi >= b at Newton's point and within 1e-12 of b (relative), as at the bisection's; the
    two points within 1e-9 of the segment of each other (where phi is flat along it, a point
    1e-12 of the segment off is on the level to rounding too)."""
    rng = np.random.default_rng(29)
    checked = 0
    for _ in range(400):
        a = rng.normal(size=(4, 4))
        h = 0.5 * (a + a.T) * rng.uniform(0.0, 3.0)
        lo_eig = float(np.linalg.eigvalsh(h)[0])
        soft = np.full(4, max(0.0, -lo_eig)) + rng.uniform(0.05, 2.0, 4)
        stiff = soft + rng.uniform(0.0, 50.0, 4)
        w = rng.normal(size=4)
        p_soft = phi_factor(floats(soft), floats(h), floats(w))[0]
        p_stiff = phi_factor(floats(stiff), floats(h), floats(w))[0]
        if not p_soft > p_stiff * (1.0 + 1e-6):
            continue
        b = p_stiff + float(rng.uniform(1e-6, 1.0)) * (p_soft - p_stiff)
        bis = np.array(sm._toward(soft, stiff, h, w, b))
        new = np.array(sm._onto_level(soft, stiff, h, w, b))
        span = float(np.max(np.abs(stiff - soft)))
        assert float(np.max(np.abs(new - bis))) <= 1e-9 * span, (bis, new)
        phi = phi_factor(floats(new), floats(h), floats(w))[0]
        phi_bis = phi_factor(floats(bis), floats(h), floats(w))[0]
        assert phi >= b
        assert phi <= b * (1.0 + 1e-12), (phi / b - 1.0, phi_bis / b - 1.0)
        checked += 1
    assert checked >= 300


def test_the_softest_plans_lower_bound_is_below_it_and_above_the_stiffest_plan():
    """stability_margin.softest_lower_bound: phi at a point that keeps the margin, so at most
    the softest plan's with the margin and at least the stiffest plan's, over random couplings
    and margins that bind in the box."""
    from exoserve.stiffness.joint_space import compliance_only, is_stable

    rng = np.random.default_rng(30)
    checked = 0
    for _ in range(300):
        a = rng.normal(size=(4, 4)) * rng.uniform(0.5, 5.0)
        h = 0.5 * (a + a.T)
        lo = rng.uniform(0.5, 10.0, 4)
        hi = lo + rng.uniform(5.0, 60.0, 4)
        if not is_stable(hi, h):
            continue
        top = float(np.linalg.eigvalsh(h + np.diag(hi))[0])
        margin = top * float(rng.uniform(0.1, 0.9))
        if is_stable(lo, h, margin):
            continue  # (the margin binds nowhere in the box)
        w = rng.normal(size=4)
        bound = sm.softest_lower_bound(w, h, lo, hi, margin)
        soft = sm.softest_with_margin(w, h, lo, hi, margin)
        assert bound <= soft.value * (1.0 + 1e-12)
        assert bound >= compliance_only(hi, h, w) * (1.0 - 1e-12)
        checked += 1
    assert checked >= 100, checked


# direction:422 of bench/bench_plan_cpu.py: least pressure, the stability margin binds
_REACHES_WITH_MARGIN = {
    "arm": "right",
    "frame": "robot",
    "q": [0.783665, 0.856576, 0.08113045618586995, -0.2852142830656778],
    "target": {"kind": "direction", "direction": [-0.2786, 0.314049, 0.0], "stiffness": 375.429379},
    "objective": "min_pressure",
    "stiffness_model": "full",
    "hand_force": [1e-30, -33.07887205258488, 8.211569985665696],
}


def test_where_a_plan_with_the_margin_reaches_the_target_the_barrier_goes_first_without_the_search(
    monkeypatch,
):
    """direction:422: the margin binds (the least-pressure plan without it breaks it), and a
    point between the stiffest and the softest plan keeps the margin and is softer than the
    target, so the softest plan with the margin cannot be stiffer than it: the barrier goes
    first, its plan meets the target, and the softest plan's search (1-3 ms) is not run. The
    same answer as with the search first (the bound's test off)."""
    from exoserve.api.schemas import PlanRequest
    from exoserve.api.service import Service
    from exoserve.api.settings import ServiceSettings
    from exoserve.planning import barrier

    searched, solved = [], []
    real_soft, real_along = sm.softest_with_margin, barrier.solve_along

    def soft(*args):
        searched.append(1)
        return real_soft(*args)

    def along(*args, **kwargs):
        solved.append(1)
        return real_along(*args, **kwargs)

    monkeypatch.setattr(sm, "softest_with_margin", soft)
    monkeypatch.setattr(barrier, "solve_along", along)
    req = PlanRequest.model_validate(_REACHES_WITH_MARGIN)
    got, _ = Service(ServiceSettings(plan_deadline_ms=60_000)).plan(req)
    assert got["status"] == "ok"
    assert solved == [1] and searched == []
    monkeypatch.setattr(sm, "softest_lower_bound", lambda *args: -np.inf)
    again, _ = Service(ServiceSettings(plan_deadline_ms=60_000)).plan(req)
    assert searched == [1]
    assert again["status"] == "ok"
    for key in ("pressure_a", "pressure_b"):
        np.testing.assert_allclose(got[key], again[key], rtol=0.0, atol=1e-9)
