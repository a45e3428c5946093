"""What the planner's tasks share for one arm: its settings, the input checks, the prepared point.

:class:`PlanContext` holds the arm, the limits and planning settings, the QP solvers and the
SQP settings; it checks options and inputs and prepares a :class:`~exoserve.planning.problem.Point`
(the torque command Q = G + J^T F_dev [N m], plus a feedforward torque [N m] where one is given
(the arm's inverse dynamics, :mod:`exoserve.stiffness.inverse_dynamics`), the joint boxes, the
coupling H [N m/rad]).
The planner facade (:class:`exoserve.planning.planner.Planner`) and the batch path
(:mod:`exoserve.planning.batch_planner`) both stand on it.
"""

from __future__ import annotations

import math

import numpy as np

from exoserve.errors import InputError, InvalidTarget, NonFiniteInput, ShapeError, SingularConfiguration
from exoserve.model.config import ControllerConfig, LimitsConfig, PlanningConfig, ValvesConfig, load_config
from exoserve.model.robot import Kinematics, load_stiffness
from exoserve.planning.plans import OBJECTIVES, SINGULAR_DIRECTION, SINGULAR_WEIGHT, ZERO_WEIGHT, Previous
from exoserve.planning.problem import Point
from exoserve.planning.qp import QPSolvers
from exoserve.planning.targets import BandTarget, Target
from exoserve.stiffness.exoskeleton import Arm
from exoserve.stiffness.joint_space import ALONG, STIFFNESS_MODELS


class PlanContext:
    """One arm's planning settings and checks. Not thread-safe (one per thread or process).

    Args:
        arm: the arm (its chain and joints).
        limits: accepted input ranges (hand force, target stiffness); default: the packaged ones.
        planning: planner settings (smooth's pressure weight); default: the packaged ones.
        max_iterations: SQP iteration cap.
        tolerance: SQP stops when the scaled compliances move less than this.
        stiffness_model: the model used when a call does not name one (``full`` or ``joints``).
        valves: the valves' rate limit (``[valves] max_rate`` [kPa/s]); default: the packaged one.
        controller: the frame rate (``[controller] frame_rate`` [Hz]); default: the packaged one.
            With ``valves``, they give one frame's reach of a bundle [kPa]: how far an answer cut
            short moves from a known previous command (:mod:`exoserve.planning.frame_step`).
    """

    def __init__(
        self,
        arm: Arm,
        limits: LimitsConfig | None = None,
        planning: PlanningConfig | None = None,
        max_iterations: int = 60,
        tolerance: float = 1e-9,
        stiffness_model: str = "full",
        valves: ValvesConfig | None = None,
        controller: ControllerConfig | None = None,
    ) -> None:
        if stiffness_model not in STIFFNESS_MODELS:
            raise InputError(f"stiffness_model must be one of {list(STIFFNESS_MODELS)}")
        self.stiffness_model = stiffness_model
        given = (limits, planning, valves, controller)
        cfg = None if all(c is not None for c in given) else load_config()
        self.arm = arm
        self.limits = limits or cfg.limits  # type: ignore[union-attr]
        self.planning = planning or cfg.planning  # type: ignore[union-attr]
        self.joints = arm.joints
        self.h = arm.joints.h
        self.max_rate = (valves or cfg.valves).max_rate  # type: ignore[union-attr]  # kPa/s
        self.frame_seconds = 1.0 / (controller or cfg.controller).frame_rate  # type: ignore[union-attr]  # s
        self.max_iterations = max_iterations
        self.tolerance = tolerance
        self.qp = QPSolvers(self.h)
        self.stacked_joint = arm.joints.stacked()  # the joints on (N, h) arrays (batch plans)

    def margin(self, model: str) -> float:
        """The stability margin [N m/rad] a plan of ``model`` keeps (none in the joints model)."""
        return self.planning.stability_margin if model == "full" else 0.0

    # -- checks -----------------------------------------------------------------------------------
    def check_options(self, objective, stiffness_model, pressure_weight, target) -> None:
        """The objective, the stiffness model, smooth's pressure weight [kPa] and ``along``."""
        if objective not in OBJECTIVES:
            raise InputError(f"objective must be one of {list(OBJECTIVES)}, got {objective!r}")
        if stiffness_model not in STIFFNESS_MODELS:
            raise InputError(
                f"stiffness_model must be one of {list(STIFFNESS_MODELS)}, got {stiffness_model!r}"
            )
        top = self.limits.max_pressure_weight
        if pressure_weight is not None and not (
            np.isfinite(pressure_weight) and 0.0 <= pressure_weight <= top
        ):
            raise InputError(
                f"pressure_weight must lie in [0, {top:g}] kPa (limits in the parameter file), "
                f"got {pressure_weight!r}"
            )
        along = getattr(target, "along", "force")
        if along not in ALONG:
            raise InvalidTarget(f"along must be one of {list(ALONG)}, got {along!r}")
        if along == "motion" and objective == "smooth":
            raise InvalidTarget(
                "along 'motion' is planned with objective min_pressure only; use along 'force' with smooth"
            )

    def rho(self, pressure_weight: float | None) -> float:
        """Smooth's pressure weight [kPa]: the call's, else the parameter file's."""
        return self.planning.smooth_pressure_weight if pressure_weight is None else float(pressure_weight)

    def check_previous(self, previous: Previous) -> None:
        """The previous point's pressures [kPa] within the supply range."""
        self.joints.check_pressures(previous.pressure_a, "previous.pressure_a")
        if previous.pressure_b is not None:
            self.joints.check_pressures(previous.pressure_b, "previous.pressure_b")

    def check_stiffness(self, values: np.ndarray, what: str) -> None:
        """Target stiffnesses [N/m] within the configured range."""
        lo, hi = self.limits.min_target_stiffness, self.limits.max_target_stiffness
        if float(values.min()) < lo or float(values.max()) > hi:
            raise InvalidTarget(
                f"{what} must lie in [{lo:g}, {hi:g}] N/m (limits in the parameter file), got "
                f"{float(values.min()):.6g} .. {float(values.max()):.6g}"
            )

    def check_hand_force(self, hand_force) -> np.ndarray | None:
        """The hand force [N] as an array (or None), within the configured limit."""
        force = _hand_force(hand_force)
        if force is not None:
            magnitude = float(np.abs(force).max())
            if magnitude > self.limits.max_hand_force:
                raise InputError(
                    f"hand_force components must be at most {self.limits.max_hand_force:g} N "
                    f"in magnitude (limits in the parameter file), got {magnitude:.6g} N"
                )
        return force

    def check_torque_feedforward(self, torque) -> np.ndarray | None:
        """A feedforward torque [N m]: one finite number per joint (a torque the muscles cannot
        hold makes the plan ``infeasible``, which says so, like any torque command)."""
        if torque is None:
            return None
        t = np.asarray(torque, dtype=float)
        if t.shape != (self.h,):
            raise ShapeError(
                f"torque_feedforward must have {self.h} entries (N m, one per joint), got {t.shape}"
            )
        if not all(map(math.isfinite, t.tolist())):
            raise NonFiniteInput("torque_feedforward contains NaN or Infinity")
        return t

    # -- preparation ------------------------------------------------------------------------------
    def pose(
        self,
        q,
        hand_force,
        target: Target | None = None,
        stiffness_model: str = "joints",
        torque_feedforward=None,
    ) -> tuple[list[float], Kinematics, np.ndarray, np.ndarray, np.ndarray | None]:
        """Checked angles [rad], kinematics, the torque command Q = G + J^T F_dev (+ the
        ``torque_feedforward`` [N m], one per joint, where given) [N m], the coupling H [N m/rad]
        of ``stiffness_model`` and the band's pull [N] (F_dev = hand_force + band pull)."""
        return self._pose(q, hand_force, target, stiffness_model, torque_feedforward)[:5]

    def _pose(
        self,
        q,
        hand_force,
        target: Target | None,
        stiffness_model: str,
        torque_feedforward,
    ) -> tuple[list[float], Kinematics, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
        """:meth:`pose` and a band's unit direction [-] (None for other targets), computed once."""
        ql = self.joints.check_angles(q)
        feedforward = self.check_torque_feedforward(torque_feedforward)
        force = self.check_hand_force(hand_force)
        full = stiffness_model == "full"
        statics = self.arm.chain.statics(np.array(ql)) if full else None
        kin = statics.kinematics if statics is not None else self.arm.chain.kinematics(np.array(ql))
        band = direction = None
        if isinstance(target, BandTarget):
            band, direction = target.pull_and_direction(kin.position)
        device = band if force is None else (force if band is None else force + band)
        over = device is not None and max(map(abs, device.tolist())) > self.limits.max_hand_force
        if band is not None and over:
            raise InvalidTarget(
                f"the band's pull ({float(np.linalg.norm(band)):.6g} N, plus any hand_force) exceeds "
                f"{self.limits.max_hand_force:g} N per component (limits in the parameter file): "
                "lower the stiffness, raise rest_length or move the anchor closer"
            )
        tau = kin.gravity if device is None else kin.gravity + kin.jacobian.T @ device
        if feedforward is not None:
            tau = tau + feedforward
        if statics is not None:
            h = statics.gravity_stiffness + load_stiffness(kin.jacobian, statics.axes, device)
        else:
            h = np.zeros((self.h, self.h))
        return ql, kin, tau, h, band, direction

    def prepare(
        self,
        q,
        hand_force,
        target: Target | None = None,
        stiffness_model: str = "full",
        torque_feedforward=None,
    ) -> Point:
        """The :class:`~exoserve.planning.problem.Point` at angles q [rad] with ``hand_force`` [N]
        and ``torque_feedforward`` [N m] (added to the torque command; None: quasi-static)."""
        # A band's unit direction [-], once (a zero-length band is an input error here).
        ff = torque_feedforward
        ql, kin, tau, h, band, direction = self._pose(q, hand_force, target, stiffness_model, ff)
        ivs = self.joints.intervals(ql, tau)
        clamp: dict[int, tuple[float, float]] = {}
        s_lo, s_hi = [], []
        for i, (iv, joint) in enumerate(zip(ivs, self.joints.joints, strict=True)):
            if iv.feasible:
                s_lo.append(1.0 / iv.kq_max)
                s_hi.append(1.0 / iv.kq_min)
            else:  # pinned at the pressures closest to holding the torque
                clamp[i] = joint.closest_pressures(iv)
                s = 1.0 / joint.stiffness(ql[i], *clamp[i])
                s_lo.append(s)
                s_hi.append(s)
        return Point(
            q=ql,
            position=kin.position,
            jacobian=kin.jacobian,
            tau=tau,
            intervals=ivs,
            clamp=clamp,
            s_lo=s_lo,
            s_hi=s_hi,
            coupling=h,
            model=stiffness_model,
            band_force=band,
            band_direction=direction,
        )

    @staticmethod
    def weights_along(p: Point, c: np.ndarray) -> list[float]:
        """w_i = (j_i . c)^2 [m^2/rad^2] for one unit direction c, negligible ones zeroed.

        Raises:
            SingularConfiguration: the hand cannot move along c."""
        w = ((c @ p.jacobian) ** 2).tolist()
        wmax = max(w)
        if not wmax > (SINGULAR_WEIGHT * float(np.abs(p.jacobian).max())) ** 2:
            raise SingularConfiguration(SINGULAR_DIRECTION)
        return [0.0 if wi < ZERO_WEIGHT * wmax else wi for wi in w]


def _hand_force(force) -> np.ndarray | None:
    if force is None:
        return None
    f = np.asarray(force, dtype=float)
    if f.shape != (3,):
        raise ShapeError(f"hand_force must be a 3-vector, got shape {f.shape}")
    if not np.all(np.isfinite(f)):
        raise NonFiniteInput("hand_force contains NaN or Infinity")
    return f
