"""``min_pressure`` plans of direction/band targets at many points at once (trajectories).

The same equations as the single-point path of :class:`exoserve.planning.planner.Planner` (the
direction task, :mod:`exoserve.planning.direction`), on (N, ...)
arrays: Pinocchio's statics per point into stacked arrays, the input checks, band pulls,
torque commands and couplings on the batch, the joint algebra element-wise by the arm's
stacked joint (:meth:`exoserve.model.joint.AntagonisticJoints.stacked`), the least-pressure active
set on the batch (:mod:`exoserve.planning.least_pressure_batch`; with H = 0 it is the joints model's
closed form), the forward model and the answers on the batch. Points the batch cannot finish
(infeasible, unstable, a binding stability margin) are left to the single-point path.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from itertools import repeat
from typing import NamedTuple

import numpy as np

from exoserve.deadline import TimedOut
from exoserve.errors import InputError, SingularConfiguration
from exoserve.model.joint import RANGE_TOLERANCE, JointInterval
from exoserve.model.robot import load_stiffnesses
from exoserve.planning.context import PlanContext
from exoserve.planning.direction import AlongProblem, smooth_convex
from exoserve.planning.least_pressure import least_inverse_sum
from exoserve.planning.least_pressure_batch import least_pressures
from exoserve.planning.least_pressure_coupled import least_pressure
from exoserve.planning.objectives import SmoothTerms
from exoserve.planning.plans import (
    EDGE_TOLERANCE,
    SINGULAR_DIRECTION,
    SINGULAR_WEIGHT,
    ZERO_WEIGHT,
    PlanResult,
    Previous,
    TrajectoryPoint,
    direction_status,
)
from exoserve.planning.targets import BandTarget, DirectionTarget
from exoserve.planning.tasks import check_target
from exoserve.stiffness.compliance import cartesian_compliance, cartesian_stiffness
from exoserve.stiffness.joint_space import are_stable, compliances_along, is_stable, joint_space_states


class _Batch(NamedTuple):
    """The per-point quantities of N direction/band points, stacked: angles q (N, h) [rad],
    hand positions (N, 3) [m], Jacobians (N, 3, h) [m/rad], torque commands (N, h) [N m],
    couplings H (N, h, h) [N m/rad], unit directions (N, 3), target stiffnesses (N,) [N/m],
    band pulls [N] (or None), the stacked joint intervals, w = J^T c (N, h) [m/rad] and the
    reachable compliances along c at the stiffest and softest plans (N,) [m/N]."""

    q: np.ndarray
    pos: np.ndarray
    jac: np.ndarray
    tau: np.ndarray
    coupling: np.ndarray
    dirs: np.ndarray
    k: np.ndarray
    bands: list
    iv: JointInterval
    wj: np.ndarray
    w: np.ndarray  # (N, h) (j_i . c)^2 [m^2/rad^2], the smallest zeroed for the joints model
    b_min: np.ndarray
    b_max: np.ndarray
    ok: np.ndarray  # (N,) the points the batch plans (the others: the point-by-point path)

    def take(self, idx: np.ndarray) -> _Batch:
        """The points ``idx`` (indices) of the batch."""
        iv = JointInterval(*(np.asarray(x)[idx] for x in self.iv))
        bands = [self.bands[i] for i in idx.tolist()]
        arrays = {f: getattr(self, f)[idx] for f in self._fields if f not in ("bands", "iv")}
        return _Batch(**arrays, bands=bands, iv=iv)


def _poses_one_by_one(planner: PlanContext, points: Sequence[TrajectoryPoint], stiffness_model: str):
    """Every point's checked angles, pose, torque command, coupling, direction, stiffness and
    band pull, one point at a time (the error path: it names the first bad point)."""
    n, h = len(points), planner.h
    q, pos, jac, tau = np.empty((n, h)), np.empty((n, 3)), np.empty((n, 3, h)), np.empty((n, h))
    dirs, k = np.empty((n, 3)), np.empty(n)
    coupling = np.zeros((n, h, h))
    bands: list[np.ndarray | None] = []
    for i, pt in enumerate(points):
        try:
            check_target(planner, pt.target)
            target = pt.target
            ql, kin, t, hh, band = planner.pose(pt.q, pt.hand_force, target, stiffness_model)
            if isinstance(target, DirectionTarget):
                dirs[i] = target.direction
            elif isinstance(target, BandTarget):
                dirs[i] = target.direction_from(kin.position)
            else:  # pragma: no cover - the caller passes direction and band targets only
                raise InputError("a batch plans direction and band targets only")
        except InputError as exc:
            exc.args = (f"point {i}: {exc}",)
            raise
        q[i], pos[i], jac[i], tau[i], k[i] = ql, kin.position, kin.jacobian, t, target.stiffness
        coupling[i] = hh
        bands.append(band)
    return q, pos, jac, tau, coupling, dirs, k, bands


def _poses(planner: PlanContext, points: Sequence[TrajectoryPoint], stiffness_model: str):
    """What :func:`_poses_one_by_one` returns, on the whole batch: the Pinocchio calls per
    point, the checks, band pulls, torque commands and couplings on (N, ...) arrays. Where a
    check fails, the one-by-one path runs and raises the error that names the point."""
    n, joint, limits = len(points), planner.stacked_joint, planner.limits
    try:
        q = np.array([pt.q for pt in points], dtype=float)
    except (TypeError, ValueError):
        q = None
    if q is None or q.shape != (n, planner.h) or not np.all(np.isfinite(q)):
        return _poses_one_by_one(planner, points, stiffness_model)
    lo, hi = np.asarray(joint.qmin), np.asarray(joint.qmax)
    if np.any(q < lo - RANGE_TOLERANCE) or np.any(q > hi + RANGE_TOLERANCE):
        return _poses_one_by_one(planner, points, stiffness_model)
    q = np.clip(q, lo, hi)
    # the distinct targets (a trajectory's points often share one object), and each point's
    index: dict[int, int] = {}
    distinct: list = []
    which = np.empty(n, np.intp)
    force = np.zeros((n, 3))
    try:
        for i, pt in enumerate(points):
            t = pt.target
            j = index.get(id(t))
            if j is None:
                j = index[id(t)] = len(distinct)
                distinct.append(t)
                check_target(planner, t)
            which[i] = j
            if pt.hand_force is not None:
                f = planner.check_hand_force(pt.hand_force)
                if f is not None:
                    force[i] = f
    except InputError:
        return _poses_one_by_one(planner, points, stiffness_model)
    if not all(isinstance(t, DirectionTarget | BandTarget) for t in distinct):  # pragma: no cover
        raise InputError("a batch plans direction and band targets only")
    is_band = np.array([isinstance(t, BandTarget) for t in distinct])[which]
    k = np.array([t.stiffness for t in distinct])[which]
    vec = np.array([t.anchor if isinstance(t, BandTarget) else t.direction for t in distinct])[which]
    rest = np.array([getattr(t, "rest_length", None) for t in distinct], dtype=float)[which]  # NaN: none
    st = planner.arm.chain.statics_batch(q)
    # a band's direction: from the hand to its anchor, scaled first as unit_direction does
    to_anchor = np.where(is_band[:, None], vec - st.position, vec)
    scale = np.abs(to_anchor).max(axis=1)
    if not np.all(scale > 0.0):  # a band of zero length: the error names the point
        return _poses_one_by_one(planner, points, stiffness_model)
    unit = to_anchor / scale[:, None]
    dirs = np.where(is_band[:, None], unit / np.sqrt(np.einsum("ni,ni->n", unit, unit))[:, None], vec)
    pulled = is_band & ~np.isnan(rest)
    length = np.sqrt(np.einsum("ni,ni->n", to_anchor, to_anchor))
    stretch = np.where(pulled, np.maximum(0.0, length - np.where(pulled, rest, 0.0)), 0.0)
    pull = (k * stretch)[:, None] * dirs
    device = force + pull
    if np.any(np.abs(device).max(axis=1) > limits.max_hand_force):  # the band's pull is too strong
        return _poses_one_by_one(planner, points, stiffness_model)
    tau = st.gravity + np.einsum("nki,nk->ni", st.jacobian, device)
    if stiffness_model == "full":
        coupling = st.gravity_stiffness + load_stiffnesses(st.jacobian, st.axes, device)
    else:
        coupling = np.zeros((n, planner.h, planner.h))
    bands = [p if on else None for p, on in zip(pull, pulled.tolist(), strict=True)]
    return q, st.position, st.jacobian, tau, coupling, dirs, k, bands


def _prepare_batch(planner: PlanContext, points: Sequence[TrajectoryPoint], stiffness_model: str) -> _Batch:
    """Every point's pose, torque command, intervals and reachable range. ``ok`` is False
    where a joint cannot hold its torque or even the stiffest plan is unstable: the
    point-by-point path plans (and reports) those points."""
    q, pos, jac, tau, coupling, dirs, k, bands = _poses(planner, points, stiffness_model)
    iv = planner.stacked_joint.interval(q, tau)
    ok = np.all(iv.feasible, axis=1)
    wj = np.einsum("nk,nkh->nh", dirs, jac)
    tiny = SINGULAR_WEIGHT * np.abs(jac).max(axis=(1, 2))
    wj = np.where(np.abs(wj) <= tiny[:, None], 0.0, wj)  # joints that cannot move the hand along c
    w = wj**2
    wmax = w.max(axis=1)
    singular = ok & (wmax <= tiny**2)
    if np.any(singular):
        raise SingularConfiguration(f"point {int(np.argmax(singular))}: {SINGULAR_DIRECTION}")
    if stiffness_model == "joints":
        w = np.where(w < ZERO_WEIGHT * wmax[:, None], 0.0, w)
        b_min, b_max = (w * (1.0 / iv.kq_max)).sum(axis=1), (w * (1.0 / iv.kq_min)).sum(axis=1)
    else:  # the reachable range of every point in two batched solves (docs/model.md §6b)
        b_min = compliances_along(iv.kq_max, coupling, wj)  # +inf: unstable even at the stiffest
        b_max = compliances_along(iv.kq_min, coupling, wj)
        ok &= b_min < np.inf
    return _Batch(
        q=q,
        pos=pos,
        jac=jac,
        tau=tau,
        coupling=coupling,
        dirs=dirs,
        k=k,
        bands=bands,
        iv=iv,
        wj=wj,
        w=w,
        b_min=b_min,
        b_max=b_max,
        ok=ok,
    )


def plan_directions_batch(
    planner: PlanContext, points: Sequence[TrajectoryPoint], stiffness_model: str = "full"
) -> list[PlanResult | None]:
    """``min_pressure`` for N direction/band points: the joint algebra element-wise on
    (N, h) arrays (the stacked joint), the active set on the batch (with H = 0 it is the
    closed form of the joints model), the forward model on the batch. The same equations as
    the single-point path. An entry is None where a joint cannot hold its torque, even the
    stiffest plan is unstable, the stability margin binds or a plan comes out unstable: the
    point-by-point path plans and reports those points."""
    whole = _prepare_batch(planner, points, stiffness_model)
    kept = np.flatnonzero(whole.ok)
    if kept.size == 0:
        return [None] * len(points)
    bt = whole if kept.size == len(points) else whole.take(kept)
    iv, b_min, b_max = bt.iv, bt.b_min, bt.b_max
    b = 1.0 / bt.k
    high = b < b_min * (1.0 - EDGE_TOLERANCE)
    low = b > b_max * (1.0 + EDGE_TOLERANCE)
    beta = iv.total_pressure_slope()
    kq_min, kq_max = np.asarray(iv.kq_min), np.asarray(iv.kq_max)
    mid = np.flatnonzero(~(high | low))
    if stiffness_model == "joints":  # H = 0: the active set is the closed form
        acting = bt.w > 0.0  # the joints that act along c (negligible weights zeroed)
        kq_plan = np.where(high[:, None] & acting, kq_max, kq_min)
        w_along, coupling, margin = np.where(acting, bt.wj, 0.0), bt.coupling, 0.0
        b_mid = np.clip(b[mid], b_min[mid], b_max[mid])  # within the edge tolerance: onto the range
    else:
        kq_plan = np.where(high[:, None], kq_max, kq_min)
        w_along, coupling, margin = bt.wj, bt.coupling, planner.planning.stability_margin
        b_mid = b[mid]
    unsolved: list[int] = []
    if stiffness_model == "full":  # softer than every plan, whose softest breaks the margin
        soft = np.flatnonzero(low)
        if soft.size:
            keeps = are_stable(kq_min[soft], coupling[soft], margin)
            unsolved.extend(soft[~keeps].tolist())  # the point-by-point path plans them
    if mid.size:  # the active set on the batch; the points it hands back, one by one
        sol = least_pressures(
            beta[mid], w_along[mid], coupling[mid], b=b_mid, lo=kq_min[mid], hi=kq_max[mid], margin=margin
        )
        kq_plan[mid] = sol.d
        for k in np.flatnonzero(~sol.solved).tolist():
            i = int(mid[k])
            if stiffness_model == "joints":
                s_lo, s_hi = (1.0 / kq_max[i]).tolist(), (1.0 / kq_min[i]).tolist()
                kq_plan[i] = 1.0 / np.array(
                    least_inverse_sum(beta[i].tolist(), bt.w[i].tolist(), float(b_mid[k]), s_lo, s_hi)
                )
                continue
            one = least_pressure(
                beta[i], bt.wj[i], coupling[i], b=float(b[i]), lo=kq_min[i], hi=kq_max[i], margin=margin
            )
            if one.converged:
                kq_plan[i] = one.d
            else:  # the margin binds: the point-by-point path solves it (by SQP)
                unsolved.append(i)
    statuses = [
        direction_status(bool(hi_), bool(lo_), float(ki), float(1.0 / bmin), float(1.0 / bmax))
        for hi_, lo_, ki, bmin, bmax in zip(high, low, bt.k, b_min, b_max, strict=True)
    ]
    plans = _results(planner, bt, kq_plan, statuses, stiffness_model)
    for i in unsolved:
        plans[i] = None
    if kept.size == len(points):
        return plans
    out: list[PlanResult | None] = [None] * len(points)
    for i, plan in zip(kept.tolist(), plans, strict=True):
        out[i] = plan
    return out


def plan_smooth_batch(
    planner: PlanContext,
    points: Sequence[TrajectoryPoint],
    previous: Previous | None,
    rho: float,
    alone: Callable[[int, Previous | None], PlanResult],
) -> list[PlanResult] | None:
    """``smooth`` for N direction/band points of the full model, in order: the preparation and
    the forward model on the batch, the solve per point (it needs the previous point's plan).
    Each point's convex case (docs/model.md §6) is solved here; a point that needs the
    general method is planned by the point-by-point path, and the batch goes on from its
    pressures, as it does for a point where a joint cannot hold its torque or even the
    stiffest plan is unstable. The same answers as planning the points one by one; None where
    a plan comes out unstable (the point-by-point path then plans them all). ``alone(i,
    previous)``: the plan of point i by itself, after ``previous`` (the single-point path, with
    each point's deadline; it names the point in an input error)."""
    bt = _prepare_batch(planner, points, "full")
    iv, b_min, b_max = bt.iv, bt.b_min, bt.b_max
    n = len(points)
    b = 1.0 / bt.k
    high = b < b_min * (1.0 - EDGE_TOLERANCE)
    low = b > b_max * (1.0 + EDGE_TOLERANCE)
    beta = iv.total_pressure_slope()
    margin = planner.planning.stability_margin
    pmin, pmax = planner.joints.p_min, planner.joints.p_max
    # p_x = alpha_x + gamma_x Kq for bundles a and b at every point (the stacked maps)
    (aa, ga), (ab, gb) = iv.bundle_pressure_maps()
    # smooth's objective sum c_i (D_i - t_i)^2 + rho beta.D: c and rho beta do not depend on
    # the previous plan; t does (the previous pressures, in this point's maps)
    cc_a, cc_ab = ga * ga, ga * ga + gb * gb
    beta_rho = rho * beta
    kq_plan = np.where(high[:, None], np.asarray(iv.kq_max), np.asarray(iv.kq_min))
    statuses: list[tuple[str, str]] = []
    single: dict[int, PlanResult] = {}  # points planned one by one
    prev_a = prev_b = None
    if previous is not None:
        prev_a = np.asarray(previous.pressure_a, float)
        prev_b = None if previous.pressure_b is None else np.asarray(previous.pressure_b, float)
    i = 0
    try:
        for i in range(n):
            statuses.append(
                direction_status(bool(high[i]), bool(low[i]), float(bt.k[i]), 1.0 / b_min[i], 1.0 / b_max[i])
            )
            lo, hi, h = iv.kq_min[i], iv.kq_max[i], bt.coupling[i]
            # softer than every plan, whose softest breaks the margin: planned one by one
            soft_alone = bool(low[i]) and bool(bt.ok[i]) and not is_stable(lo, h, margin)
            if not bt.ok[i] or not (high[i] or low[i]) or soft_alone:
                if not bt.ok[i] or soft_alone:  # the point-by-point path plans and reports it
                    sol = None
                elif prev_a is None:  # the first point without a previous plan: least pressure
                    sol = least_pressure(beta[i], bt.wj[i], h, b=float(b[i]), lo=lo, hi=hi, margin=margin)
                else:
                    if prev_b is None:
                        cc, t = cc_a[i], ga[i] * (prev_a - aa[i]) / cc_a[i]
                    else:
                        cc = cc_ab[i]
                        t = (ga[i] * (prev_a - aa[i]) + gb[i] * (prev_b - ab[i])) / cc
                    start = (
                        2.0 * kq_plan[i - 1] - kq_plan[i - 2]
                        if i >= 2 and i - 1 not in single and i - 2 not in single
                        else None
                    )
                    terms = SmoothTerms(cc=cc, t=t, beta_rho=beta_rho[i])
                    problem = AlongProblem(w=bt.wj[i], h=h, b=float(b[i]), lo=lo, hi=hi, margin=margin)
                    sol = smooth_convex(terms, problem, start).solution
                if sol is None or not sol.converged:
                    res = alone(i, None if prev_a is None else Previous(prev_a, prev_b))
                    single[i] = res
                    kq_plan[i] = res.joint_stiffness
                    prev_a, prev_b = res.pressure_a, res.pressure_b
                    continue
                kq_plan[i] = sol.d
            p_ant = (kq_plan[i] - iv.kq0[i]) / iv.sigma[i]
            p_ag = iv.u[i] + iv.v[i] * p_ant
            ant_a = np.asarray(iv.antagonist_is_a)[i]
            prev_a = np.clip(np.where(ant_a, p_ant, p_ag), pmin, pmax)
            prev_b = np.clip(np.where(ant_a, p_ag, p_ant), pmin, pmax)
    except TimedOut as exc:  # the trajectory's time limit, at point i
        exc.done = exc.done or i
        raise

    kept = np.flatnonzero(bt.ok)
    plans = (
        _results(planner, bt.take(kept), kq_plan[kept], [statuses[i] for i in kept.tolist()], "full")
        if kept.size
        else []
    )
    if any(plan is None for plan in plans):  # a plan came out unstable: the later points chain from it
        return None
    out = [single.get(i) for i in range(n)]
    for i, plan in zip(kept.tolist(), plans, strict=True):
        out[i] = single.get(i, plan)
    return out  # type: ignore[return-value]


def _results(
    planner: PlanContext, bt: _Batch, kq_plan: np.ndarray, statuses, stiffness_model: str
) -> list[PlanResult | None]:
    """The forward model on the batch at the planned joint stiffnesses [N m/rad], as plans;
    None for a plan that comes out unstable (the point-by-point path then reports it)."""
    iv, joint = bt.iv, planner.stacked_joint
    q, jac, coupling, dirs, k = bt.q, bt.jac, bt.coupling, bt.dirs, bt.k
    pa, pb = iv.pressures_for_stiffness(kq_plan)
    pmin, pmax = planner.joints.p_min, planner.joints.p_max
    pa, pb = np.clip(pa, pmin, pmax), np.clip(pb, pmin, pmax)
    torque, kq = joint.torque_and_stiffness(q, pa, pb)  # the forward model, recomputed
    if stiffness_model == "joints":
        bc = cartesian_compliance(jac, 1.0 / kq)
        states = None
    else:
        k_space, lam_min, bc = joint_space_states(jac, kq, coupling)
        unstable = np.isnan(bc[:, 0, 0])
        bc[unstable] = np.eye(3)  # placeholders: those points' answers are None
        states = (k_space, lam_min)
    kc = cartesian_stiffness(bc)
    achieved = 1.0 / np.einsum("ni,nij,nj->n", dirs, bc, dirs)
    if states is None:
        k_space, lam_min = kq[:, :, None] * np.eye(kq.shape[1]) + coupling, kq.min(axis=1)
    else:
        k_space, lam_min = states
    # every field as a column of N values
    columns = {
        "status": [st for st, _ in statuses],
        "pressure_a": pa,
        "pressure_b": pb,
        "joint_torque": torque,
        "torque_command": bt.tau,
        "joint_stiffness": kq,
        "stiffness_min": np.asarray(iv.kq_min),
        "stiffness_max": np.asarray(iv.kq_max),
        "cartesian_compliance": bc,
        "cartesian_stiffness": kc,
        "position": bt.pos,
        "directions": dirs[:, None, :],
        "achieved_along": achieved[:, None],
        "target_along": k[:, None],
        "residual": repeat(None),
        "infeasible_joints": repeat(()),
        "message": [msg for _, msg in statuses],
        "iterations": repeat(0),
        "stiffness_model": repeat(stiffness_model),
        "along": repeat("force"),
        "joint_space_stiffness": k_space,
        "min_eigenvalue": lam_min.tolist(),
        "band_force": bt.bands,
        "principal_stiffness": repeat(None),
        "target_principal_stiffness": repeat(None),
        "uncapped_status": repeat(None),  # a batch is not capped (points with t plan alone)
    }
    # By name, not by position: the columns are keyed by field, zipped in PlanResult's own field
    # order, and one missing or extra raises (a keyword call per plan costs 8 us a point).
    if columns.keys() != set(PlanResult._fields):  # pragma: no cover - a field added to one only
        raise AssertionError(f"batch columns {sorted(columns)} are not PlanResult's fields")
    rows = zip(*(columns[f] for f in PlanResult._fields), strict=False)  # (repeat() columns are endless)
    plans: list[PlanResult | None] = list(map(PlanResult._make, rows))
    if states is not None:
        for i in np.flatnonzero(unstable).tolist():
            plans[i] = None
    return plans
