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

from exoserve.along_direction import least_pressure
from exoserve.compliance import cartesian_compliance, cartesian_stiffness
from exoserve.errors import InputError, SingularConfiguration
from exoserve.joint_space import compliances_along, joint_space_states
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


def plan_directions_batch(
    planner: Planner, points: Sequence[TrajectoryPoint], stiffness_model: str = "full"
) -> list[PlanResult] | None:
    """``min_pressure`` for N direction/band points: the joint algebra element-wise on
    (N, h) arrays (the stacked joint), the closed form (joints) or the exact active set (full)
    per point, the forward model on the batch. The same equations as the single-point path;
    None if a point cannot hold its torque or is unstable (the point-by-point path then
    reports it)."""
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
            dirs[i] = (
                target.direction
                if isinstance(target, DirectionTarget)
                else target.direction_from(kin.position)
            )
        except InputError as exc:
            exc.args = (f"point {i}: {exc}",)
            raise
        q[i], pos[i], jac[i], tau[i], k[i] = ql, kin.position, kin.jacobian, t, target.stiffness
        coupling[i] = hh
        bands.append(band)
    joint = planner.stacked_joint
    iv = joint.interval(q, tau)
    if not np.all(iv.feasible):
        return None
    wj = np.einsum("nk,nkh->nh", dirs, jac)
    w = wj**2
    wmax = w.max(axis=1)
    if np.any(wmax <= 0.0):
        raise SingularConfiguration(f"point {int(np.argmin(wmax))}: {SINGULAR_DIRECTION}")
    w = np.where(w < ZERO_WEIGHT * wmax[:, None], 0.0, w)
    s_lo, s_hi = 1.0 / iv.kq_max, 1.0 / iv.kq_min
    beta = iv.total_pressure_slope()
    b = 1.0 / k
    if stiffness_model == "joints":
        b_min, b_max = (w * s_lo).sum(axis=1), (w * s_hi).sum(axis=1)
        high = b < b_min * (1.0 - EDGE_TOLERANCE)
        low = b > b_max * (1.0 + EDGE_TOLERANCE)
        s = np.where(high[:, None] & (w > 0.0), s_lo, s_hi)
        for i in np.flatnonzero(~(high | low)):
            bi = min(max(float(b[i]), float(b_min[i])), float(b_max[i]))
            s[i] = least_inverse_sum(beta[i].tolist(), w[i].tolist(), bi, s_lo[i].tolist(), s_hi[i].tolist())
        kq_plan = 1.0 / s
    else:
        kq_plan = np.empty((n, h))
        margin = planner.planning.stability_margin
        # The reachable range of every point in two batched solves (docs/model.md §6b).
        b_min = compliances_along(iv.kq_max, coupling, wj)  # +inf: unstable even at the stiffest
        b_max = compliances_along(iv.kq_min, coupling, wj)
        if np.any(b_min == np.inf):  # the point-by-point path says which point and why
            return None
        high = b < b_min * (1.0 - EDGE_TOLERANCE)
        low = b > b_max * (1.0 + EDGE_TOLERANCE)
        kq_plan = np.where(high[:, None], iv.kq_max, iv.kq_min)
        for i in np.flatnonzero(~(high | low)):
            sol = least_pressure(beta[i], wj[i], coupling[i], float(b[i]), iv.kq_min[i], iv.kq_max[i], margin)
            if not sol.converged:
                return None
            kq_plan[i] = sol.d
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
        status, message = direction_status(
            bool(high[i]), bool(low[i]), float(k[i]), float(1.0 / b_min[i]), float(1.0 / b_max[i])
        )
        k_space_i = np.diag(kq[i]) + coupling[i] if states is None else states[0][i]
        out.append(
            PlanResult(
                status=status,
                pressure_a=pa[i],
                pressure_b=pb[i],
                joint_torque=torque[i],
                torque_command=tau[i],
                joint_stiffness=kq[i],
                stiffness_min=iv.kq_min[i],
                stiffness_max=iv.kq_max[i],
                cartesian_compliance=bc[i],
                cartesian_stiffness=kc[i],
                position=pos[i],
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
                band_force=bands[i],
            )
        )
    return out
