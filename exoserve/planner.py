r"""Natural-stiffness planner: muscle pressures from a target stiffness (model.md §6, eqs. 46-52).

For one arm at q holding the torque command :math:`Q = G(q) + J^T F_{hand}`, each joint's
stiffness :math:`K_{q,i}` ranges over an interval fixed by the pressure limits
(:meth:`~exoserve.joint.AntagonisticJoints.interval`). The planner works in the joint
compliances :math:`s_i = 1/K_{q,i}`, in which the Cartesian compliance is linear,
:math:`B_c(s) = \sum_i s_i\, j_i j_i^T` (:math:`j_i` the i-th column of J), and the pressure
bounds are a box :math:`s_i \in [1/K_{q,max,i},\ 1/K_{q,min,i}]`. Internally
:math:`x = s / s_{max}`, so the box is :math:`[K_{q,min}/K_{q,max}, 1]`.

**Primary target**, met first (lexicographic):

* ``direction`` / ``band``: :math:`\sum_i (j_i^T c)^2 s_i = 1/k` (stiffness k along unit c,
  eq. 55); a k outside the reachable range is clipped to the nearest end, status
  ``saturated_low`` / ``saturated_high`` (the paper's cases a and c);
* ``matrix``: :math:`\min_s \lVert B_c(s) - K_t^{-1} \rVert_F^2` over the box, a convex QP;
* ``min_stiffness``: :math:`\sum_i (j_i^T c_j)^2 s_i \le 1/k_j` for each j; a bound that even
  the stiffest joints cannot meet is relaxed to what they reach (``saturated_high``).

**Secondary objective**, over the primary optima:

* ``min_pressure`` (default): least total pressure :math:`\sum_i (p_{a,i} + p_{b,i})` [kPa].
  At fixed (q, Q) both pressures of a joint are affine in :math:`K_{q,i} = 1/s_i`, so the
  objective is :math:`\sum_i \beta_i / s_i` + const, convex;
* ``smooth``: least squared pressure change from ``previous``,
  :math:`\sum_{bundles} (p - p_{prev})^2` [kPa^2] (without ``previous``: min_pressure).

``direction``/``band`` with ``min_pressure`` (the hot path) is solved exactly by its KKT
conditions in closed form (:mod:`exoserve.least_pressure`). Every other case is solved by SQP
with proxsuite (:mod:`exoserve.qp`): each step a convex QP in s. ``smooth`` may be non-convex
where a joint must soften a lot; there a second start (the least-pressure point) is tried and the
better optimum kept. Pressures are then recovered in closed form from s (joint controller Φ),
and every reported torque and stiffness is recomputed from those pressures by the forward model.

``infeasible``: where no pressure holds a joint's torque, that joint gets the pressures
closest to holding it (agonist at the limit that helps), the others are planned as usual.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from exoserve.batch_planner import plan_directions_batch
from exoserve.compliance import cartesian_compliance, cartesian_stiffness, torque_command
from exoserve.config import LimitsConfig, load_config
from exoserve.errors import (
    InputError,
    InvalidTarget,
    NonFiniteInput,
    ShapeError,
    SingularConfiguration,
)
from exoserve.exoskeleton import Arm
from exoserve.joint import JointInterval
from exoserve.least_pressure import least_inverse_sum
from exoserve.plans import (
    EDGE_TOLERANCE,
    MATRIX_TOLERANCE,
    OBJECTIVES,
    SINGULAR_DIRECTION,
    STATUSES,
    ZERO_WEIGHT,
    PlanResult,
    Previous,
    TrajectoryPoint,
    direction_status,
)
from exoserve.qp import InverseSum, Objective, QPSolvers, SquaredResiduals
from exoserve.robot import Kinematics
from exoserve.targets import BandTarget, DirectionTarget, MatrixTarget, MinStiffnessTarget, Target

__all__ = ["OBJECTIVES", "STATUSES", "PlanResult", "Planner", "Previous", "TrajectoryPoint"]

_DIRECTIONAL = (DirectionTarget, BandTarget)
_TRIU = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))
_TRIU_W = np.array([1.0, 1.0, 1.0, np.sqrt(2.0), np.sqrt(2.0), np.sqrt(2.0)])


@dataclass
class _Point:
    """What every solve needs at one point: angles, kinematics, torque command, joint boxes."""

    q: list[float]
    position: np.ndarray
    jacobian: np.ndarray
    tau: np.ndarray
    intervals: list[JointInterval]
    clamp: dict[int, tuple[float, float]]  # infeasible joint -> its closest pressures
    s_lo: list[float]  # joint compliance box [rad/(N m)]
    s_hi: list[float]


class Planner:
    """Plans pressures for one arm. Build once; not thread-safe (one per thread or process).

    Args:
        arm: the arm (its chain and joints).
        limits: accepted input ranges (hand force, target stiffness); default: the packaged ones.
        max_iterations: SQP iteration cap.
        tolerance: SQP stops when the scaled compliances move less than this.
    """

    def __init__(
        self,
        arm: Arm,
        limits: LimitsConfig | None = None,
        max_iterations: int = 60,
        tolerance: float = 1e-9,
    ) -> None:
        self.arm = arm
        self.limits = limits or load_config().limits
        self.joints = arm.joints
        self.h = arm.joints.h
        self.max_iterations = max_iterations
        self.tolerance = tolerance
        self._qp = QPSolvers(self.h)
        self.stacked_joint = arm.joints.stacked()  # the joints on (N, h) arrays (batch plans)

    # -- public ---------------------------------------------------------------------------------
    def plan(
        self,
        q: np.ndarray,
        target: Target,
        hand_force: np.ndarray | None = None,
        objective: str = "min_pressure",
        previous: Previous | None = None,
    ) -> PlanResult:
        """Plan pressures at joint angles q [rad] for ``target`` (robot frame).

        Args:
            q: (4,) joint angles within their actuation ranges [rad].
            target: a :mod:`exoserve.targets` target.
            hand_force: (3,) force the device applies to the hand [N]; default zero.
            objective: ``min_pressure`` or ``smooth``.
            previous: the previous point's pressures [kPa], for ``smooth``.

        Raises:
            InputError and its children, before any solve.
        """
        if objective not in OBJECTIVES:
            raise InputError(f"objective must be one of {list(OBJECTIVES)}, got {objective!r}")
        if previous is not None:
            self._check_previous(previous)
        self.check_target(target)
        return self._plan(self._prepare(q, hand_force), target, objective, previous)

    def plan_trajectory(
        self,
        points: Sequence[TrajectoryPoint],
        objective: str = "min_pressure",
        previous: Previous | None = None,
    ) -> list[PlanResult]:
        """Plan points in order. With ``smooth`` each point is planned relative to the one before
        (the first relative to ``previous``, if given). Every point is checked before any solve;
        an error names the point's index."""
        if objective not in OBJECTIVES:
            raise InputError(f"objective must be one of {list(OBJECTIVES)}, got {objective!r}")
        if previous is not None:
            self._check_previous(previous)
        if (
            objective == "min_pressure"
            and len(points) > 1
            and all(isinstance(pt.target, _DIRECTIONAL) for pt in points)
        ):
            batch = plan_directions_batch(self, points)
            if batch is not None:
                return batch
        prepared = []
        for i, pt in enumerate(points):
            try:
                self.check_target(pt.target)
                prepared.append(self._prepare(pt.q, pt.hand_force))
                if isinstance(pt.target, BandTarget):
                    pt.target.direction_from(prepared[-1].position)
            except InputError as exc:
                exc.args = (f"point {i}: {exc}",)
                raise
        out: list[PlanResult] = []
        for pt, prep in zip(points, prepared, strict=True):
            res = self._plan(prep, pt.target, objective, previous)
            out.append(res)
            if objective == "smooth":
                previous = Previous(res.pressure_a, res.pressure_b)
        return out

    # -- preparation ----------------------------------------------------------------------------
    def _check_previous(self, previous: Previous) -> None:
        self.joints.check_pressures(previous.pressure_a, "previous.pressure_a")
        if previous.pressure_b is not None:
            self.joints.check_pressures(previous.pressure_b, "previous.pressure_b")

    def check_target(self, target: Target) -> None:
        """Target stiffness within the configured range [N/m]."""
        lo, hi = self.limits.min_target_stiffness, self.limits.max_target_stiffness
        if isinstance(target, MatrixTarget):
            values = np.linalg.eigvalsh(target.stiffness)
            what = "target stiffness matrix eigenvalues"
        else:
            values = np.atleast_1d(target.stiffness)
            what = "target.stiffness"
        if float(values.min()) < lo or float(values.max()) > hi:
            raise InvalidTarget(
                f"{what} must lie in [{lo:g}, {hi:g}] N/m (limits in the parameter file), got "
                f"{float(values.min()):.6g} .. {float(values.max()):.6g}"
            )

    def pose(self, q, hand_force) -> tuple[list[float], Kinematics, np.ndarray]:
        """Checked angles [rad], kinematics, and the torque command Q = G + J^T F [N m]."""
        ql = self.joints.check_angles(q)
        force = _hand_force(hand_force)
        if force is not None:
            magnitude = float(np.abs(force).max())
            if magnitude > self.limits.max_hand_force:
                raise InputError(
                    f"hand_force components must be at most {self.limits.max_hand_force:g} N "
                    f"in magnitude (limits in the parameter file), got {magnitude:.6g} N"
                )
        kin = self.arm.chain.kinematics(np.array(ql))
        return ql, kin, torque_command(kin.gravity, kin.jacobian, force)

    def _prepare(self, q, hand_force) -> _Point:
        ql, kin, tau = self.pose(q, hand_force)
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
        return _Point(ql, kin.position, kin.jacobian, tau, ivs, clamp, s_lo, s_hi)

    def _weights_along(self, p: _Point, c: np.ndarray) -> list[float]:
        """w_i = (j_i . c)^2 [m^2/rad^2] for one unit direction c (see :meth:`_weights`)."""
        w = ((c @ p.jacobian) ** 2).tolist()
        wmax = max(w)
        if not wmax > 0.0:
            raise SingularConfiguration(SINGULAR_DIRECTION)
        return [0.0 if wi < ZERO_WEIGHT * wmax else wi for wi in w]

    def _weights(self, p: _Point, dirs: np.ndarray) -> np.ndarray:
        """(n, h): w_ji = (j_i . c_j)^2 [m^2/rad^2], compliance along c_j per unit s_i."""
        w = (dirs @ p.jacobian) ** 2
        wmax = w.max(axis=1)
        if np.any(wmax <= 0.0):
            raise SingularConfiguration(SINGULAR_DIRECTION)
        return np.where(w < ZERO_WEIGHT * wmax[:, None], 0.0, w)

    # -- solving ----------------------------------------------------------------------------------
    def _plan(self, p: _Point, target: Target, objective: str, previous: Previous | None) -> PlanResult:
        smooth = objective == "smooth" and previous is not None
        residual = None
        iters = 0
        if isinstance(target, _DIRECTIONAL):
            c = target.direction if isinstance(target, DirectionTarget) else target.direction_from(p.position)
            dirs = c[None, :]
            k_target = np.array([target.stiffness])
            s, status, message, iters = self._solve_direction(p, dirs, target.stiffness, smooth, previous)
        elif isinstance(target, MinStiffnessTarget):
            dirs, k_target = target.directions, target.stiffness
            s, status, message, iters = self._solve_lower_bounds(
                p, target, self._objective(p, previous if smooth else None)
            )
        elif isinstance(target, MatrixTarget):
            dirs = k_target = None
            s, status, message, iters, residual = self._solve_matrix(
                p, target, self._objective(p, previous if smooth else None)
            )
        else:  # pragma: no cover - guarded by the type
            raise InputError(f"unknown target type {type(target).__name__}")
        return self._finish(p, s, dirs, k_target, status, message, residual, iters)

    def _solve_direction(self, p: _Point, dirs, k: float, smooth: bool, previous):
        w = self._weights_along(p, dirs[0])
        b = 1.0 / k  # target compliance along c [m/N]
        b_min = sum(wi * si for wi, si in zip(w, p.s_lo, strict=True))
        b_max = sum(wi * si for wi, si in zip(w, p.s_hi, strict=True))
        high, low = b < b_min * (1.0 - EDGE_TOLERANCE), b > b_max * (1.0 + EDGE_TOLERANCE)
        status, message = direction_status(high, low, k, 1.0 / b_min, 1.0 / b_max)
        if high:  # the joints acting along c pinned at their stiffest
            s_lo = list(p.s_lo)
            s_hi = [lo if wi > 0 else hi for wi, lo, hi in zip(w, p.s_lo, p.s_hi, strict=True)]
        elif low:  # ... at their softest
            s_lo = [hi if wi > 0 else lo for wi, lo, hi in zip(w, p.s_lo, p.s_hi, strict=True)]
            s_hi = list(p.s_hi)
        else:
            b = min(max(b, b_min), b_max)
            beta = [iv.total_pressure_slope() for iv in p.intervals]
            s = least_inverse_sum(beta, w, b, p.s_lo, p.s_hi)
            if not smooth:
                return s, status, message, 0
            scale = np.array(p.s_hi)
            A = (np.array(w) * scale / b)[None, :]
            obj = self._objective(p, previous)
            x_lo, x_hi = np.array(p.s_lo) / scale, np.ones(self.h)
            # Start at the previous pressures' compliances, scaled onto the target.
            x0 = obj.unconstrained_minimiser(x_lo, x_hi)
            x0 = np.minimum(np.maximum(x0 / float(A[0] @ x0), x_lo), x_hi)
            x, iters = self._qp.sqp(
                obj, A, np.ones(1), None, None, x_lo, x_hi, x0, self.max_iterations, self.tolerance
            )
            if obj.nonconvex(x):  # a local optimum is possible there: also try the other end
                x2, more = self._qp.sqp(
                    obj,
                    A,
                    np.ones(1),
                    None,
                    None,
                    x_lo,
                    x_hi,
                    np.array(s) / scale,
                    self.max_iterations,
                    self.tolerance,
                )
                iters += more
                if obj.value(x2) < obj.value(x):
                    x = x2
            return (x * scale).tolist(), status, message, iters
        # Saturated: the joints that act along c are pinned; the others follow the objective.
        if not smooth:
            return s_hi, status, message, 0
        scale = np.array(p.s_hi)
        x, iters = self._qp.sqp(
            self._objective(p, previous),
            None,
            None,
            None,
            None,
            np.array(s_lo) / scale,
            np.array(s_hi) / scale,
            np.array(s_hi) / scale,
            self.max_iterations,
            self.tolerance,
        )
        return (x * scale).tolist(), status, message, iters

    def _objective(self, p: _Point, previous: Previous | None) -> Objective:
        """The secondary objective in scaled compliances x = s / s_hi."""
        s_hi = np.array(p.s_hi)
        if previous is None:
            return InverseSum(np.array([iv.total_pressure_slope() for iv in p.intervals]) / s_hi)
        maps = [iv.bundle_pressure_maps() for iv in p.intervals]  # p = alpha + gamma Kq
        alpha = np.array([[m[0][0] for m in maps], [m[1][0] for m in maps]])
        gam = np.array([[m[0][1] for m in maps], [m[1][1] for m in maps]]) / s_hi
        has_b = previous.pressure_b is not None
        pb_prev = np.asarray(previous.pressure_b, float) if has_b else np.zeros(self.h)
        ref = np.array([np.asarray(previous.pressure_a, float), pb_prev])
        mask = np.array([np.ones(self.h), np.full(self.h, 1.0 if has_b else 0.0)])
        for i in p.clamp:  # pinned joints take no part
            mask[:, i] = 0.0
        return SquaredResiduals(alpha, gam, ref, mask, 1.0)  # residuals in kPa

    def _solve_lower_bounds(self, p: _Point, target: MinStiffnessTarget, obj: Objective):
        scale = np.array(p.s_hi)
        x_lo, x_hi = np.array(p.s_lo) / scale, np.ones(self.h)
        C = self._weights(p, target.directions) * scale * target.stiffness[:, None]  # C x <= 1
        reach = C @ x_lo
        unmet = reach > 1.0 + EDGE_TOLERANCE
        status, message = "ok", ""
        if unmet.any():
            status = "saturated_high"
            message = "stiffness lower bounds above what this pose reaches: " + ", ".join(
                f"#{j}: {target.stiffness[j]:.6g} -> {target.stiffness[j] / reach[j]:.6g} N/m"
                for j in np.flatnonzero(unmet)
            )
            x_hi = np.where(np.any(C[unmet] > 0.0, axis=0), x_lo, x_hi)
        keep = ~unmet
        Ck = C[keep] if keep.any() else None
        u = np.ones(int(keep.sum())) if keep.any() else None
        x, iters = self._qp.sqp(
            obj, None, None, Ck, u, x_lo, x_hi, x_hi.copy(), self.max_iterations, self.tolerance
        )
        return (x * scale).tolist(), status, message, iters

    def _solve_matrix(self, p: _Point, target: MatrixTarget, obj: Objective):
        scale = np.array(p.s_hi)
        x_lo, x_hi = np.array(p.s_lo) / scale, np.ones(self.h)
        jac = p.jacobian
        b_t = target.compliance
        M = np.array([w * jac[i] * jac[j] for w, (i, j) in zip(_TRIU_W, _TRIU, strict=True)]) * scale
        t = np.array([w * b_t[i, j] for w, (i, j) in zip(_TRIU_W, _TRIU, strict=True)])
        norm = float(np.linalg.norm(t))
        Ms, ts = M / norm, t / norm
        x = self._qp.solve(Ms.T @ Ms, -Ms.T @ ts, None, None, None, None, x_lo, x_hi)
        iters = 1
        _, sv, vt = np.linalg.svd(Ms)
        rank = int(np.sum(sv > 1e-9 * sv[0]))
        if rank < self.h:  # the least-squares optima form a set: pick by the secondary objective
            E = vt[:rank]
            x, more = self._qp.sqp(
                obj, E, E @ x, None, None, x_lo, x_hi, x, self.max_iterations, self.tolerance
            )
            iters += more
        residual = float(np.linalg.norm(Ms @ x - ts))
        status, message = "ok", ""
        if residual > MATRIX_TOLERANCE:
            if np.any(x <= x_lo + 1e-9):
                status = "saturated_high"
            elif np.any(x >= x_hi - 1e-9):
                status = "saturated_low"
            message = (
                "the target matrix is not reachable at this pose; least-squares compliance "
                f"error {residual:.3g} (relative, Frobenius)"
            )
        return (x * scale).tolist(), status, message, iters, residual

    # -- pressures and the forward model ---------------------------------------------------------
    def _finish(self, p: _Point, s, dirs, k_target, status, message, residual, iters) -> PlanResult:
        joints = self.joints
        pmin, pmax = joints.p_min, joints.p_max
        pa, pb, torque, kq = [], [], [], []
        for i, (joint, iv, si) in enumerate(zip(joints.joints, p.intervals, s, strict=True)):
            a, b = p.clamp[i] if i in p.clamp else iv.pressures_for_stiffness(1.0 / si)
            a = pmin if a < pmin else pmax if a > pmax else a
            b = pmin if b < pmin else pmax if b > pmax else b
            pa.append(a)
            pb.append(b)
            tq, kk = joint.torque_and_stiffness(p.q[i], a, b)  # the forward model, recomputed
            torque.append(tq)
            kq.append(kk)
        kq_arr = np.array(kq)
        torque_arr = np.array(torque)
        bc = cartesian_compliance(p.jacobian, 1.0 / kq_arr)
        kc = cartesian_stiffness(bc)
        achieved = None if dirs is None else 1.0 / np.sum((dirs @ bc) * dirs, axis=1)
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
            status,
            np.array(pa),
            np.array(pb),
            torque_arr,
            p.tau,
            kq_arr,
            np.array([iv.kq_min for iv in p.intervals]),
            np.array([iv.kq_max for iv in p.intervals]),
            bc,
            kc,
            p.position,
            dirs,
            achieved,
            k_target,
            residual,
            names,
            message,
            iters,
        )


def _hand_force(force) -> np.ndarray | None:
    if force is None:
        return None
    f = np.asarray(force, dtype=float)
    if f.shape != (3,):
        raise ShapeError(f"hand_force must be a 3-vector, got shape {f.shape}")
    if not np.all(np.isfinite(f)):
        raise NonFiniteInput("hand_force contains NaN or Infinity")
    return f
