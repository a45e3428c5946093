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

**Stiffness models.** ``joints`` is the paper's chain above (H = 0). ``full`` (the default) is
the stiffness the hand feels: K = diag(Kq) + H with H the gravity and hand-load Hessians
(:mod:`exoserve.joint_space`), planned in the joint stiffnesses D = diag(Kq) themselves
(:mod:`exoserve.along_direction` for one direction: exact least pressure by an active set, least
change by multi-start KKT-Newton; a log-barrier interior-point method
(:mod:`exoserve.barrier`) for lower bounds, motion targets and a binding stability margin,
where a global search finds the softest plan with the margin and a local barrier method plans
a target only plans on the margin reach (docs/model.md §6b); Gauss-Newton QPs for matrices).
``smooth`` on a direction or band target uses the multi-start KKT-Newton method in both models.

``infeasible``: where no pressure holds a joint's torque, that joint gets the pressures
closest to holding it (agonist at the limit that helps), the others are planned as usual.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from exoserve import deadline
from exoserve.deadline import Deadline, TimedOut
from exoserve.deadline import within as deadline_within
from exoserve.errors import (
    InputError,
    InvalidTarget,
    NonFiniteInput,
    ShapeError,
    SingularConfiguration,
)
from exoserve.model.config import LimitsConfig, PlanningConfig, load_config
from exoserve.model.joint import JointInterval
from exoserve.model.robot import Kinematics, load_stiffness
from exoserve.planning import along_direction, barrier
from exoserve.planning.batch_planner import plan_directions_batch, plan_smooth_batch
from exoserve.planning.least_pressure import least_inverse_sum
from exoserve.planning.plans import (
    EDGE_TOLERANCE,
    MATRIX_TOLERANCE,
    OBJECTIVES,
    SINGULAR_DIRECTION,
    SINGULAR_WEIGHT,
    STATUSES,
    ZERO_WEIGHT,
    PlanResult,
    Previous,
    TrajectoryPoint,
    direction_status,
)
from exoserve.planning.qp import InverseSum, Objective, QPSolvers, SolverError, SquaredResiduals
from exoserve.planning.targets import BandTarget, DirectionTarget, MatrixTarget, MinStiffnessTarget, Target
from exoserve.stiffness.compliance import cartesian_compliance, cartesian_stiffness, ellipsoid_from_compliance
from exoserve.stiffness.exoskeleton import Arm
from exoserve.stiffness.joint_space import (
    ALONG,
    STIFFNESS_MODELS,
    JointSpaceState,
    compliance_along,
    compliance_only,
    is_stable,
    joint_space_state,
    motion_stiffness_along,
)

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
    coupling: np.ndarray  # H [N m/rad] of the stiffness model (zero for "joints")
    model: str
    band_force: np.ndarray | None
    band_direction: np.ndarray | None = None  # unit hand -> anchor, for a band target

    # Built when first used (the joints model's closed form works in s and needs none of them;
    # plain properties: functools.cached_property takes a lock when it first computes, in 3.11).
    _d_lo: np.ndarray | None = None
    _d_hi: np.ndarray | None = None
    _beta: np.ndarray | None = None

    @property
    def d_lo(self) -> np.ndarray:
        """Joint stiffness box, lower ends [N m/rad]."""
        if self._d_lo is None:
            self._d_lo = 1.0 / np.array(self.s_hi)
        return self._d_lo

    @property
    def d_hi(self) -> np.ndarray:
        """Joint stiffness box, upper ends [N m/rad]."""
        if self._d_hi is None:
            self._d_hi = 1.0 / np.array(self.s_lo)
        return self._d_hi

    @property
    def beta(self) -> np.ndarray:
        """d(pa + pb)/dKq per joint [kPa per N m/rad]."""
        if self._beta is None:
            self._beta = np.array([(1.0 + iv.v) / iv.sigma for iv in self.intervals])
        return self._beta


class Planner:
    """Plans pressures for one arm. Build once; not thread-safe (one per thread or process).

    Args:
        arm: the arm (its chain and joints).
        limits: accepted input ranges (hand force, target stiffness); default: the packaged ones.
        planning: planner settings (smooth's pressure weight); default: the packaged ones.
        max_iterations: SQP iteration cap.
        tolerance: SQP stops when the scaled compliances move less than this.
        stiffness_model: the model used when a call does not name one (``full`` or ``joints``).
    """

    def __init__(
        self,
        arm: Arm,
        limits: LimitsConfig | None = None,
        planning: PlanningConfig | None = None,
        max_iterations: int = 60,
        tolerance: float = 1e-9,
        stiffness_model: str = "full",
    ) -> None:
        if stiffness_model not in STIFFNESS_MODELS:
            raise InputError(f"stiffness_model must be one of {list(STIFFNESS_MODELS)}")
        self.stiffness_model = stiffness_model
        cfg = None if limits is not None and planning is not None else load_config()
        self.arm = arm
        self.limits = limits or cfg.limits  # type: ignore[union-attr]
        self.planning = planning or cfg.planning  # type: ignore[union-attr]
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
        stiffness_model: str | None = None,
        pressure_weight: float | None = None,
        deadline: Deadline | float | None = None,
    ) -> PlanResult:
        """Plan pressures at joint angles q [rad] for ``target`` (robot frame).

        Args:
            q: (4,) joint angles within their actuation ranges [rad].
            target: a :mod:`exoserve.targets` target.
            hand_force: (3,) force the device applies to the hand [N]; default zero.
            objective: ``min_pressure`` or ``smooth``.
            previous: the previous point's pressures [kPa], for ``smooth``.
            stiffness_model: ``full`` (muscles + gravity + load: what the hand feels) or
                ``joints`` (the paper's joints-only chain); default: the planner's.
            pressure_weight: smooth only: weight rho [kPa] of the total pressure added to the
                squared change [kPa^2]; default from the parameter file.
            deadline: wall-clock limit of this plan, seconds from now or a
                :class:`~exoserve.deadline.Deadline`; default: the calling thread's (none
                outside :func:`exoserve.deadline.within`). A plan stopped at it has status
                ``timed_out`` and the best stable plan found by then.

        Raises:
            InputError and its children, before any solve.
        """
        stiffness_model = stiffness_model or self.stiffness_model
        self._check_options(objective, stiffness_model, pressure_weight, target)
        if previous is not None:
            self._check_previous(previous)
        self.check_target(target)
        if deadline is None:
            prep = self._prepare(q, hand_force, target, stiffness_model)
            return self._plan(prep, target, objective, previous, self._rho(pressure_weight))
        with deadline_within(deadline):
            prep = self._prepare(q, hand_force, target, stiffness_model)
            return self._plan(prep, target, objective, previous, self._rho(pressure_weight))

    def plan_trajectory(
        self,
        points: Sequence[TrajectoryPoint],
        objective: str = "min_pressure",
        previous: Previous | None = None,
        stiffness_model: str | None = None,
        pressure_weight: float | None = None,
        deadline: float | None = None,
    ) -> list[PlanResult]:
        """Plan points in order. With ``smooth`` each point is planned relative to the one before
        (the first relative to ``previous``, if given). Every point is checked before any solve;
        an error names the point's index.

        ``deadline`` [s]: each point's wall-clock limit (a point stopped at it has status
        ``timed_out``); default none. The calling thread's deadline
        (:func:`exoserve.deadline.within`) bounds the whole trajectory: once it passes,
        :class:`~exoserve.deadline.TimedOut` is raised (within one point's deadline)."""
        stiffness_model = stiffness_model or self.stiffness_model
        for i, pt in enumerate(points):
            try:
                self._check_options(objective, stiffness_model, pressure_weight, pt.target)
            except InputError as exc:
                exc.args = (f"point {i}: {exc}",)
                raise
        if previous is not None:
            self._check_previous(previous)
        if (
            objective == "min_pressure"
            and len(points) > 1
            and all(isinstance(pt.target, _DIRECTIONAL) and pt.target.along == "force" for pt in points)
        ):
            batch = plan_directions_batch(self, points, stiffness_model)
            for i, (pt, r) in enumerate(zip(points, batch, strict=True)):
                if r is not None:
                    continue
                try:  # a point the batch leaves (infeasible, unstable, margin binding): alone
                    prep = self._prepare(pt.q, pt.hand_force, pt.target, stiffness_model)
                    batch[i] = self.plan_point(deadline, prep, pt.target, objective, None)
                except InputError as exc:
                    exc.args = (f"point {i}: {exc}",)
                    raise
            return batch  # type: ignore[return-value]  # (no None left)
        if (
            objective == "smooth"
            and stiffness_model == "full"
            and len(points) > 1
            and all(isinstance(pt.target, _DIRECTIONAL) and pt.target.along == "force" for pt in points)
        ):
            chained = plan_smooth_batch(self, points, previous, self._rho(pressure_weight), deadline)
            if chained is not None:
                return chained
        prepared = []
        for i, pt in enumerate(points):
            try:
                self.check_target(pt.target)
                prepared.append(self._prepare(pt.q, pt.hand_force, pt.target, stiffness_model))
            except InputError as exc:
                exc.args = (f"point {i}: {exc}",)
                raise
        rho = self._rho(pressure_weight)
        out: list[PlanResult] = []
        for pt, prep in zip(points, prepared, strict=True):
            # smooth: the two last plans, extrapolated, start the convex solve (a start only:
            # that problem has one optimum, so the answer does not depend on it)
            start = None
            if objective == "smooth" and len(out) >= 2:
                start = 2.0 * out[-1].joint_stiffness - out[-2].joint_stiffness
            try:
                res = self.plan_point(deadline, prep, pt.target, objective, previous, rho, start)
            except TimedOut as exc:  # the trajectory's time limit, after this point
                exc.done = len(out) + 1
                raise
            out.append(res)
            if objective == "smooth":
                previous = Previous(res.pressure_a, res.pressure_b)
        return out

    def plan_point(self, seconds: float | None, p: _Point, *args) -> PlanResult:
        """One prepared point of a trajectory (``_plan(p, *args)``) within ``seconds`` [s] (None:
        the thread's deadline alone), never past the thread's deadline; raises
        :class:`~exoserve.deadline.TimedOut` after the point if the thread's deadline has passed
        (the trajectory's time limit)."""
        if seconds is None:
            res = self._plan(p, *args)
        else:
            outer = deadline.current()
            with deadline_within(Deadline(min(seconds, outer.remaining()))):
                res = self._plan(p, *args)
        deadline.check()
        return res

    # -- preparation ----------------------------------------------------------------------------
    def _check_options(self, objective, stiffness_model, pressure_weight, target) -> None:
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

    def _rho(self, pressure_weight: float | None) -> float:
        return self.planning.smooth_pressure_weight if pressure_weight is None else float(pressure_weight)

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
        elif isinstance(target.stiffness, float):  # one direction or a band: no arrays
            if lo <= target.stiffness <= hi:
                return
            values, what = np.array([target.stiffness]), "target.stiffness"
        else:
            values = np.atleast_1d(target.stiffness)
            what = "target.stiffness"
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

    def pose(
        self, q, hand_force, target: Target | None = None, stiffness_model: str = "joints"
    ) -> tuple[list[float], Kinematics, np.ndarray, np.ndarray, np.ndarray | None]:
        """Checked angles [rad], kinematics, the torque command Q = G + J^T F_dev [N m], the
        coupling H [N m/rad] of ``stiffness_model`` and the band's pull [N] (F_dev = hand_force
        + band pull)."""
        ql = self.joints.check_angles(q)
        force = self.check_hand_force(hand_force)
        full = stiffness_model == "full"
        statics = self.arm.chain.statics(np.array(ql)) if full else None
        kin = statics.kinematics if statics is not None else self.arm.chain.kinematics(np.array(ql))
        band = target.pull(kin.position) if isinstance(target, BandTarget) else None
        device = band if force is None else (force if band is None else force + band)
        over = device is not None and float(np.abs(device).max()) > self.limits.max_hand_force
        if band is not None and over:
            raise InvalidTarget(
                f"the band's pull ({float(np.linalg.norm(band)):.6g} N, plus any hand_force) exceeds "
                f"{self.limits.max_hand_force:g} N per component (limits in the parameter file): "
                "lower the stiffness, raise rest_length or move the anchor closer"
            )
        tau = kin.gravity if device is None else kin.gravity + kin.jacobian.T @ device
        if statics is not None:
            h = statics.gravity_stiffness + load_stiffness(kin.jacobian, statics.axes, device)
        else:
            h = np.zeros((self.h, self.h))
        return ql, kin, tau, h, band

    def _prepare(self, q, hand_force, target: Target | None = None, stiffness_model: str = "full") -> _Point:
        ql, kin, tau, h, band = self.pose(q, hand_force, target, stiffness_model)
        # A band's unit direction [-], once (a zero-length band is an input error here).
        direction = target.direction_from(kin.position) if isinstance(target, BandTarget) else None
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
        return _Point(
            ql, kin.position, kin.jacobian, tau, ivs, clamp, s_lo, s_hi, h, stiffness_model, band, direction
        )

    def _weights_along(self, p: _Point, c: np.ndarray) -> list[float]:
        """w_i = (j_i . c)^2 [m^2/rad^2] for one unit direction c (see :meth:`_weights`)."""
        w = ((c @ p.jacobian) ** 2).tolist()
        wmax = max(w)
        if not wmax > (SINGULAR_WEIGHT * float(np.abs(p.jacobian).max())) ** 2:
            raise SingularConfiguration(SINGULAR_DIRECTION)
        return [0.0 if wi < ZERO_WEIGHT * wmax else wi for wi in w]

    def _weights(self, p: _Point, dirs: np.ndarray) -> np.ndarray:
        """(n, h): w_ji = (j_i . c_j)^2 [m^2/rad^2], compliance along c_j per unit s_i."""
        w = (dirs @ p.jacobian) ** 2
        wmax = w.max(axis=1)
        if np.any(wmax <= (SINGULAR_WEIGHT * float(np.abs(p.jacobian).max())) ** 2):
            raise SingularConfiguration(SINGULAR_DIRECTION)
        return np.where(w < ZERO_WEIGHT * wmax[:, None], 0.0, w)

    # -- solving ----------------------------------------------------------------------------------
    def _plan(
        self,
        p: _Point,
        target: Target,
        objective: str,
        previous: Previous | None,
        rho: float = 0.0,
        start: np.ndarray | None = None,
    ) -> PlanResult:
        """The plan of a prepared point; one stopped at the thread's deadline is answered
        with the best stable plan found by then (:meth:`_timed_out`)."""
        try:
            return self._solve(p, target, objective, previous, rho, start)
        except TimedOut as exc:
            return self._timed_out(p, exc.best, target)

    def _solve(self, p: _Point, target: Target, objective: str, previous, rho: float, start) -> PlanResult:
        smooth = objective == "smooth" and previous is not None
        residual = None
        iters = 0
        along = getattr(target, "along", "force")
        joints_model = p.model == "joints"
        if isinstance(target, _DIRECTIONAL):
            c = self._direction_of(p, target)
            dirs = c[None, :]
            k_target = np.array([target.stiffness])
            if along == "motion":
                d, status, message, iters = self._solve_motion(p, c, target.stiffness)
                s = (1.0 / d).tolist()
            elif smooth:
                assert previous is not None  # (smooth means a previous plan)
                d, status, message, iters = self._solve_direction_smooth(
                    p, c, target.stiffness, previous, rho, start
                )
                s = (1.0 / d).tolist()
            elif joints_model:
                s, status, message, iters = self._solve_direction(p, dirs, target.stiffness)
            else:
                d, status, message, iters = self._solve_direction_full(p, c, target.stiffness)
                s = (1.0 / d).tolist()
        elif isinstance(target, MinStiffnessTarget):
            dirs, k_target = target.directions, target.stiffness
            d, status, message, iters = self._solve_lower_bounds(p, target, previous if smooth else None, rho)
            s = (1.0 / d).tolist()
        elif isinstance(target, MatrixTarget):
            dirs = k_target = None  # type: ignore[assignment]  # (no directions: a matrix)
            s, status, message, iters, residual = self._solve_matrix(
                p, target, self._objective(p, previous if smooth else None)
            )
            if not joints_model:
                d, status, message, more, residual = self._solve_matrix_full(p, target, 1.0 / np.array(s))
                s = (1.0 / d).tolist()
                iters += more
        else:  # pragma: no cover - guarded by the type
            raise InputError(f"unknown target type {type(target).__name__}")
        return self._finish(p, s, dirs, k_target, status, message, residual, iters, along, target)

    @staticmethod
    def _direction_of(p: _Point, target: DirectionTarget | BandTarget) -> np.ndarray:
        """The unit direction [-] of a direction or band target at the prepared point."""
        c = target.direction if isinstance(target, DirectionTarget) else p.band_direction
        if c is None:  # a point prepared without its target
            assert isinstance(target, BandTarget)
            c = target.direction_from(p.position)
        return c

    def _timed_out(self, p: _Point, best: np.ndarray | None, target: Target) -> PlanResult:
        """The answer of a plan stopped at its deadline: the solver's last iterate where it is
        stable (with the margin, in the full model), else the stiffest plan; pressures from the
        joint controller, so the torque command is held; every stiffness reported is the one
        these pressures give. Never ``ok``: status ``timed_out`` (``unstable`` where no plan is
        stable)."""
        lo, hi, h = p.d_lo, p.d_hi, p.coupling
        margin = self.planning.stability_margin if p.model == "full" else 0.0
        what = "the solver's last stable iterate"
        if best is None or not np.all(np.isfinite(best)):
            d = hi
        else:
            d = np.minimum(np.maximum(best, lo), hi)
        # The matrix solver keeps its iterates stable without the margin (as its answers);
        # the others' answers keep the margin, and so must this one.
        if isinstance(target, MatrixTarget):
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
            status, message = "unstable", _UNSTABLE
        dirs: np.ndarray | None
        k_target: np.ndarray | None
        if isinstance(target, _DIRECTIONAL):
            dirs, k_target = self._direction_of(p, target)[None, :], np.array([target.stiffness])
        elif isinstance(target, MinStiffnessTarget):
            dirs, k_target = target.directions, target.stiffness
        else:
            dirs = k_target = None
        along = getattr(target, "along", "force")
        res = self._finish(p, (1.0 / d).tolist(), dirs, k_target, status, message, None, 0, along, target)
        if isinstance(target, MatrixTarget) and res.cartesian_compliance is not None:
            b_t = target.compliance
            residual = float(np.linalg.norm(res.cartesian_compliance - b_t) / np.linalg.norm(b_t))
            res = res._replace(residual=residual)
        return res

    # -- direction / band -------------------------------------------------------------------------
    def _solve_direction(self, p: _Point, dirs, k: float):
        """Joints model, least pressure: the exact closed form in the compliances s."""
        w = self._weights_along(p, dirs[0])
        b = 1.0 / k  # target compliance along c [m/N]
        b_min = sum(wi * si for wi, si in zip(w, p.s_lo, strict=True))
        b_max = sum(wi * si for wi, si in zip(w, p.s_hi, strict=True))
        high, low = b < b_min * (1.0 - EDGE_TOLERANCE), b > b_max * (1.0 + EDGE_TOLERANCE)
        status, message = direction_status(high, low, k, 1.0 / b_min, 1.0 / b_max)
        if high:  # the joints acting along c pinned at their stiffest
            return (
                [lo if wi > 0 else hi for wi, lo, hi in zip(w, p.s_lo, p.s_hi, strict=True)],
                status,
                message,
                0,
            )
        if low:  # ... at their softest
            return list(p.s_hi), status, message, 0
        b = min(max(b, b_min), b_max)
        beta = [iv.total_pressure_slope() for iv in p.intervals]
        return least_inverse_sum(beta, w, b, p.s_lo, p.s_hi), status, message, 0

    def _direction_range(self, p: _Point, w: np.ndarray, k: float):
        """Reachable range along c with coupling: (status, message, d_saturated or None)."""
        if not _moves_along(w, p.jacobian):
            raise SingularConfiguration(SINGULAR_DIRECTION)
        lo, hi, h = p.d_lo, p.d_hi, p.coupling
        phi_hi, phi_lo = along_direction.reach(lo, hi, h, w)  # +inf: unstable there
        if phi_hi == np.inf:
            return "unstable", _UNSTABLE, hi
        b = 1.0 / k
        if b < phi_hi * (1.0 - EDGE_TOLERANCE):
            status, message = direction_status(True, False, k, 1.0 / phi_hi, 0.0)
            return status, message, hi
        if phi_lo < np.inf and b > phi_lo * (1.0 + EDGE_TOLERANCE):
            if p.model == "full" and not is_stable(lo, h, self.planning.stability_margin):
                d, status, message, _ = self._softest_with_margin(p, w, k)  # lo breaks the margin
                return status, message, d
            status, message = direction_status(False, True, k, 1.0 / phi_hi, 1.0 / phi_lo)
            return status, message, lo
        return "ok", "", None

    def _solve_direction_full(self, p: _Point, c: np.ndarray, k: float):
        """Full model, least pressure: exact active set, KKT-Newton where it does not settle.

        The softest plan's compliance is computed only where the active set finds no optimum
        (a target softer than every plan is one such case), not on the common path."""
        w = _acting(c @ p.jacobian, p.jacobian)
        lo, hi, h = p.d_lo, p.d_hi, p.coupling
        phi_hi = compliance_only(hi, h, w)  # +inf: the stiffest plan is unstable
        if phi_hi == np.inf:
            return hi, "unstable", _UNSTABLE, 0
        b = 1.0 / k
        if b < phi_hi * (1.0 - EDGE_TOLERANCE):
            status, message = direction_status(True, False, k, 1.0 / phi_hi, 0.0)
            return hi, status, message, 0
        beta = p.beta
        margin = self.planning.stability_margin if p.model == "full" else 0.0
        sol = along_direction.least_pressure(beta, w, h, b, lo, hi, margin)
        if sol.converged:  # (the active set checks the margin itself)
            return sol.d, "ok", "", sol.iterations
        phi_lo = compliance_only(lo, h, w)
        if phi_lo < np.inf and b > phi_lo * (1.0 + EDGE_TOLERANCE):
            if is_stable(lo, h, margin):
                status, message = direction_status(False, True, k, 1.0 / phi_hi, 1.0 / phi_lo)
                return lo, status, message, 0
            # softer than every plan, and the softest plans break the margin: the softest with it
            return self._softest_with_margin(p, w, k)
        # the active set did not settle: Newton on the KKT conditions
        zero = np.zeros(self.h)
        sol = along_direction.least_change(zero, zero, beta, w, h, b, lo, hi, [hi.copy()])
        if sol.converged and is_stable(sol.d, h, margin):
            return sol.d, "ok", "", sol.iterations
        return self._least_pressure_with_margin(p, w, k, "ok", "")

    def _margin_ok(self, d: np.ndarray, p: _Point) -> bool:
        return p.model == "joints" or is_stable(d, p.coupling, self.planning.stability_margin)

    def _least_pressure_with_margin(self, p: _Point, w: np.ndarray, k: float, status: str, message: str):
        """Least pressure with phi(D) <= 1/k and lambda_min(D + H) >= margin (both convex):
        :func:`exoserve.barrier.solve`. Where that plan comes out stiffer than the target (the
        margin binds, and softening costs pressure), the softest plan with the margin
        (:func:`exoserve.along_direction.softest_with_margin`) says whether any plan reaches
        the target: if none does, that softest plan is returned, ``saturated_low``; if one
        does, the target is planned on the margin
        (:func:`exoserve.along_direction.least_pressure_reaching`, a local optimum: that
        problem is not convex)."""
        lo, hi, h = p.d_lo, p.d_hi, p.coupling
        margin = self.planning.stability_margin if p.model == "full" else 0.0
        if not is_stable(hi, h, margin):
            return hi, "unstable", _UNSTABLE, 0
        beta = p.beta
        scale = float(beta @ hi)
        b = 1.0 / k

        sol = barrier.solve(_total_pressure(beta, scale), [_at_least(h, w, b)], lo, hi, h, margin, hi)
        d = sol.d if sol.iterations else hi  # no step: the target is (just) the stiffest plan
        achieved = 1.0 / compliance_along(d, h, w)[0]
        status, message = _honest_status(achieved, k, sol.converged, margin)
        if status != "saturated_low":
            return d, status, message, sol.iterations
        # The least-pressure plan with the margin is stiffer than the target: a softer plan
        # costs more pressure, and the softest plan with the margin says whether one reaches it.
        soft = along_direction.softest_with_margin(w, h, lo, hi, margin)
        if soft.value * (1.0 + 1e-7) < b:  # even the softest with the margin is stiffer
            status, message = _honest_status(1.0 / soft.value, k, True, margin)
            return soft.d, status, message, sol.iterations + soft.iterations
        if soft.value <= b:  # the softest plan is (just) the target
            return soft.d, "ok", "", sol.iterations + soft.iterations
        reach = along_direction.least_pressure_reaching(beta, w, h, b, lo, hi, margin, soft.d, d)
        iters = sol.iterations + soft.iterations + reach.iterations
        if not reach.converged:
            return reach.d, "approximate", _REACHED_UNOPTIMISED, iters
        return reach.d, "ok", _REACHED_ON_MARGIN, iters

    def _softest_with_margin(self, p: _Point, w: np.ndarray, k: float):
        """A target softer than every plan in the box, where the softest plans break the
        stability margin: the softest plan that keeps it, ``saturated_low``."""
        lo, hi, h = p.d_lo, p.d_hi, p.coupling
        margin = self.planning.stability_margin
        if not is_stable(hi, h, margin):
            return hi, "unstable", _UNSTABLE, 0
        soft = along_direction.softest_with_margin(w, h, lo, hi, margin)
        status, message = _honest_status(1.0 / soft.value, k, True, margin)
        return soft.d, status, message, soft.iterations

    def _direction_starts(self, p: _Point, w, b, preferred) -> list[np.ndarray]:
        """Deterministic starts for the KKT-Newton method: the preferred point, the stiffest
        point, and every subset of joints softened together (from the preferred point, or from
        the stiffest where the preferred point is already too soft) until phi = b."""
        starts = [np.minimum(np.maximum(preferred, p.d_lo), p.d_hi), p.d_hi.copy()]
        base = starts[0] if compliance_only(starts[0], p.coupling, w) < b else p.d_hi
        for size in range(1, self.h + 1):
            for subset in itertools.combinations(range(self.h), size):
                d = along_direction.soften_set(subset, base, w, p.coupling, b, p.d_lo)
                if d is not None:
                    starts.append(d)
        return starts

    def _smooth_terms(self, p: _Point, previous: Previous, rho: float):
        """Smooth's objective in D: sum c_i (D_i - t_i)^2 + beta_rho . D (+ const) [kPa^2].

        Each bundle's pressure is affine in its joint's stiffness, p_x = alpha_x + gamma_x Kq
        (:meth:`JointInterval.bundle_pressure_maps`), so the squared change from the previous
        pressures is c_i (Kq_i - t_i)^2 + const per joint. Python floats (4 joints)."""
        pa_prev = np.asarray(previous.pressure_a, float).tolist()
        has_b = previous.pressure_b is not None
        pb_prev = np.asarray(previous.pressure_b, float).tolist() if has_b else None
        cc, t, beta_rho = [], [], []
        for i, iv in enumerate(p.intervals):
            if i in p.clamp:  # pinned joints take no part
                cc.append(0.0)
                t.append(0.0)
                beta_rho.append(0.0)
                continue
            a_ant, g_ant = -iv.kq0 / iv.sigma, 1.0 / iv.sigma  # the antagonist's map
            a_ag, g_ag = iv.u + iv.v * a_ant, iv.v * g_ant  # the agonist's (the controller)
            (aa, ga), (ab, gb) = (
                ((a_ant, g_ant), (a_ag, g_ag)) if iv.antagonist_is_a else ((a_ag, g_ag), (a_ant, g_ant))
            )
            num = ga * (pa_prev[i] - aa)
            if pb_prev is not None:
                num += gb * (pb_prev[i] - ab)
            else:
                gb = 0.0
            ci = ga * ga + gb * gb
            cc.append(ci)
            t.append(num / ci if ci > 0.0 else num)
            beta_rho.append(rho * (1.0 + iv.v) / iv.sigma)
        return np.array(cc), np.array(t), np.array(beta_rho)

    def smooth_convex(self, cc, t, beta_rho, w, h, b, lo, hi, model, start=None):
        """Smooth's convex case (docs/model.md §6): (the preferred point [N m/rad], whether it
        is too soft, the solution or None). Where the preferred point (the objective's own
        minimiser in the box) is too soft, the optimum is where phi <= b [m/N] first holds:
        a convex problem (phi convex, the objective convex) whose KKT point is global. The
        solve starts at ``start`` (a trajectory's guess), then at the previous plan held at
        this pose, then at the stiffest plan (stable: the caller checked). None where no start
        converges or the stability margin does not hold there (the caller's general method)."""
        preferred = np.minimum(np.maximum(t - beta_rho / np.where(cc > 0, 2.0 * cc, 1.0), lo), hi)
        if not compliance_only(preferred, h, w) > b:
            return preferred, False, None
        for d0 in ([] if start is None else [start]) + [None, hi]:
            if d0 is None:
                d0 = np.minimum(np.maximum(t, lo), hi)
            sol = along_direction.least_change_convex(cc, t, beta_rho, w, h, b, lo, hi, d0)
            if sol.converged:
                margin = self.planning.stability_margin if model == "full" else 0.0
                return preferred, True, sol if is_stable(sol.d, h, margin) else None
        return preferred, True, None

    def _solve_direction_smooth(
        self, p: _Point, c: np.ndarray, k: float, previous: Previous, rho: float, start=None
    ):
        """Least change from ``previous`` (plus rho times the total pressure), either model;
        ``start`` [N m/rad]: where the convex case's solve starts first (a trajectory's guess)."""
        w = _acting(c @ p.jacobian, p.jacobian)
        status, message, d_sat = self._direction_range(p, w, k)
        if d_sat is not None:
            return d_sat, status, message, 0
        cc, t, beta_rho = self._smooth_terms(p, previous, rho)
        b = 1.0 / k
        lo, hi, h = p.d_lo, p.d_hi, p.coupling
        preferred, convex, sol = self.smooth_convex(cc, t, beta_rho, w, h, b, lo, hi, p.model, start)
        if sol is not None:
            return sol.d, status, message, sol.iterations
        lp = along_direction.least_pressure(p.beta, w, h, b, lo, hi)
        if convex:  # the general method from the preferred point (a fallback)
            starts = [preferred]
        else:  # too stiff: softening is not convex; every start of the fixed list
            starts = self._direction_starts(p, w, b, preferred)
        if lp.converged:
            starts.insert(1, lp.d)
        sol = along_direction.least_change(cc, t, beta_rho, w, p.coupling, b, p.d_lo, p.d_hi, starts)
        if not sol.converged or not self._margin_ok(sol.d, p):
            # No stable least-change point with the margin: the least-pressure plan with it.
            d, status, message, iters = self._solve_direction_full(p, c, k)
            note = "smooth: no plan closer to the previous point keeps the stability margin"
            return d, status, (message + "; " if message else "") + note, iters
        return sol.d, status, message, sol.iterations

    def _solve_motion(self, p: _Point, c: np.ndarray, k: float):
        """Least pressure with c^T Kc c >= k (a hand moved along c), a convex problem (psi is
        concave in D; the bound is active at the optimum): :func:`exoserve.barrier.solve`."""
        lo, hi, h, jac = p.d_lo, p.d_hi, p.coupling, p.jacobian
        self._weights_along(p, c)  # raises where the arm cannot move along c
        if not is_stable(hi, h):
            return hi, "unstable", _UNSTABLE, 0
        stiffest = joint_space_state(jac, hi, h).compliance
        assert stiffest is not None
        cartesian_stiffness(stiffest)  # raises SingularConfiguration where Kc is unbounded
        psi_hi = motion_stiffness_along(hi, h, jac, c)[0]
        if k > psi_hi * (1.0 + EDGE_TOLERANCE):
            status, message = direction_status(True, False, k, psi_hi, 0.0)
            return hi, status, message, 0
        if is_stable(lo, h):
            psi_lo = motion_stiffness_along(lo, h, jac, c)[0]
            if k < psi_lo * (1.0 - EDGE_TOLERANCE):
                status, message = direction_status(False, True, k, psi_hi, psi_lo)
                return lo, status, message, 0
        beta = p.beta
        scale = float(beta @ hi)

        value = _total_pressure(beta, scale)

        def g(d):
            psi, grad, hess = motion_stiffness_along(d, h, jac, c)
            return 1.0 - psi / k, -grad / k, -hess / k

        margin = self.planning.stability_margin if p.model == "full" else 0.0
        if not is_stable(hi, h, margin):
            return hi, "unstable", _UNSTABLE, 0
        sol = barrier.solve(value, [g], lo, hi, h, margin, hi)
        d = sol.d if sol.iterations else hi  # no step: the target is (just) the stiffest plan
        return (
            d,
            *_honest_status(motion_stiffness_along(d, h, jac, c)[0], k, sol.converged, margin),
            sol.iterations,
        )

    # -- lower bounds ------------------------------------------------------------------------------
    def _solve_lower_bounds(self, p: _Point, target: MinStiffnessTarget, previous, rho: float):
        lo, hi, h = p.d_lo, p.d_hi, p.coupling
        if not is_stable(hi, h):
            return hi, "unstable", _UNSTABLE, 0
        ws = np.array([_acting(wj, p.jacobian) for wj in target.directions @ p.jacobian])  # w_j = J^T c_j
        bounds = 1.0 / target.stiffness
        reach = np.array([compliance_along(hi, h, wj)[0] for wj in ws])  # least compliance
        unmet = reach > bounds * (1.0 + EDGE_TOLERANCE)
        status, message = "ok", ""
        if unmet.any():
            status = "saturated_high"
            message = "stiffness lower bounds above what this pose reaches: " + ", ".join(
                f"#{j}: {target.stiffness[j]:.6g} -> {1.0 / reach[j]:.6g} N/m" for j in np.flatnonzero(unmet)
            )
            bounds = np.maximum(bounds, reach * (1.0 + 1e-9))  # met, just, by the stiffest plan
        beta = p.beta
        if previous is None:
            scale = float(beta @ hi)

            value = _total_pressure(beta, scale)
        else:
            cc, t, beta_rho = self._smooth_terms(p, previous, rho)
            scale = max(float(cc @ (hi - lo) ** 2), 1e-12)

            def value(d):
                e = d - t
                return (
                    (float(cc @ (e * e)) + float(beta_rho @ d)) / scale,
                    (2.0 * cc * e + beta_rho) / scale,
                    np.diag(2.0 * cc / scale),
                )

        cons = [_at_least(h, wj, bj) for wj, bj in zip(ws, bounds, strict=True)]
        margin = self.planning.stability_margin if p.model == "full" else 0.0
        if not is_stable(hi, h, margin):
            return hi, "unstable", _UNSTABLE, 0
        sol = barrier.solve(value, cons, lo, hi, h, margin, hi)
        if not sol.converged:
            message = (message + "; " if message else "") + "the solver stopped before its tolerance"
        return sol.d, status, message, sol.iterations

    # -- matrix, full model -----------------------------------------------------------------------
    def _solve_matrix_full(self, p: _Point, target: MatrixTarget, d0: np.ndarray):
        """Gauss-Newton on the weighted compliance entries of J (D + H)^-1 J^T, from the joints
        model's optimum; a local least-squares match (each step a proxsuite QP)."""
        lo, hi, h, jac = p.d_lo, p.d_hi, p.coupling, p.jacobian
        if not is_stable(hi, h):
            return hi, "unstable", _UNSTABLE, 0, None
        b_t = target.compliance
        t = np.array([w * b_t[i, j] for w, (i, j) in zip(_TRIU_W, _TRIU, strict=True)])
        norm = float(np.linalg.norm(t))

        def resid(d):
            inv = np.linalg.inv(h + np.diag(d))
            g = jac @ inv  # column i: J M^-1 e_i
            bc = g @ jac.T
            r = np.array([w * bc[i, j] for w, (i, j) in zip(_TRIU_W, _TRIU, strict=True)]) - t
            a = -np.array([w * g[i] * g[j] for w, (i, j) in zip(_TRIU_W, _TRIU, strict=True)])
            return r / norm, a / norm

        d = np.minimum(np.maximum(d0, lo), hi)
        if not is_stable(d, h):
            d = hi.copy()
        iters = 0
        r, a = resid(d)
        while iters < self.max_iterations:
            deadline.check(d)  # d is stable
            iters += 1
            try:
                step = self._qp.solve(a.T @ a, a.T @ r, None, None, None, None, lo - d, hi - d)
            except SolverError:
                break
            f0 = float(r @ r)
            alpha = 1.0
            while alpha > 1e-8:
                trial = np.minimum(np.maximum(d + alpha * step, lo), hi)
                if is_stable(trial, h):
                    r_t, a_t = resid(trial)
                    if float(r_t @ r_t) <= f0:
                        break
                alpha *= 0.5
            else:
                break
            moved = float(np.abs(trial - d).max())
            d, r, a = trial, r_t, a_t
            if moved <= 1e-12 * float(np.abs(d).max()):
                break
        residual = float(np.linalg.norm(r))
        status, message = "ok", ""
        if residual > MATRIX_TOLERANCE:
            status, message = _approximate(residual, d, lo, hi)
        return d, status, message, iters, residual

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

    def _solve_matrix(self, p: _Point, target: MatrixTarget, obj: Objective):
        scale = np.array(p.s_hi)
        x_lo, x_hi = np.array(p.s_lo) / scale, np.ones(self.h)
        jac = p.jacobian
        b_t = target.compliance
        M = np.array([w * jac[i] * jac[j] for w, (i, j) in zip(_TRIU_W, _TRIU, strict=True)]) * scale
        t = np.array([w * b_t[i, j] for w, (i, j) in zip(_TRIU_W, _TRIU, strict=True)])
        norm = float(np.linalg.norm(t))
        Ms, ts = M / norm, t / norm
        notes = []
        try:
            x = self._qp.solve(Ms.T @ Ms, -Ms.T @ ts, None, None, None, None, x_lo, x_hi)
        except SolverError:  # rounding made proxsuite fail: the box-clipped least squares
            x = np.minimum(np.maximum(np.linalg.lstsq(Ms, ts, rcond=None)[0], x_lo), x_hi)
            notes.append("the QP solver failed: the clipped least-squares plan")
        iters = 1
        _, sv, vt = np.linalg.svd(Ms)
        rank = int(np.sum(sv > 1e-9 * sv[0]))
        if rank < self.h:  # the least-squares optima form a set: pick by the secondary objective
            E = vt[:rank]
            try:
                x, more = self._qp.sqp(
                    obj, E, E @ x, None, None, x_lo, x_hi, x, self.max_iterations, self.tolerance
                )
            except TimedOut as exc:  # every point of the box is stable in the joints model
                raise TimedOut(None if exc.best is None else 1.0 / (exc.best * scale)) from None
            except SolverError:  # the least-squares point found first, without the objective
                notes.append("the secondary objective was not optimised (the QP solver failed)")
            else:
                iters += more
        residual = float(np.linalg.norm(Ms @ x - ts))
        # a solver that failed leaves the plan unoptimised: approximate, never a quiet ok
        status, message = ("approximate" if notes else "ok"), "; ".join(notes)
        if residual > MATRIX_TOLERANCE:
            status, message = _approximate(residual, 1.0 / (x * scale), 1.0 / scale, 1.0 / (x_lo * scale))
            message = "; ".join([message, *notes])
        return (x * scale).tolist(), status, message, iters, residual

    # -- pressures and the forward model ---------------------------------------------------------
    def _finish(
        self, p: _Point, s, dirs, k_target, status, message, residual, iters, along="force", target=None
    ) -> PlanResult:
        joints = self.joints
        pmin, pmax = joints.p_min, joints.p_max
        pa, pb, torque, kq, kq_lo, kq_hi = [], [], [], [], [], []
        for i, (joint, iv, si) in enumerate(zip(joints.joints, p.intervals, s, strict=True)):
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
        if bc is not None:
            kc = cartesian_stiffness(bc)
            if dirs is not None:
                if along == "motion":
                    achieved = np.sum((dirs @ kc) * dirs, axis=1)
                elif len(dirs) == 1:
                    achieved = np.array([1.0 / float(dirs[0] @ bc @ dirs[0])])
                else:
                    achieved = 1.0 / np.sum((dirs @ bc) * dirs, axis=1)
            if isinstance(target, MatrixTarget):
                principal = ellipsoid_from_compliance(bc).stiffness
        elif status != "unstable":
            status, message = "unstable", _UNSTABLE
        if isinstance(target, MatrixTarget):
            target_principal = np.linalg.eigvalsh(target.stiffness)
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
            residual=residual,
            infeasible_joints=names,
            message=message,
            iterations=iters,
            stiffness_model=p.model,
            along=along,
            joint_space_stiffness=state.stiffness,
            min_eigenvalue=state.min_eigenvalue,
            band_force=p.band_force,
            principal_stiffness=principal,
            target_principal_stiffness=target_principal,
        )


def _moves_along(w: np.ndarray, jacobian: np.ndarray) -> bool:
    """Whether the hand can move along c, given w = J^T c [m/rad] (see SINGULAR_WEIGHT)."""
    return float(np.abs(w).max()) > SINGULAR_WEIGHT * float(np.abs(jacobian).max())


def _acting(w: np.ndarray, jacobian: np.ndarray) -> np.ndarray:
    """w = J^T c [m/rad] with the joints that cannot move the hand along c zeroed (|w_i| at
    most SINGULAR_WEIGHT of the Jacobian's largest entry: subnormal weights made NaN plans).

    Raises:
        SingularConfiguration: no joint moves the hand along c."""
    tiny = SINGULAR_WEIGHT * float(np.abs(jacobian).max())
    if not float(np.abs(w).max()) > tiny:
        raise SingularConfiguration(SINGULAR_DIRECTION)
    return np.where(np.abs(w) <= tiny, 0.0, w)


_UNSTABLE = (
    "no pressures give a stable equilibrium here: gravity and the hand load soften the arm more "
    "than the stiffest muscles stiffen it (K = diag(Kq) + H is not positive definite); the "
    "stiffest pressures are returned and no Cartesian stiffness is reported"
)


_REACHED_ON_MARGIN = (
    "the stability margin binds: the least-pressure plan that keeps it is stiffer than the "
    "target, so the target is planned on the margin, where least pressure is not a convex "
    "problem: these pressures are a local optimum"
)
_REACHED_UNOPTIMISED = (
    "the stability margin binds: the target is met on the margin, but the total pressure was "
    "not minimised (no strictly feasible start for the local solver)"
)


def _total_pressure(beta: np.ndarray, scale: float):
    """The total pressure beta.D / scale as a barrier objective: (value, gradient, Hessian)."""
    zero = np.zeros((beta.size, beta.size))

    def value(d: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        return float(beta @ d) / scale, beta / scale, zero

    return value


def _at_least(h: np.ndarray, w: np.ndarray, b: float):
    """The constraint phi(D)/b - 1 <= 0 (stiffness along w = J^T c at least 1/b [N/m]) with
    its gradient -y^2/b and Hessian 2 (y y^T o (D + H)^-1)/b (docs/model.md §5b)."""

    def g(d: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        phi, y, inv = compliance_along(d, h, w)
        return phi / b - 1.0, -(y * y) / b, 2.0 * np.outer(y, y) * inv / b

    return g


def _honest_status(achieved: float, k: float, converged: bool, margin: float) -> tuple[str, str]:
    """Status of a least-pressure plan along one direction whose stiffness is at least k [N/m]:
    ``ok`` when it meets k; ``saturated_low`` when the stability margin [N m/rad] keeps every
    plan stiffer; ``approximate`` when the solver stopped before its tolerance."""
    if not converged:
        return "approximate", (
            f"the solver stopped before its tolerance: {achieved:.6g} N/m along the target "
            f"direction for a target of {k:.6g} N/m"
        )
    if achieved > k * (1.0 + 1e-7):
        return "saturated_low", (
            f"target {k:.6g} N/m is below the softest plan that keeps the stability margin "
            f"({margin:g} N m/rad): {achieved:.6g} N/m"
        )
    return "ok", ""


def _approximate(residual: float, d, lo, hi) -> tuple[str, str]:
    at = []
    if np.any(d >= hi * (1.0 - 1e-9)):
        at.append("some joints at their stiffest")
    if np.any(d <= lo * (1.0 + 1e-9)):
        at.append("some joints at their softest")
    where = f" ({', '.join(at)})" if at else ""
    return "approximate", (
        "the target matrix is matched in the least-squares sense only: relative compliance "
        f"error {residual:.3g} (Frobenius){where}; a 4-joint arm sets only 4 of the 6 entries "
        "of a 3x3 stiffness; compare principal_stiffness with target_principal_stiffness"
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
