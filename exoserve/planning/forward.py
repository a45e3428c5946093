"""From a task's solution to a plan: pressures by the joint controller, then the forward model.

Every reported torque and stiffness is recomputed from the pressures (docs/model.md §6).
A plan stopped before it finished (status ``timed_out``) keeps that status whatever its
pressures are: a joint that cannot hold its torque, or pressures that are not stable, are said
in its message (:mod:`exoserve.planning.frame_step` builds those answers).
Units: kPa, N m, N m/rad, N/m, m/N; the robot base frame.
"""

from __future__ import annotations

import numpy as np

from exoserve.planning.context import PlanContext
from exoserve.planning.plans import PlanResult
from exoserve.planning.problem import UNSTABLE, Point, Solution
from exoserve.planning.targets import MatrixTarget, Target
from exoserve.planning.tasks import task_for
from exoserve.stiffness.compliance import cartesian_compliance, cartesian_stiffness, ellipsoid_from_compliance
from exoserve.stiffness.joint_space import JointSpaceState, joint_space_state

TIMED_OUT = "timed_out"


def finish(
    ctx: PlanContext,
    p: Point,
    solution: Solution,
    target: Target,
    short_of: str = "even at the pressure limits",
) -> PlanResult:
    """The plan of ``solution`` (joint compliances [rad/(N m)]) at the prepared point.

    A joint pinned at the pressures closest to holding its torque makes the status
    ``infeasible`` (``short_of``: where those pressures lie, for the message), and pressures
    with no stable equilibrium ``unstable``, except for a ``timed_out`` solution: that status
    stays and the message says both."""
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
    elif status == TIMED_OUT:
        message += "; these pressures give no stable equilibrium (stable: false)"
    elif status != "unstable":
        status, message = "unstable", UNSTABLE
    if is_matrix:
        target_principal = np.linalg.eigvalsh(target.stiffness)  # type: ignore[union-attr]
    names: tuple[str, ...] = ()
    if p.clamp:
        bad = sorted(p.clamp)
        names = tuple(joints.names[i] for i in bad)
        short = np.abs(p.tau - torque_arr)[bad]
        held = (
            f"the muscles cannot hold the torque command at {list(names)}: short by "
            f"{np.round(short, 4).tolist()} N m {short_of}; those joints "
            "get the pressures closest to holding it"
        )
        if status == TIMED_OUT:  # a plan cut short stays timed_out, and says this too
            message = f"{message}; {held}"
        else:
            status, message = "infeasible", held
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
