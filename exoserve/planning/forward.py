"""From a task's solution to a plan: pressures by the joint controller, then the forward model.

Every reported torque and stiffness is recomputed from the pressures (docs/model.md §6);
:func:`timed_out` is the honest answer of a plan stopped at its deadline.
Units: kPa, N m, N m/rad, N/m, m/N; the robot base frame.
"""

from __future__ import annotations

import numpy as np

from exoserve import deadline
from exoserve.planning.context import PlanContext
from exoserve.planning.plans import PlanResult
from exoserve.planning.problem import UNSTABLE, Point, Solution
from exoserve.planning.targets import MatrixTarget, Target
from exoserve.planning.tasks import task_for
from exoserve.stiffness.compliance import cartesian_compliance, cartesian_stiffness, ellipsoid_from_compliance
from exoserve.stiffness.joint_space import JointSpaceState, is_stable, joint_space_state


def finish(ctx: PlanContext, p: Point, solution: Solution, target: Target) -> PlanResult:
    """The plan of ``solution`` (joint compliances [rad/(N m)]) at the prepared point."""
    dirs, k_target = task_for(target).directions(p, target)
    along = getattr(target, "along", "force")
    status, message = solution.status, solution.message
    joints = ctx.joints
    pmin, pmax = joints.p_min, joints.p_max
    pa, pb, torque, kq, kq_lo, kq_hi = [], [], [], [], [], []
    for i, (joint, iv, si) in enumerate(zip(joints.joints, p.intervals, solution.s, strict=True)):
        if i in p.clamp:
            a, b = p.clamp[i]
        else:  # the antagonist's pressure for Kq = 1/s, the agonist's by the controller
            p_ant = (1.0 / si - iv.kq0) / iv.sigma
            p_ag = iv.u + iv.v * p_ant
            a, b = (p_ant, p_ag) if iv.antagonist_is_a else (p_ag, p_ant)
        a = pmin if a < pmin else pmax if a > pmax else a
        b = pmin if b < pmin else pmax if b > pmax else b
        pa.append(a)
        pb.append(b)
        tq, kk = joint.torque_and_stiffness(p.q[i], a, b)  # the forward model, recomputed
        torque.append(tq)
        kq.append(kk)
        kq_lo.append(iv.kq_min)
        kq_hi.append(iv.kq_max)
    kq_arr = np.array(kq)
    torque_arr = np.array(torque)
    if p.model == "joints":  # K = diag(Kq): always stable, Bc = J diag(1/Kq) J^T
        state = JointSpaceState(
            np.diag(kq_arr), float(kq_arr.min()), True, cartesian_compliance(p.jacobian, 1.0 / kq_arr)
        )
    else:
        state = joint_space_state(p.jacobian, kq_arr, p.coupling)
    bc = state.compliance
    kc = achieved = principal = target_principal = None
    is_matrix = isinstance(target, MatrixTarget)
    if bc is not None:
        kc = cartesian_stiffness(bc)
        if dirs is not None:
            if along == "motion":
                achieved = np.sum((dirs @ kc) * dirs, axis=1)
            elif len(dirs) == 1:
                achieved = np.array([1.0 / float(dirs[0] @ bc @ dirs[0])])
            else:
                achieved = 1.0 / np.sum((dirs @ bc) * dirs, axis=1)
        if is_matrix:
            principal = ellipsoid_from_compliance(bc).stiffness
    elif status != "unstable":
        status, message = "unstable", UNSTABLE
    if is_matrix:
        target_principal = np.linalg.eigvalsh(target.stiffness)  # type: ignore[union-attr]
    names: tuple[str, ...] = ()
    if p.clamp:
        bad = sorted(p.clamp)
        names = tuple(joints.names[i] for i in bad)
        short = np.abs(p.tau - torque_arr)[bad]
        status = "infeasible"
        message = (
            f"the muscles cannot hold the torque command at {list(names)}: short by "
            f"{np.round(short, 4).tolist()} N m even at the pressure limits; those joints "
            "get the pressures closest to holding it"
        )
    return PlanResult(
        status=status,
        pressure_a=np.array(pa),
        pressure_b=np.array(pb),
        joint_torque=torque_arr,
        torque_command=p.tau,
        joint_stiffness=kq_arr,
        stiffness_min=np.array(kq_lo),
        stiffness_max=np.array(kq_hi),
        cartesian_compliance=bc,
        cartesian_stiffness=kc,
        position=p.position,
        directions=dirs,
        achieved_along=achieved,
        target_along=k_target,
        residual=solution.residual,
        infeasible_joints=names,
        message=message,
        iterations=solution.iterations,
        stiffness_model=p.model,
        along=along,
        joint_space_stiffness=state.stiffness,
        min_eigenvalue=state.min_eigenvalue,
        band_force=p.band_force,
        principal_stiffness=principal,
        target_principal_stiffness=target_principal,
    )


def timed_out(ctx: PlanContext, p: Point, best: np.ndarray | None, target: Target) -> PlanResult:
    """The answer of a plan stopped at its deadline: the solver's last iterate [N m/rad] where
    it is stable (with the margin, in the full model, for tasks whose answers keep it), else
    the stiffest plan; pressures from the joint controller, so the torque command is held;
    every stiffness reported is the one these pressures give. Never ``ok``: status
    ``timed_out`` (``unstable`` where no plan is stable)."""
    task = task_for(target)
    lo, hi, h = p.d_lo, p.d_hi, p.coupling
    margin = ctx.margin(p.model)
    what = "the solver's last stable iterate"
    if best is None or not np.all(np.isfinite(best)):
        d = hi
    else:
        d = np.minimum(np.maximum(best, lo), hi)
    # The matrix solver keeps its iterates stable without the margin (as its answers);
    # the others' answers keep the margin, and so must this one.
    if not task.keeps_margin_when_stopped:
        margin = 0.0
    if d is hi or not (p.model == "joints" or is_stable(d, h, margin)):
        d, what = hi, "the stiffest plan"
    status = "timed_out"
    ms = deadline.current().seconds * 1e3
    message = (
        f"planning stopped at its deadline ({ms:.4g} ms) before the target was met: these "
        f"pressures are {what}, holding the torque command; the stiffness reported is the "
        "one they give (a longer deadline_ms, up to the service's plan_deadline_ms, may reach "
        "the target)"
    )
    if p.model == "full" and not is_stable(hi, h):
        status, message = "unstable", UNSTABLE
    res = finish(ctx, p, Solution.of_stiffness(d, status, message), target)
    if isinstance(target, MatrixTarget) and res.cartesian_compliance is not None:
        b_t = target.compliance
        residual = float(np.linalg.norm(res.cartesian_compliance - b_t) / np.linalg.norm(b_t))
        res = res._replace(residual=residual)
    return res
