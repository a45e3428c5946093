"""What a plan is: its result, the previous point, a trajectory point, statuses and tolerances.

Units: pressures in kPa, torques in N m, joint stiffness in N m/rad, Cartesian stiffness in N/m,
compliance in m/N, positions in metres; vectors and matrices in the robot base frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from exoserve.planning.targets import Target

OBJECTIVES = ("min_pressure", "smooth")
STATUSES = (
    "ok",
    "saturated_low",
    "saturated_high",
    "infeasible",
    "approximate",
    "unstable",
    "timed_out",
    "rate_limited",
)
STATUS_MEANINGS = {
    "ok": "the target is met (direction/band: to 1e-9 relative; matrix: compliance error <= 1e-6)",
    "saturated_low": "the target is softer than the softest stable plan: the softest is returned",
    "saturated_high": "the target is stiffer than the stiffest plan: the stiffest is returned",
    "infeasible": "some joint cannot hold its torque command at any pressure: closest pressures",
    "approximate": "the target is matched only approximately: a matrix target in the least-squares "
    "sense (see residual and the principal stiffnesses), or a solver stopped before its tolerance "
    "(see message)",
    "unstable": "no pressures give a stable equilibrium (K = diag(Kq) + H is not positive definite)",
    "timed_out": "planning stopped at its deadline (plan_deadline_ms, or the request's deadline_ms), "
    "whatever happened before (a clamped joint, a rate limit): where the previous command is known "
    "(previous, the stream's last answer on the arm, a trajectory's point before, t), no bundle moves "
    "further from it than the valves go in one frame (valve_max_rate times the time since t, else one "
    "frame at the controller's frame_rate), toward the best stable plan found so far, else toward "
    "the least-pressure plan that holds the torque command; with none known, always that least-pressure "
    "plan (each joint at its softest, stiffened only as far as stability with the margin needs), "
    "never the stiffest plan; the stiffness reported is the one these pressures give, "
    "torque_command - joint_torque the torque left unbalanced (see message)",
    "rate_limited": "the target's plan needs more pressure change than the valves can make by the "
    "next frame (the message's t): the reachable plan closest to the target; the stiffness "
    "reported is the one it achieves, torque_command - joint_torque is the torque left "
    "unbalanced (see message)",
}

# Relative tolerance under which a target on the edge of the reachable range counts as reached.
EDGE_TOLERANCE = 1e-9
# A joint whose weight along a direction is below this fraction of the largest is ignored.
ZERO_WEIGHT = 1e-12
# Relative Frobenius compliance error under which a matrix target counts as reached.
MATRIX_TOLERANCE = 1e-6
# A direction c whose largest joint weight |j_i . c| [m/rad] is at most this fraction of the
# Jacobian's largest entry is one the hand cannot move along: its stiffness there would exceed
# any target by a factor ~1e24 (and its compliance underflows in double precision).
SINGULAR_WEIGHT = 1e-12
SINGULAR_DIRECTION = (
    "the arm cannot move the hand along the target direction at this configuration (the "
    "stiffness along it is unbounded); choose another direction or move the elbow"
)


class PlanResult(NamedTuple):
    """One planned point (robot frame). Build it with keywords.

    Attributes:
        status: one of :data:`STATUSES` (see :data:`STATUS_MEANINGS`).
        pressure_a, pressure_b: (4,) bundle pressures [kPa].
        joint_torque: (4,) torque the pressures produce [N m] (= torque_command unless infeasible).
        torque_command: (4,) Q = G + J^T F_dev [N m], F_dev = hand_force + band_force.
        joint_stiffness: (4,) Kq at the pressures [N m/rad].
        stiffness_min, stiffness_max: (4,) each joint's reachable Kq interval [N m/rad].
        cartesian_compliance, cartesian_stiffness: (3, 3) Bc [m/N] and Kc [N/m] of the chosen
            stiffness model; None when the equilibrium is unstable.
        position: (3,) hand position [m].
        directions: (n, 3) unit directions of a direction-like target, else None.
        achieved_along, target_along: (n,) stiffness along those directions [N/m], else None.
        residual: relative Frobenius compliance error for a matrix target, else None.
        infeasible_joints: names of the joints that cannot hold their torque.
        message: a sentence explaining a status other than ``ok``.
        iterations: solver iterations (0 for a closed form).
        stiffness_model: ``full`` or ``joints``.
        along: ``force`` or ``motion``: how ``achieved_along`` is measured.
        joint_space_stiffness: (4, 4) K = diag(Kq) + H [N m/rad].
        min_eigenvalue: smallest eigenvalue of K [N m/rad] (> 0: stable).
        band_force: (3,) the band's pull F = k max(0, l - rest_length) (N - X)/l [N], or None.
        principal_stiffness, target_principal_stiffness: (3,) ascending [N/m], matrix targets.
        uncapped_status: for a ``rate_limited`` plan, the status the target's plan had before
            the valves' cap (e.g. ``saturated_high``: out of the supply's reach as well); else
            None.
    """

    status: str
    pressure_a: np.ndarray
    pressure_b: np.ndarray
    joint_torque: np.ndarray
    torque_command: np.ndarray
    joint_stiffness: np.ndarray
    stiffness_min: np.ndarray
    stiffness_max: np.ndarray
    cartesian_compliance: np.ndarray | None
    cartesian_stiffness: np.ndarray | None
    position: np.ndarray
    directions: np.ndarray | None
    achieved_along: np.ndarray | None
    target_along: np.ndarray | None
    residual: float | None
    infeasible_joints: tuple[str, ...]
    message: str
    iterations: int
    stiffness_model: str = "full"
    along: str = "force"
    joint_space_stiffness: np.ndarray | None = None
    min_eigenvalue: float | None = None
    band_force: np.ndarray | None = None
    principal_stiffness: np.ndarray | None = None
    target_principal_stiffness: np.ndarray | None = None
    uncapped_status: str | None = None


@dataclass(frozen=True)
class Previous:
    """The previous point's pressures [kPa], for ``smooth`` (pressure_b optional)."""

    pressure_a: np.ndarray
    pressure_b: np.ndarray | None = None


@dataclass(frozen=True)
class TrajectoryPoint:
    """One point of a trajectory: angles q [rad], a target, an optional hand force [N]."""

    q: np.ndarray
    target: Target
    hand_force: np.ndarray | None = None


def direction_status(high: bool, low: bool, k: float, k_max: float, k_min: float) -> tuple[str, str]:
    """Status and message of a direction/band target of ``k`` [N/m] against the reachable
    [k_min, k_max] [N/m]."""
    if high:
        return "saturated_high", f"target {k:.6g} N/m is above the most this pose reaches, {k_max:.6g} N/m"
    if low:
        return "saturated_low", f"target {k:.6g} N/m is below the least this pose reaches, {k_min:.6g} N/m"
    return "ok", ""
