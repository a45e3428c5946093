"""Independent oracles for the planner: SciPy root finding and SLSQP in pressure space.

Used by the tests and by bench/bench_planner.py (the baseline the planner is timed against).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import brentq, minimize


def unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def along(bc, c):
    return 1.0 / (c @ bc @ c)


def reachable_range(arm, q, c, hand_force=None):
    """[k_min, k_max] along c from the joint intervals."""
    kin = arm.kinematics(q)
    tau = kin.gravity + (0 if hand_force is None else kin.jacobian.T @ hand_force)
    ivs = arm.joints.intervals(q, tau)
    w = (c @ kin.jacobian) ** 2
    return 1.0 / sum(w / [iv.kq_min for iv in ivs]), 1.0 / sum(w / [iv.kq_max for iv in ivs]), tau


def reachable_problems(arm, rng, count, random_q):
    """``count`` random (q, unit c, k) with every joint able to hold gravity and k at the
    geometric mean of the reachable range along c [N/m]."""
    found = 0
    while found < count:
        q = random_q(arm, rng, margin=0.1)
        c = unit(rng.normal(size=3))
        k_min, k_max, tau = reachable_range(arm, q, c)
        if all(iv.feasible for iv in arm.joints.intervals(q, tau)):
            found += 1
            yield q, c, float(np.sqrt(k_min * k_max))


def extreme_pressures(arm, q, tau, case):
    """Independent of the interval algebra: root-find the torque balance per joint.

    case "a": antagonists at their lowest pressure; case "c": agonists at 600 kPa."""
    pa, pb = [], []
    for j, qi, ti in zip(arm.joints.joints, q, tau, strict=True):
        ant_is_a = ti >= 0

        sign = 1.0 if ant_is_a else -1.0

        def torque_err(p_ant, p_ag):  # increasing in the agonist's pressure
            a, b = (p_ant, p_ag) if ant_is_a else (p_ag, p_ant)
            return sign * (j.torque(qi, a, b) - ti)

        if case == "a":
            p_ant = 0.0
            f = lambda p: torque_err(p_ant, p)  # noqa: E731
            if f(0.0) > 0:  # the agonist's liner alone pulls too much: raise the antagonist
                p_ag = 0.0
                p_ant = brentq(lambda p: torque_err(p, 0.0), 0.0, 600.0, xtol=1e-13)
            else:
                p_ag = brentq(f, 0.0, 600.0, xtol=1e-13)
        else:
            p_ag = 600.0
            g = lambda p: torque_err(p, p_ag)  # noqa: E731
            if g(600.0) > 0:  # even a full antagonist cannot balance: lower the agonist
                p_ant = 600.0
                p_ag = brentq(lambda p: torque_err(600.0, p), 0.0, 600.0, xtol=1e-13)
            else:
                p_ant = brentq(g, 0.0, 600.0, xtol=1e-13)
        a, b = (p_ant, p_ag) if ant_is_a else (p_ag, p_ant)
        pa.append(a)
        pb.append(b)
    return np.array(pa), np.array(pb)


def slsqp_pressure_space(arm, q, c, k, objective, starts=(300.0, 100.0, 500.0)):
    """Plan in pressure space with SciPy SLSQP: antagonist pressures [kPa] are the variables,
    agonists follow from Φ; the stiffness along c equals k [N/m]; ``objective(pa, pb)``.
    Returns (pa, pb, achieved stiffness [N/m], objective value)."""
    kin = arm.kinematics(q)
    tau = kin.gravity
    joints = arm.joints.joints

    def pressures(p_ant):
        return np.array(
            [j.controller(qi, ti, pi) for j, qi, ti, pi in zip(joints, q, tau, p_ant, strict=True)]
        ).T  # (2, 4): pa, pb

    def agonist(p_ant):
        pa, pb = pressures(p_ant)
        return np.where(tau >= 0, pb, pa)

    def compliance_along(p_ant):
        pa, pb = pressures(p_ant)
        return (
            c
            @ arm.stiffness(
                q, np.clip(pa, 0, 600), np.clip(pb, 0, 600), stiffness_model="joints"
            ).cartesian_compliance
            @ c
        )

    cons = [
        {"type": "eq", "fun": lambda p: (compliance_along(p) - 1.0 / k) * k},
        {"type": "ineq", "fun": lambda p: agonist(p) / 600.0},
        {"type": "ineq", "fun": lambda p: (600.0 - agonist(p)) / 600.0},
    ]
    best = None
    for x0 in (np.full(4, s) for s in starts):
        r = minimize(
            lambda p: objective(*pressures(p)),
            x0,
            method="SLSQP",
            bounds=[(0, 600)] * 4,
            constraints=cons,
            options={"ftol": 1e-12, "maxiter": 500},
        )
        if r.success and (best is None or r.fun < best.fun):
            best = r
    assert best is not None
    pa, pb = pressures(best.x)
    return pa, pb, 1.0 / compliance_along(best.x), best.fun


def softest_with_margin(w, h, lo, hi, margin, rng, samples=1500, polish=3):
    """Brute force for the softest plan along c that keeps the stability margin: the largest
    phi = w^T (D + H)^-1 w [m/N] over lo <= D <= hi [N m/rad] with lambda_min(D + H) >= margin
    [N m/rad], and its D. NumPy and SciPy only.

    phi decreases in every D_i, so its maximum lies on the stable set's lower boundary, and
    every point of that boundary is min(lo + t u, hi) for some u >= 0, t the least with the
    margin kept: a dense random scan of u (t by bisection), then SLSQP from the best few."""
    n = w.size
    eye = np.eye(n)

    def lam_min(d):
        return np.linalg.eigvalsh(h + d[:, :, None] * eye)[:, 0]

    def phi(d):
        y = np.linalg.solve(h + d[:, :, None] * eye, np.broadcast_to(w, d.shape)[:, :, None])[:, :, 0]
        return y @ w

    if lam_min(lo[None])[0] >= margin:
        return float(phi(lo[None])[0]), lo
    u = np.vstack([np.abs(rng.normal(size=(samples, n))), eye, np.ones((1, n))]) * (hi - lo)
    t_out, t_in = np.zeros(len(u)), np.max((hi - lo) / np.maximum(u, 1e-300), axis=1)
    for _ in range(48):
        mid = 0.5 * (t_out + t_in)
        ok = lam_min(np.minimum(lo + mid[:, None] * u, hi)) >= margin
        t_out, t_in = np.where(ok, t_out, mid), np.where(ok, mid, t_in)
    d = np.minimum(lo + t_in[:, None] * u, hi)
    d = d[lam_min(d) >= margin]  # (a ray whose far end breaks the margin too gives nothing)
    values = phi(d)
    best = (float(values.max()), d[int(values.argmax())])
    cons = [{"type": "ineq", "fun": lambda x: np.linalg.eigvalsh(h + np.diag(x * hi))[0] - margin}]
    for i in np.argsort(-values)[:polish]:
        r = minimize(
            lambda x: -float(w @ np.linalg.solve(h + np.diag(x * hi), w)),
            d[i] / hi,
            method="SLSQP",
            bounds=list(zip(lo / hi, np.ones(n), strict=True)),
            constraints=cons,
            options={"ftol": 1e-15, "maxiter": 400},
        )
        x = np.minimum(np.maximum(r.x * hi, lo), hi)
        if np.linalg.eigvalsh(h + np.diag(x))[0] >= margin * (1.0 - 1e-9):
            value = float(w @ np.linalg.solve(h + np.diag(x), w))
            if value > best[0]:
                best = (value, x)
    return best
