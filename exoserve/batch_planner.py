"""``min_pressure`` plans of direction/band targets at many points at once (trajectories).

The same equations as the single-point path of :class:`exoserve.planner.Planner`: the joint
algebra evaluated element-wise on (N, h) arrays by the arm's stacked joint
(:meth:`exoserve.joint.AntagonisticJoints.stacked`), the exact closed form
(:mod:`exoserve.least_pressure`) per point, the forward model on the whole batch.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from exoserve.compliance import cartesian_compliance, cartesian_stiffness
from exoserve.errors import InputError, SingularConfiguration
from exoserve.least_pressure import least_inverse_sum
from exoserve.plans import (
    EDGE_TOLERANCE,
    SINGULAR_DIRECTION,
    ZERO_WEIGHT,
    PlanResult,
    TrajectoryPoint,
    direction_status,
)
from exoserve.targets import DirectionTarget

if TYPE_CHECKING:
    from exoserve.planner import Planner


def plan_directions_batch(planner: Planner, points: Sequence[TrajectoryPoint]) -> list[PlanResult] | None:
    """``min_pressure`` for N direction/band points: the joint algebra element-wise on
    (N, h) arrays (the stacked joint), the closed form per point, the forward model on the
    batch. The same equations as :meth:`_plan`; None if a point cannot hold its torque
    (the point-by-point path then reports it)."""
    n, h = len(points), planner.h
    q, pos, jac, tau = np.empty((n, h)), np.empty((n, 3)), np.empty((n, 3, h)), np.empty((n, h))
    dirs, k = np.empty((n, 3)), np.empty(n)
    for i, pt in enumerate(points):
        try:
            planner.check_target(pt.target)
            ql, kin, t = planner.pose(pt.q, pt.hand_force)
            target = pt.target
            dirs[i] = (
                target.direction
                if isinstance(target, DirectionTarget)
                else target.direction_from(kin.position)
            )
        except InputError as exc:
            exc.args = (f"point {i}: {exc}",)
            raise
        q[i], pos[i], jac[i], tau[i], k[i] = ql, kin.position, kin.jacobian, t, target.stiffness
    joint = planner.stacked_joint
    iv = joint.interval(q, tau)
    if not np.all(iv.feasible):
        return None
    w = np.einsum("nk,nkh->nh", dirs, jac) ** 2
    wmax = w.max(axis=1)
    if np.any(wmax <= 0.0):
        raise SingularConfiguration(f"point {int(np.argmin(wmax))}: {SINGULAR_DIRECTION}")
    w = np.where(w < ZERO_WEIGHT * wmax[:, None], 0.0, w)
    s_lo, s_hi = 1.0 / iv.kq_max, 1.0 / iv.kq_min
    b = 1.0 / k
    b_min, b_max = (w * s_lo).sum(axis=1), (w * s_hi).sum(axis=1)
    high = b < b_min * (1.0 - EDGE_TOLERANCE)
    low = b > b_max * (1.0 + EDGE_TOLERANCE)
    s = np.where(high[:, None] & (w > 0.0), s_lo, s_hi)
    beta = iv.total_pressure_slope()
    for i in np.flatnonzero(~(high | low)):
        bi = min(max(float(b[i]), float(b_min[i])), float(b_max[i]))
        s[i] = least_inverse_sum(beta[i].tolist(), w[i].tolist(), bi, s_lo[i].tolist(), s_hi[i].tolist())
    pa, pb = iv.pressures_for_stiffness(1.0 / s)
    pmin, pmax = planner.joints.p_min, planner.joints.p_max
    pa, pb = np.clip(pa, pmin, pmax), np.clip(pb, pmin, pmax)
    torque, kq = joint.torque_and_stiffness(q, pa, pb)  # the forward model, recomputed
    bc = cartesian_compliance(jac, 1.0 / kq)
    kc = cartesian_stiffness(bc)
    achieved = 1.0 / np.einsum("ni,nij,nj->n", dirs, bc, dirs)
    out = []
    for i in range(n):
        status, message = direction_status(
            bool(high[i]), bool(low[i]), float(k[i]), float(1.0 / b_min[i]), float(1.0 / b_max[i])
        )
        out.append(
            PlanResult(
                status,
                pa[i],
                pb[i],
                torque[i],
                tau[i],
                kq[i],
                iv.kq_min[i],
                iv.kq_max[i],
                bc[i],
                kc[i],
                pos[i],
                dirs[i : i + 1],
                achieved[i : i + 1],
                k[i : i + 1],
                None,
                (),
                message,
                0,
            )
        )
    return out
