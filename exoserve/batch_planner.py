"""``min_pressure`` plans of direction/band targets at many points at once (trajectories).

The same equations as the single-point path of :class:`exoserve.planner.Planner`: the joint
algebra evaluated element-wise on (N, h) arrays by the arm's stacked joint
(:meth:`exoserve.joint.AntagonisticJoints.stacked`), the exact closed form
(:mod:`exoserve.least_pressure`) per point, the forward model on the whole batch.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from exoserve.along_direction import least_pressure
from exoserve.compliance import cartesian_compliance, cartesian_stiffness
from exoserve.errors import InputError, SingularConfiguration
from exoserve.joint import JointInterval
from exoserve.joint_space import compliances_along, joint_space_states
from exoserve.least_pressure import least_inverse_sum
from exoserve.plans import (
    EDGE_TOLERANCE,
    SINGULAR_DIRECTION,
    ZERO_WEIGHT,
    PlanResult,
    Previous,
    TrajectoryPoint,
    direction_status,
)
from exoserve.targets import BandTarget, DirectionTarget

if TYPE_CHECKING:
    from exoserve.planner import Planner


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


def _prepare_batch(
    planner: Planner, points: Sequence[TrajectoryPoint], stiffness_model: str
) -> _Batch | None:
    """Every point's pose, torque command, intervals and reachable range; None where a joint
    cannot hold its torque or a plan is unstable (the point-by-point path then reports it)."""
    n, h = len(points), planner.h
    q, pos, jac, tau = np.empty((n, h)), np.empty((n, 3)), np.empty((n, 3, h)), np.empty((n, h))
    dirs, k = np.empty((n, 3)), np.empty(n)
    coupling = np.zeros((n, h, h))
    bands: list[np.ndarray | None] = []
    for i, pt in enumerate(points):
        try:
            planner.check_target(pt.target)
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
    iv = planner.stacked_joint.interval(q, tau)
    if not np.all(iv.feasible):
        return None
    wj = np.einsum("nk,nkh->nh", dirs, jac)
    w = wj**2
    wmax = w.max(axis=1)
    if np.any(wmax <= 0.0):
        raise SingularConfiguration(f"point {int(np.argmin(wmax))}: {SINGULAR_DIRECTION}")
    if stiffness_model == "joints":
        w = np.where(w < ZERO_WEIGHT * wmax[:, None], 0.0, w)
        b_min, b_max = (w * (1.0 / iv.kq_max)).sum(axis=1), (w * (1.0 / iv.kq_min)).sum(axis=1)
    else:  # the reachable range of every point in two batched solves (docs/model.md §6b)
        b_min = compliances_along(iv.kq_max, coupling, wj)  # +inf: unstable even at the stiffest
        b_max = compliances_along(iv.kq_min, coupling, wj)
        if np.any(b_min == np.inf):
            return None
    return _Batch(q, pos, jac, tau, coupling, dirs, k, bands, iv, wj, w, b_min, b_max)


def plan_directions_batch(
    planner: Planner, points: Sequence[TrajectoryPoint], stiffness_model: str = "full"
) -> list[PlanResult] | None:
    """``min_pressure`` for N direction/band points: the joint algebra element-wise on
    (N, h) arrays (the stacked joint), the closed form (joints) or the exact active set (full)
    per point, the forward model on the batch. The same equations as the single-point path;
    None if a point cannot hold its torque or is unstable (the point-by-point path then
    reports it)."""
    bt = _prepare_batch(planner, points, stiffness_model)
    if bt is None:
        return None
    iv, b_min, b_max = bt.iv, bt.b_min, bt.b_max
    b = 1.0 / bt.k
    high = b < b_min * (1.0 - EDGE_TOLERANCE)
    low = b > b_max * (1.0 + EDGE_TOLERANCE)
    beta = iv.total_pressure_slope()
    if stiffness_model == "joints":
        w = bt.w
        s_lo, s_hi = 1.0 / iv.kq_max, 1.0 / iv.kq_min
        s = np.where(high[:, None] & (w > 0.0), s_lo, s_hi)
        for i in np.flatnonzero(~(high | low)).tolist():
            bi = min(max(float(b[i]), float(b_min[i])), float(b_max[i]))
            s[i] = least_inverse_sum(beta[i].tolist(), w[i].tolist(), bi, s_lo[i].tolist(), s_hi[i].tolist())
        kq_plan = 1.0 / s
    else:
        margin = planner.planning.stability_margin
        kq_plan = np.where(high[:, None], np.asarray(iv.kq_max), np.asarray(iv.kq_min))
        rows = [x.tolist() for x in (beta, bt.wj, iv.kq_min, iv.kq_max, b)]  # floats, once
        for i in np.flatnonzero(~(high | low)).tolist():
            sol = least_pressure(
                rows[0][i], rows[1][i], bt.coupling[i], rows[4][i], rows[2][i], rows[3][i], margin
            )
            if not sol.converged:
                return None
            kq_plan[i] = sol.d
    statuses = [
        direction_status(bool(hi_), bool(lo_), float(ki), float(1.0 / bmin), float(1.0 / bmax))
        for hi_, lo_, ki, bmin, bmax in zip(high, low, bt.k, b_min, b_max, strict=True)
    ]
    return _results(planner, bt, kq_plan, statuses, stiffness_model)


def plan_smooth_batch(
    planner: Planner,
    points: Sequence[TrajectoryPoint],
    previous: Previous | None,
    rho: float,
) -> list[PlanResult] | None:
    """``smooth`` for N direction/band points of the full model, in order: the preparation and
    the forward model on the batch, the solve per point (it needs the previous point's plan).
    Each point's convex case (docs/model.md §6) is solved here; a point that needs the
    general method is planned by the point-by-point path, and the batch goes on from its
    pressures. The same answers as planning the points one by one; None where the batch
    cannot prepare (the point-by-point path then reports it)."""
    bt = _prepare_batch(planner, points, "full")
    if bt is None:
        return None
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
    for i in range(n):
        statuses.append(
            direction_status(bool(high[i]), bool(low[i]), float(bt.k[i]), 1.0 / b_min[i], 1.0 / b_max[i])
        )
        lo, hi, h = iv.kq_min[i], iv.kq_max[i], bt.coupling[i]
        if not (high[i] or low[i]):
            if prev_a is None:  # the first point without a previous plan: least pressure
                sol = least_pressure(beta[i], bt.wj[i], h, float(b[i]), lo, hi, margin)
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
                sol = planner.smooth_convex(
                    cc, t, beta_rho[i], bt.wj[i], h, float(b[i]), lo, hi, "full", start
                )[2]
            if sol is None or not sol.converged:
                pt = points[i]
                prev = None if prev_a is None else Previous(prev_a, prev_b)
                prep = planner._prepare(pt.q, pt.hand_force, pt.target, "full")
                res = planner._plan(prep, pt.target, "smooth", prev, rho)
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
    out = _results(planner, bt, kq_plan, statuses, "full")
    if out is None:
        return None
    for i, res in single.items():
        out[i] = res
    return out


def _results(
    planner: Planner, bt: _Batch, kq_plan: np.ndarray, statuses, stiffness_model: str
) -> list[PlanResult] | None:
    """The forward model on the batch at the planned joint stiffnesses [N m/rad], as plans;
    None where a plan comes out unstable (the point-by-point path then reports it)."""
    iv, joint, n = bt.iv, planner.stacked_joint, len(kq_plan)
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
        if np.any(np.isnan(bc)):
            return None
        states = (k_space, lam_min)
    kc = cartesian_stiffness(bc)
    achieved = 1.0 / np.einsum("ni,nij,nj->n", dirs, bc, dirs)
    out = []
    for i in range(n):
        status, message = statuses[i]
        k_space_i = np.diag(kq[i]) + coupling[i] if states is None else states[0][i]
        out.append(
            PlanResult(
                status=status,
                pressure_a=pa[i],
                pressure_b=pb[i],
                joint_torque=torque[i],
                torque_command=bt.tau[i],
                joint_stiffness=kq[i],
                stiffness_min=iv.kq_min[i],
                stiffness_max=iv.kq_max[i],
                cartesian_compliance=bc[i],
                cartesian_stiffness=kc[i],
                position=bt.pos[i],
                directions=dirs[i : i + 1],
                achieved_along=achieved[i : i + 1],
                target_along=k[i : i + 1],
                residual=None,
                infeasible_joints=(),
                message=message,
                iterations=0,
                stiffness_model=stiffness_model,
                along="force",
                joint_space_stiffness=k_space_i,
                min_eigenvalue=float(np.min(kq[i])) if states is None else float(states[1][i]),
                band_force=bt.bands[i],
            )
        )
    return out
