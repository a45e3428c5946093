"""What the routes call: the model and planners built once, and JSON <-> library translation.

Nothing here does maths: it converts request bodies into library calls (robot frame) and
library results into response dictionaries (the request's frame).
"""

from __future__ import annotations

import collections
import hashlib
import time
from collections.abc import Callable
from importlib import resources
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from exoserve import __version__
from exoserve.api import schemas
from exoserve.api.settings import ServiceSettings
from exoserve.deadline import Deadline, TimedOut, within
from exoserve.errors import InputError, ShapeError
from exoserve.model.config import DEFAULT_CONFIG, ExoConfig, WearerConfig, load_config
from exoserve.model.frames import (
    FRAMES,
    axes_from_robot,
    matrix_from_robot,
    matrix_to_robot,
    vector_from_robot,
    vector_to_robot,
)
from exoserve.model.wearer import SEGMENT_SOURCE, SUPPORT_MEANING, resolve_wearer, wearer_info
from exoserve.planning import targets
from exoserve.planning.guidance import Guide, GuidedPath, ValveModel
from exoserve.planning.hand_path import joints_of_hand_path
from exoserve.planning.planner import OBJECTIVES, Planner, PlanResult, Previous, TrajectoryPoint
from exoserve.planning.plans import STATUS_MEANINGS
from exoserve.planning.posture import ReferencePosture
from exoserve.planning.rate_limit import RateLimit
from exoserve.planning.render import Frame, Intent, Renderer, SessionState, ValveLead, copy_state
from exoserve.stiffness.exoskeleton import Exoskeleton
from exoserve.stiffness.inverse_dynamics import InverseDynamics
from exoserve.stiffness.joint_space import ALONG, STIFFNESS_MODELS

PLAN_FIELDS = frozenset(schemas.PlanResponse.model_fields)
RENDER_NEEDS_T = (
    "render: a rendering-session message needs t, the client's clock [s] (the valves' model and "
    "the velocity estimate count from it)"
)


class TooManyPoints(InputError):
    """A trajectory longer than the configured maximum."""


class TooMuchWork(InputError):
    """A request whose planning cost is above the configured budget."""


def truncated_message(done: int, n: int, elapsed: float, limit: float) -> str:
    """The ``message`` of a trajectory stopped at its time limit [s] after ``done`` of ``n``
    points and ``elapsed`` [s] of planning, with the points per request that would take about
    half of the limit."""
    per_request = max(1, int(0.5 * limit * done / max(elapsed, 1e-9)))
    split = (
        f"or send requests of at most {per_request} points"
        if done
        else "no point was planned within it: send fewer points per request, or raise the limit"
    )
    return (
        f"planning stopped at the time limit ({limit:g} s from the request's arrival, "
        f"EXOSERVE_MAX_REQUEST_SECONDS) after {done} of {n} points: points holds those {done}, "
        f"each as planned without the limit; to resume, send points[{done}:] again (with "
        "objective smooth, the last answer's pressures as previous; its points cost more than "
        f"their work units, as smooth points far from the one before do), {split}"
    )


# Work units of one point. One unit is about 0.1 ms of one core of the reference machine (a
# 2-core VM), an upper bound measured by bench/bench_costs.py for every kind: a min_pressure
# direction or band point costs 1 (0.015-0.07 ms batched), a matrix point 15 (1.3 ms), a motion
# target 150 (6-17 ms), a min_stiffness point 150 plus 25 per direction (16-47 ms). ``smooth``
# multiplies direction and band points by 10 (0.2-1 ms along a continuous path; a point far
# from the one before can take 30 ms: the request's time limit catches those); the other
# kinds plan smooth at their min_pressure cost.
POINT_COSTS = {"direction": 1.0, "band": 1.0, "matrix": 15.0, "min_stiffness": 150.0}
PER_DIRECTION_COST = 25.0
MOTION_COST = 150.0
SMOOTH_COST = 10.0
# A point with t is planned alone (within the valves' reach from the point before), not in a
# batch: at least this many units (a band point alone, 0.2-0.4 ms).
IN_REACH_COST = 5.0


def point_cost(target: schemas.Target, objective: str) -> float:
    """Work units of planning one point (see :data:`POINT_COSTS`)."""
    cost = POINT_COSTS[target.kind]
    if getattr(target, "along", "force") == "motion":
        cost = max(cost, MOTION_COST)
    if isinstance(target, schemas.MinStiffnessTarget):
        cost += PER_DIRECTION_COST * len(target.directions)
    if objective == "smooth" and target.kind in ("direction", "band"):
        cost *= SMOOTH_COST
    return cost


class TrajectoryJob:
    """A checked trajectory, planned in slices (so that the route can stop between them).

    The slices depend on the request alone (its points' work units), never on how long they
    took: a trajectory's answers are the same on an idle and on a loaded machine (given a
    ``deadline_ms`` its points do not reach). Past the request's time limit the job stops,
    :attr:`truncated`, with the points of the slices it finished (a slice cut short is
    dropped: its points would not be the ones planned without the limit)."""

    # Each slice is SLICE_WORK units (1000 min_pressure band points, ~15 ms, in one slice;
    # 100 smooth ones, ~20-100 ms): the route checks for a client gone between slices.
    SLICE_WORK = 1024.0

    def __init__(
        self,
        planner: Planner,
        points: list[TrajectoryPoint],
        req: schemas.TrajectoryRequest,
        cost: float,
        point_seconds: float,
        seconds: float,
        max_rate: float | None = None,
        limit: float | None = None,
        guide: Guide | None = None,
    ) -> None:
        """``point_seconds``: each point's deadline [s]; ``seconds``: the time left of the
        request's limit [s] (counted from its arrival); ``max_rate``: the valves' rate limit
        [kPa/s], for points with ``t``; ``limit``: the whole time limit [s] (its message),
        default ``seconds``; ``guide``: mode ``guide``'s planner of the whole path
        (:mod:`exoserve.planning.guidance`), point by point."""
        self.planner = planner
        self.guide = guide
        self.max_rate = max_rate
        self.times = [p.t for p in req.points]
        self.timed = any(t is not None for t in self.times)  # planned point by point, in reach
        self.command: Previous | None = None  # the last point's pressures [kPa] ...
        self.command_t: float | None = None  # ... and its t [s]
        self.point_seconds = point_seconds
        self.limit = seconds if limit is None else limit
        self.until = Deadline(seconds)
        self.points = points
        self.req = req
        self.previous = to_previous(req.previous)
        self.statuses: collections.Counter[str] = collections.Counter()  # of the points planned
        self.done = 0  # points planned so far
        self.seconds = 0.0  # planning time so far [s]
        self.truncated = False  # stopped at the time limit: done is where to resume
        per_point = cost / len(points) if points else 1.0  # cost: work units of the whole job
        self._size = max(1, int(self.SLICE_WORK / per_point))

    @property
    def finished(self) -> bool:
        """Every point planned, or stopped at the time limit (:attr:`truncated`)."""
        return self.truncated or self.done == len(self.points)

    @property
    def message(self) -> str | None:
        """What a truncated answer says (None when not truncated)."""
        if not self.truncated:
            return None
        return truncated_message(self.done, len(self.points), self.seconds, self.limit)

    def answer(self, points: list[dict]) -> dict:
        """The trajectory answer of ``points`` (the answers of every slice planned)."""
        out = {
            "points": points,
            "truncated": self.truncated,
            "resume_from": self.done if self.truncated else None,
            "message": self.message,
        }
        if self.guide is not None:
            out["guide"] = guide_answer(self.guide, self.done)
        return out

    def plan_next(self) -> list[dict]:
        """Plan the next slice (:attr:`SLICE_WORK` units); :attr:`done` counts the points.
        At the time limit: no answers, :attr:`truncated` set (the slice cut short dropped,
        but for points with ``t``: those planned whole before the limit are kept)."""
        if self.until.expired():
            self.truncated = True
            return []
        chunk = slice(self.done, min(self.done + self._size, len(self.points)))
        t0 = time.perf_counter()
        kept: list[PlanResult] = []  # points with t planned before the limit
        try:
            with within(self.until):  # every point also within its own deadline
                answers = self.plan_chunk(chunk, kept)
        except TimedOut:
            answers = self._answers(kept)
            self.truncated = True
        self.done += len(answers)
        self.seconds += time.perf_counter() - t0
        return answers

    def plan_chunk(self, chunk: slice, kept: list[PlanResult] | None = None) -> list[dict]:
        """Plan the points of ``chunk``; with ``smooth`` from the previous slice's last answer.
        Errors name the point's index in the whole trajectory. Points with ``t`` are planned
        one by one into ``kept`` (what a time limit leaves of the slice)."""
        req = self.req
        if self.guide is not None:
            return self._answers(self._guided(chunk, [] if kept is None else kept))
        if self.timed:
            return self._answers(self._plan_in_reach(chunk, [] if kept is None else kept))
        try:
            results = self.planner.plan_trajectory(
                self.points[chunk],
                req.objective,
                self.previous,
                req.stiffness_model,
                req.pressure_weight,
                self.point_seconds,
            )
        except InputError as exc:
            msg = str(exc)
            if msg.startswith("point "):
                index, _, rest = msg[len("point ") :].partition(":")
                if index.isdigit():
                    exc.args = (f"point {int(index) + chunk.start}:{rest}",)
            raise
        if results:  # smooth's reference; for either objective what a cut point stays near
            self.previous = Previous(results[-1].pressure_a, results[-1].pressure_b)
        return self._answers(results)

    def _plan_in_reach(self, chunk: slice, results: list[PlanResult]) -> list[PlanResult]:
        """The points of ``chunk`` one by one, into ``results``: a point with ``t`` after a
        point with ``t`` asks for no more change from that point's pressures than the valves
        make in between (status ``rate_limited`` where that binds). Each point's deadline ends
        with the request's time limit at the latest; a point that ends past it is dropped
        (its plan may have been cut by the limit) and :class:`TimedOut` raised."""
        req = self.req
        for i in range(chunk.start, chunk.stop):
            if self.until.expired():  # the request's time limit, between points
                raise TimedOut(done=i - chunk.start)
            pt, t = self.points[i], self.times[i]
            reach = None
            if t is not None and self.command is not None and self.command_t is not None:
                assert self.max_rate is not None
                reach = RateLimit(self.command, t - self.command_t, self.max_rate)
            try:
                res = self.planner.plan(
                    pt.q,
                    pt.target,
                    pt.hand_force,
                    req.objective,
                    # smooth's reference; for either objective what a cut answer stays near
                    self.previous if req.objective == "smooth" else (self.command or self.previous),
                    req.stiffness_model,
                    req.pressure_weight,
                    min(self.point_seconds, max(self.until.remaining(), 0.0)),
                    reach,
                )
            except InputError as exc:
                exc.args = (f"point {i}: {exc}",)
                raise
            if self.until.expired():
                raise TimedOut(done=i - chunk.start)
            self.command, self.command_t = Previous(res.pressure_a, res.pressure_b), t
            if req.objective == "smooth":
                self.previous = self.command
            results.append(res)
        return results

    def _guided(self, chunk: slice, results: list[PlanResult]) -> list[PlanResult]:
        """Mode ``guide``: the points of ``chunk`` by the path's :class:`Guide` (each plan on
        its work budget, never cut by the clock), into ``results``; the request's time limit
        is checked between points (:class:`TimedOut`)."""
        assert self.guide is not None
        for i in range(chunk.start, chunk.stop):
            if self.until.expired():
                raise TimedOut(done=i - chunk.start)
            results.append(self.guide.step().plan)
        return results

    def _answers(self, results: list[PlanResult]) -> list[dict]:
        req = self.req
        self.statuses.update(r.status for r in results)
        keep = req.fields
        if keep is None:
            return [plan_response(r, req.frame) for r in results]
        if all(k in _PLAN_ATTRIBUTES for k in keep):  # compact answers: no frame conversions
            names = [(k, _PLAN_ATTRIBUTES[k]) for k in keep]
            return [{k: getattr(r, a) for k, a in names} for r in results]
        return [{k: a[k] for k in keep} for a in (plan_response(r, req.frame) for r in results)]


def guide_answer(guide: Guide, n: int) -> dict:
    """The ``guide`` part of a guided trajectory's answer for its first n points: times
    [s], commands [kPa], the feedforward [N m] (the last point's command: its own plan)."""
    a, b = guide.commands()
    return {
        "t": [p.t for p in guide.points[:n]],
        "q": guide.path.q[:n].tolist(),
        "command_a": a[:n].tolist(),
        "command_b": b[:n].tolist(),
        "torque_feedforward": [p.feedforward.tolist() for p in guide.points[:n]],
        "valve_lead": guide.valve_lead,
        "clipped_commands": guide.clipped,
    }


def _vec(v: list[float], frame: str) -> np.ndarray:
    return vector_to_robot(np.array(v), frame)


def _optional_vec(v: list[float] | None, frame: str) -> np.ndarray | None:
    return None if v is None else _vec(v, frame)


def to_target(t: schemas.Target, frame: str) -> targets.Target:
    """A request target as a library target in the robot frame (errors name ``target``)."""
    try:
        return _to_target(t, frame)
    except InputError as exc:
        exc.args = (f"target.{exc}",)
        raise


def _target_key(t: schemas.Target) -> tuple | None:
    """A band or direction target's values, as a key: a trajectory's points often share one
    target (the band's anchor stays put), converted and checked once. None for the others."""
    if isinstance(t, schemas.BandTarget):
        return ("band", *t.anchor, t.stiffness, t.rest_length, t.along)
    if isinstance(t, schemas.DirectionTarget):
        return ("direction", *t.direction, t.stiffness, t.along)
    return None


def _to_target(t: schemas.Target, frame: str) -> targets.Target:
    if isinstance(t, schemas.DirectionTarget):
        return targets.DirectionTarget(_vec(t.direction, frame), t.stiffness, t.along)
    if isinstance(t, schemas.BandTarget):
        return targets.BandTarget(_vec(t.anchor, frame), t.stiffness, t.rest_length, t.along)
    if isinstance(t, schemas.MatrixTarget):
        return targets.MatrixTarget(matrix_to_robot(np.array(t.stiffness), frame))
    if len(t.directions) != len(t.stiffness):
        raise ShapeError(
            f"directions has {len(t.directions)} entries but stiffness has "
            f"{len(t.stiffness)}: give one stiffness per direction"
        )
    dirs = np.array(t.directions)
    if frame != "robot":
        dirs = np.array([vector_to_robot(d, frame) for d in dirs])
    return targets.MinStiffnessTarget(dirs, np.array(t.stiffness))


def _matrix(m: np.ndarray | None, frame: str) -> np.ndarray | None:
    return None if m is None else matrix_from_robot(m, frame)


def to_wearer(cfg: ExoConfig, w: str | schemas.Wearer | None) -> str | WearerConfig | None:
    """A request's wearer as the model's: a profile name or None as they are; a wearer's fields
    over its ``profile``'s, checked.

    Raises:
        InputError: an unknown profile, a missing field with no profile, or a value out of range."""
    if w is None or isinstance(w, str):
        return w
    given = w.model_dump(exclude_none=True, exclude={"profile"})
    base: dict = {}
    if w.profile is not None:
        profile = resolve_wearer(cfg, w.profile)
        if profile is None:
            raise InputError(f"wearer.profile: {w.profile!r} is the empty exo; name a wearer's profile")
        base = profile.model_dump()
    try:
        return WearerConfig.model_validate({**base, **given})
    except ValidationError as exc:
        err = exc.errors(include_url=False, include_input=False)[0]
        where = ".".join(str(p) for p in err["loc"])
        hint = "" if w.profile is not None else " (name a profile, or give every field)"
        raise InputError(f"wearer.{where}: {err['msg']}{hint}") from None


def to_previous(p: schemas.Previous | None) -> Previous | None:
    if p is None:
        return None
    return Previous(np.array(p.pressure_a), None if p.pressure_b is None else np.array(p.pressure_b))


# Answer fields that are a PlanResult attribute as they are (no frame, no derived value); the
# others are written by plan_response.
_PLAN_ATTRIBUTES = {
    "status": "status",
    "stiffness_model": "stiffness_model",
    "along": "along",
    "min_eigenvalue": "min_eigenvalue",
    "joint_space_stiffness": "joint_space_stiffness",
    "principal_stiffness": "principal_stiffness",
    "target_principal_stiffness": "target_principal_stiffness",
    "message": "message",
    "pressure_a": "pressure_a",
    "pressure_b": "pressure_b",
    "joint_torque": "joint_torque",
    "torque_command": "torque_command",
    "joint_stiffness": "joint_stiffness",
    "joint_stiffness_min": "stiffness_min",
    "joint_stiffness_max": "stiffness_max",
    "achieved_along": "achieved_along",
    "target_along": "target_along",
    "residual": "residual",
    "uncapped_status": "uncapped_status",
}


def plan_response(r: PlanResult, frame: str) -> dict:
    """A :class:`PlanResult` as the v1 plan answer, Cartesian quantities in ``frame`` (NumPy
    arrays are written as JSON arrays by the response encoder)."""
    single = r.directions is not None and r.directions.shape[0] == 1
    achieved = r.achieved_along
    answer = {k: getattr(r, a) for k, a in _PLAN_ATTRIBUTES.items()}
    answer.update(
        stable=r.cartesian_compliance is not None,
        band_force=None if r.band_force is None else vector_from_robot(r.band_force, frame),
        cartesian_stiffness=_matrix(r.cartesian_stiffness, frame),
        cartesian_compliance=_matrix(r.cartesian_compliance, frame),
        position=vector_from_robot(r.position, frame),
        achieved_stiffness=float(achieved[0]) if single and achieved is not None else None,
        target_stiffness=float(r.target_along[0]) if single and r.target_along is not None else None,
        direction=vector_from_robot(r.directions[0], frame) if single and r.directions is not None else None,
        infeasible_joints=list(r.infeasible_joints),
    )
    return answer


def parameters_sha256(path) -> str:
    """SHA-256 of the parameter file's bytes (the packaged default when ``path`` is None)."""
    if path is None:
        data = resources.files("exoserve.data").joinpath(DEFAULT_CONFIG).read_bytes()
    else:
        data = Path(path).read_bytes()
    return hashlib.sha256(data).hexdigest()


class Service:
    """The exoskeleton and one planner per arm, built once per process; with a wearer other than
    the parameter file's default, its own exoskeleton and planners, built on first use and kept
    (at most ``max_wearer_models``, least recently used dropped: a stream or trajectory with a
    per-request wearer builds its models once, not per frame)."""

    def __init__(self, settings: ServiceSettings) -> None:
        self.settings = settings
        cfg = load_config(settings.config)
        self.exo = Exoskeleton.with_wearer(cfg, None)  # the [wearer] default (none: the empty exo)
        self.parameters_sha256 = parameters_sha256(settings.config)
        self.planners = self._planners(self.exo)
        self._by_wearer: collections.OrderedDict[WearerConfig, tuple[Exoskeleton, dict[str, Planner]]]
        self._by_wearer = collections.OrderedDict()
        # built at an arm's (and wearer's) first rendering session
        self.renderers: dict[tuple[str, WearerConfig | None], Renderer] = {}
        self.model_info = self._model_info()
        # called with (arm, q [rad], target, PlanResult) after each single plan: the live viewer
        self.tap: Callable[[str, np.ndarray, targets.Target, PlanResult], None] | None = None

    # -- endpoints ------------------------------------------------------------------------------
    def _exo(self, wearer: str | schemas.Wearer | None) -> Exoskeleton:
        """The exoskeleton of a request's ``wearer`` (see :meth:`with_wearer`)."""
        return self.with_wearer(to_wearer(self.exo.config, wearer))[0]

    def kinematics(self, req: schemas.KinematicsRequest) -> dict:
        kin = self._exo(req.wearer).arm(req.arm).kinematics(np.array(req.q))
        return {
            "position": vector_from_robot(kin.position, req.frame).tolist(),
            "jacobian": vector_from_robot(kin.jacobian, req.frame).tolist(),
            "gravity_torque": kin.gravity.tolist(),
        }

    def stiffness(self, req: schemas.StiffnessRequest) -> dict:
        arm = self._exo(req.wearer).arm(req.arm)
        frame = req.frame
        force = self.planners[req.arm].check_hand_force(_optional_vec(req.hand_force, frame))
        st = arm.stiffness(req.q, req.pressure_a, req.pressure_b, force, req.stiffness_model)
        forces = arm.joints.forces(req.q, req.pressure_a, req.pressure_b)
        bundle_k = arm.joints.bundle_stiffnesses(req.q, req.pressure_a, req.pressure_b)
        ell = st.ellipsoid
        ellipsoid = None
        if ell is not None:
            axes = axes_from_robot(ell.axes, frame)
            ellipsoid = {"stiffness": ell.stiffness.tolist(), "axes": axes.tolist()}
        return {
            "status": "ok" if st.stable else "unstable",
            "stable": st.stable,
            "stiffness_model": st.stiffness_model,
            "joint_space_stiffness": st.joint_space_stiffness,
            "gravity_stiffness": st.gravity_stiffness,
            "load_stiffness": st.load_stiffness,
            "min_eigenvalue": st.min_eigenvalue,
            "joint_torque": st.joint_torque.tolist(),
            "joint_stiffness": st.joint_stiffness.tolist(),
            "cartesian_compliance": _matrix(st.cartesian_compliance, frame),
            "cartesian_stiffness": _matrix(st.cartesian_stiffness, frame),
            "ellipsoid": ellipsoid,
            "bundle_force_a": forces[:, 0].tolist(),
            "bundle_force_b": forces[:, 1].tolist(),
            "bundle_stiffness_a": bundle_k[:, 0].tolist(),
            "bundle_stiffness_b": bundle_k[:, 1].tolist(),
        }

    def deadline_seconds(self, deadline_ms: float | None) -> float:
        """A request's plan deadline [s]: its ``deadline_ms`` [ms] (shorter or longer than the
        service's ``plan_deadline_ms``, up to ``max_deadline_ms``), by default
        ``plan_deadline_ms``.

        Raises:
            InputError: a ``deadline_ms`` above ``max_deadline_ms``."""
        settings = self.settings
        if deadline_ms is None:
            return settings.plan_deadline_ms * 1e-3
        limit = settings.deadline_limit_ms
        if deadline_ms > limit:
            raise InputError(
                f"deadline_ms must be at most {limit:g} ms, the service's max_deadline_ms "
                f"(EXOSERVE_MAX_DEADLINE_MS; see /v1/model limits), got {deadline_ms:g}; the "
                f"default is plan_deadline_ms ({settings.plan_deadline_ms:g} ms)"
            )
        return deadline_ms * 1e-3

    def deadline(self, deadline_ms: float | None) -> Deadline:
        """A plan's :class:`~exoserve.deadline.Deadline`, counted from now (see
        :meth:`deadline_seconds`)."""
        return Deadline(self.deadline_seconds(deadline_ms))

    def plan(
        self,
        req: schemas.PlanRequest,
        previous: Previous | None = None,
        deadline: Deadline | None = None,
        since: tuple[Previous, float] | None = None,
    ) -> tuple[dict, PlanResult]:
        """The plan answer, and the raw result (the stream keeps it for ``smooth``).
        ``deadline``: the plan's, started when the request arrived; default: from now, of the
        request's ``deadline_ms`` or the service's ``plan_deadline_ms``. ``previous``: the last
        answer's pressures [kPa] (a stream's, on the arm), used where the request has no
        ``previous``: smooth's reference, and for either objective the command a plan cut at
        its deadline stays within one frame of the valves of. ``since``: the last commanded
        pressures [kPa] and the time until these apply [s]: the plan asks for no more change
        than the valves make in that time (status ``rate_limited`` where that binds; a cut
        plan stays within that reach, status ``timed_out``)."""
        planner = self._planner(req.arm, to_wearer(self.exo.config, req.wearer))
        target = to_target(req.target, req.frame)
        res = planner.plan(
            np.array(req.q),
            target,
            _optional_vec(req.hand_force, req.frame),
            req.objective,
            to_previous(req.previous) or previous,
            req.stiffness_model,
            req.pressure_weight,
            deadline if deadline is not None else self.deadline(req.deadline_ms),
            None if since is None else self.rate_limit(*since),
        )
        if self.tap is not None:  # the live viewer: it stores a reference, draws elsewhere
            self.tap(req.arm, np.array(req.q), target, res)
        return plan_response(res, req.frame), res

    def plan_fallback(
        self,
        req: schemas.PlanRequest,
        previous: Previous | None = None,
        since: tuple[Previous, float] | None = None,
    ) -> tuple[dict, PlanResult]:
        """The answer for a plan whose lane missed its deadline, computed here with no solver
        and no deadline check (a fraction of a millisecond): status ``timed_out``, one frame
        of the valves from the known previous command toward the least-pressure holding plan,
        or that plan where none is known (:meth:`~exoserve.planning.planner.Planner.fallback`).
        ``previous`` and ``since`` mean what they mean for :meth:`plan`: the request's
        ``previous`` [kPa], else ``previous`` (the stream's last answer on the arm), over one
        frame; ``since`` (the last commanded pressures [kPa], the time until these apply [s])
        first.

        Raises:
            InputError and its children (as :meth:`plan`)."""
        planner = self._planner(req.arm, to_wearer(self.exo.config, req.wearer))
        res = planner.fallback(
            np.array(req.q),
            to_target(req.target, req.frame),
            _optional_vec(req.hand_force, req.frame),
            req.objective,
            to_previous(req.previous) or previous,
            req.stiffness_model,
            None if since is None else self.rate_limit(*since),
        )
        return plan_response(res, req.frame), res

    def renderer(self, arm: str, wearer: str | WearerConfig | None = None) -> Renderer:
        """The arm's rendering-session step (:mod:`exoserve.planning.render`) for ``wearer`` (as
        :meth:`with_wearer`), with the parameter file's valves (``[valves]``, ``[pressure]``),
        frame (``[controller] frame_rate``), sensed pose's age (``[controller] sensor_delay``)
        and joint damping (``[dynamics]``), as the simulation's ``render`` controller has them.
        Its inverse dynamics is the whole arm's (a wearer's full inertia), as in the simulation.
        Built once per arm and wearer (the wearer's models are cached as :meth:`with_wearer`)."""
        exo, planners = self.with_wearer(wearer)
        exo.arm(arm)  # raises UnknownArm
        planner = planners[arm]
        key = (arm, exo.wearer)
        found = self.renderers.get(key)
        if found is None or found.planner is not planner:
            cfg = exo.config
            lead = ValveLead(
                cfg.valves.time_constant, cfg.valves.max_rate, cfg.pressure.min_kpa, cfg.pressure.max_kpa
            )
            dynamics = InverseDynamics(exo.arm(arm).dynamics, cfg.dynamics.joint_damping)
            found = Renderer(
                planner,
                1.0 / cfg.controller.frame_rate,
                lead,
                sensor_delay=cfg.controller.sensor_delay,
                dynamics=dynamics,
                reach_slack=cfg.controller.reach_slack,
                posture_iterations=cfg.controller.posture_iterations,
                posture_tolerance=cfg.controller.posture_tolerance,
                feedforward_share=cfg.controller.feedforward_share,
                observer_reserve=cfg.controller.observer_reserve,
                observer_horizon=cfg.controller.observer_horizon,
                max_joint_speed=cfg.controller.max_joint_speed,
            )
            self.renderers[key] = found
            while len(self.renderers) > 2 * (self.settings.max_wearer_models + 1):
                self.renderers.pop(next(iter(self.renderers)))
        return found

    def render(
        self, req: schemas.StreamRequest, state: SessionState | None, deadline: Deadline | None = None
    ) -> tuple[dict, PlanResult, SessionState]:
        """A rendering-session message (``req.render`` set): the answer (pressure_a, pressure_b
        the valves' command [kPa]; ``render`` the plan it leads to), the plan, and the session's
        state after it. ``state``: the arm's session before it (None: this message opens it; it
        is not changed). ``deadline``: as :meth:`plan` (both plans of an opening message).

        Raises:
            InputError: no t, t not after the session's last, a posture or q out of range, a
                posture on a message that does not open the session, a hand motion that leaves
                the workspace (:meth:`Renderer.step`), and as :meth:`plan`."""
        frame = req.render
        if frame is None:
            raise ValueError("Service.render needs a message with render")
        if req.t is None:
            raise InputError(RENDER_NEEDS_T)
        renderer = self.renderer(req.arm, to_wearer(self.exo.config, req.wearer))
        target = to_target(req.target, req.frame)
        options = {
            "hand_force": _optional_vec(req.hand_force, req.frame),
            "objective": req.objective,
            "previous": to_previous(req.previous),
            "stiffness_model": req.stiffness_model,
            "pressure_weight": req.pressure_weight,
            "deadline": deadline if deadline is not None else self.deadline(req.deadline_ms),
        }
        opened = state is None or frame.restart
        if opened:
            start = req.q if frame.posture is None else frame.posture
            try:
                state = renderer.open(target, np.array(start), **options)
            except InputError as exc:
                if frame.posture is not None:
                    exc.args = (f"render.posture: {exc}",)
                raise
        else:
            assert state is not None
            if frame.posture is not None:  # it would be ignored: only an opening sets the reference
                raise InputError(
                    f"render.posture: the {req.arm} arm's session is open and keeps the reference "
                    "posture it opened with; send render.restart: true to open it anew at this "
                    "posture, or leave posture out"
                )
            if state.t_last is not None and not req.t > state.t_last:
                raise InputError(
                    f"t: {req.t:g} s is not after the rendering session's last t on the {req.arm} "
                    f"arm ({state.t_last:g} s): t must increase from one message to the next "
                    "(render.restart opens the session anew)"
                )
            state = copy_state(state)  # the caller's stays as it was if this one fails
        intent = None
        if frame.hand_velocity is not None or frame.hand_acceleration is not None:
            acceleration = _optional_vec(frame.hand_acceleration, req.frame)
            intent = Intent(
                req.t if frame.intent_t is None else frame.intent_t,
                _optional_vec(frame.hand_velocity, req.frame),
                np.zeros(3) if acceleration is None else acceleration,
            )
        qd = None if frame.qd is None else np.array(frame.qd)
        step = renderer.step(
            state, target, Frame(req.t, np.array(req.q), qd, intent, frame.injected_energy), **options
        )
        answer = plan_response(step.plan, req.frame)
        if step.notes:
            answer["message"] = "; ".join(filter(None, (answer.get("message"), *step.notes)))
        answer["pressure_a"], answer["pressure_b"] = step.command_a.tolist(), step.command_b.tolist()
        answer["render"] = {
            "plan_pressure_a": step.plan.pressure_a.tolist(),
            "plan_pressure_b": step.plan.pressure_b.tolist(),
            "q_ref": step.q_ref.tolist(),
            "feedforward_torque": step.feedforward.tolist(),
            "alpha": step.alpha,
            "damping": step.damping,
            "opened": opened,
        }
        if self.tap is not None:
            self.tap(req.arm, step.q_ref, target, step.plan)
        return answer, step.plan, state

    def rate_limit(self, previous: Previous, dt: float) -> RateLimit:
        """The valves' reach in ``dt`` [s] from the ``previous`` commanded pressures [kPa]
        (the parameter file's ``[valves] max_rate``)."""
        return RateLimit(previous, dt, self.exo.config.valves.max_rate)

    def trajectory_job(self, req: schemas.TrajectoryRequest, seconds: float | None = None) -> TrajectoryJob:
        """Check a trajectory request (length, budget, every point) and prepare its points;
        :mod:`exoserve.api.bulk` plans the job slice by slice. ``seconds``: the time left of its
        limit [s]; default ``max_request_seconds``."""
        point_seconds = self.deadline_seconds(req.deadline_ms)
        limit = self.settings.max_trajectory_points
        if len(req.points) > limit:
            raise TooManyPoints(
                f"points: {len(req.points)} points, at most {limit} per request "
                "(EXOSERVE_MAX_TRAJECTORY_POINTS); split the trajectory"
            )
        cost = sum(
            point_cost(p.target, req.objective)
            if p.t is None
            else max(IN_REACH_COST, point_cost(p.target, req.objective))
            for p in req.points
        )
        budget = self.settings.max_request_cost
        if cost > budget:
            per_point = cost / len(req.points)
            raise TooMuchWork(
                f"points: this trajectory costs {cost:.0f} work units, at most {budget:.0f} per "
                f"request (EXOSERVE_MAX_REQUEST_COST; a min_pressure band or direction point costs "
                f"1, smooth x{SMOOTH_COST:g}, the other kinds more, see /v1/model): split it into "
                "requests of at most "
                f"{max(1, int(budget // per_point))} points (with objective smooth, pass the last "
                "answer's pressures as the next request's previous)"
            )
        if req.fields is not None:
            unknown = sorted(set(req.fields) - PLAN_FIELDS)
            if unknown:
                raise InputError(
                    f"fields: {len(unknown)} unknown field name(s); use names of the plan answer: "
                    f"{sorted(PLAN_FIELDS)}"
                )
        last_t = None
        for i, p in enumerate(req.points):  # t increases (points without t are not limited)
            if p.t is not None:
                if last_t is not None and not p.t > last_t[1]:
                    raise InputError(
                        f"points[{i}].t: {p.t:g} s is not after points[{last_t[0]}].t = "
                        f"{last_t[1]:g} s: t must increase along the trajectory"
                    )
                last_t = (i, p.t)
        planner = self._planner(req.arm, to_wearer(self.exo.config, req.wearer))
        qs = self._joint_angles(req, planner)
        pts = []
        converted: dict[tuple, targets.Target] = {}  # one conversion per distinct target (frozen)
        for i, p in enumerate(req.points):
            try:
                key = _target_key(p.target)
                target = converted.get(key) if key is not None else None
                if target is None:
                    target = to_target(p.target, req.frame)
                    if key is not None:
                        converted[key] = target
                pts.append(TrajectoryPoint(qs[i], target, _optional_vec(p.hand_force, req.frame)))
            except InputError as exc:
                exc.args = (f"point {i}: {exc}",)
                raise
        time_limit = self.settings.max_request_seconds
        left = time_limit if seconds is None else seconds
        max_rate = self.exo.config.valves.max_rate
        if req.mode != "guide" and "valve_lead" in req.model_fields_set:
            raise InputError("valve_lead: only mode guide leads the valves; set mode: guide, or leave it out")
        guide = self._guide(req, pts, planner) if req.mode == "guide" else None
        return TrajectoryJob(planner, pts, req, cost, point_seconds, left, max_rate, time_limit, guide)

    def _joint_angles(self, req: schemas.TrajectoryRequest, planner: Planner) -> list[np.ndarray]:
        """Each point's joint angles [rad]: its q, or (mode guide) the inverse kinematics of its
        hand position toward the request's posture (:mod:`exoserve.planning.hand_path`).

        Raises:
            InputError: a point with neither q nor hand, or both, or hand outside mode guide; a
                hand position out of reach; a jump between points."""
        by_hand = [i for i, p in enumerate(req.points) if p.hand is not None]
        for i, p in enumerate(req.points):
            if p.hand is not None and req.mode != "guide":
                raise InputError(f"points[{i}].hand: hand positions are for mode guide; give q [rad]")
            if p.hand is not None and p.q is not None:
                raise InputError(f"points[{i}]: give q [rad] or hand [m], not both")
            if p.hand is None and p.q is None:
                raise InputError(
                    f"points[{i}].q: give the joint angles q [rad]"
                    + (" or the hand position hand [m]" if req.mode == "guide" else "")
                )
        if req.posture is not None and req.mode != "guide":
            raise InputError("posture: the preferred posture is for mode guide's hand positions")
        if not by_hand:
            return [np.array(p.q, float) for p in req.points]
        joints = planner.arm.joints
        if req.posture is not None:
            preferred = np.array(req.posture, float)
            if np.any(preferred < joints.qmin) or np.any(preferred > joints.qmax):
                raise InputError(
                    f"posture: {np.round(np.degrees(preferred), 3).tolist()} deg is outside the actuation "
                    f"ranges {np.round(np.degrees(joints.qmin), 3).tolist()} .. "
                    f"{np.round(np.degrees(joints.qmax), 3).tolist()} deg"
                )
        elif req.points[0].q is not None:
            preferred = np.array(req.points[0].q, float)
        else:
            preferred = 0.5 * (joints.qmin + joints.qmax)
        hands = np.array([_vec(p.hand, req.frame) if p.hand is not None else np.zeros(3) for p in req.points])
        fixed = {i: np.array(p.q, float) for i, p in enumerate(req.points) if p.q is not None}
        q = joints_of_hand_path(
            ReferencePosture(planner.arm, preferred),
            hands,
            preferred,
            self.exo.config.planning.guide_max_joint_step,
            fixed,
        )
        return list(q)

    def _guide(self, req: schemas.TrajectoryRequest, pts: list[TrajectoryPoint], planner: Planner) -> Guide:
        """Mode ``guide``'s planner of the request's path (checked: t on every point, no
        hand_force, no previous or pressure_weight, at least three points, no band).

        Raises:
            InputError and its children."""
        ignored = {  # fields a guided path does not use: refused, not silently dropped
            "previous": "the first point's valves are taken to be at its plan (start from rest there)",
            "pressure_weight": "a guided point is planned with the parameter file's weight",
        }
        for name, why in ignored.items():
            if getattr(req, name) is not None:
                raise InputError(f"{name}: mode guide does not take it ({why}); leave {name} out")
        for i, p in enumerate(req.points):
            if p.t is None:
                raise InputError(f"points[{i}].t: mode guide needs t [s] on every point (a timed path)")
            if p.hand_force is not None:
                raise InputError(
                    f"points[{i}].hand_force: mode guide holds the arm on the path; leave hand_force out"
                )
        cfg = self.exo.config
        shortest = cfg.planning.guide_min_interval
        for i in range(1, len(req.points)):
            gap = req.points[i].t - req.points[i - 1].t  # type: ignore[operator]
            if gap < shortest:
                raise InputError(
                    f"points[{i}].t: {gap:g} s after points[{i - 1}].t; a guided path's points must be "
                    f"at least {shortest:g} s apart (the parameter file's [planning] guide_min_interval: "
                    "its velocities and accelerations are differences of q over t): spread t"
                )
        valves = ValveModel(
            cfg.valves.time_constant, cfg.valves.max_rate, cfg.pressure.min_kpa, cfg.pressure.max_kpa
        )
        path = GuidedPath(
            np.array([p.t for p in req.points], float),
            np.array([p.q for p in pts]),
            [p.target for p in pts],
        )
        guide = Guide(
            planner,
            InverseDynamics(planner.arm.dynamics, cfg.dynamics.joint_damping),  # the whole arm's inertia
            valves,
            path,
            valve_lead=req.valve_lead,
            stiffness_model=req.stiffness_model,
            objective=req.objective,
        )
        limits = (
            (guide.qd, cfg.planning.guide_max_joint_speed, "velocity", "rad/s", "guide_max_joint_speed"),
            (
                guide.qdd,
                cfg.planning.guide_max_joint_acceleration,
                "acceleration",
                "rad/s^2",
                "guide_max_joint_acceleration",
            ),
        )
        # The point where the path is furthest beyond a limit (the differences of a glitch peak
        # at it, their first excess is beside it)
        worst = max(
            (
                (float(np.max(np.abs(m) / lim)), m, lim, what, unit, setting)
                for m, lim, what, unit, setting in limits
            ),
            key=lambda x: x[0],
        )
        ratio, motion, limit, what, unit, setting = worst
        if ratio > 1.0:
            i, j = (int(x) for x in np.unravel_index(int(np.argmax(np.abs(motion))), motion.shape))
            raise InputError(
                f"points[{i}]: the path's {what} at {planner.arm.joint_names[j]} is "
                f"{motion[i, j]:.4g} {unit} at t = {path.t[i]:g} s, beyond the parameter file's "
                f"[planning] {setting} ({limit:g} {unit}, assumed): a glitch in the path (a point's q "
                "or hand off), or points too close in t for their change; smooth the path or spread t"
            )
        return guide

    @staticmethod
    def _planners(exo: Exoskeleton) -> dict[str, Planner]:
        cfg = exo.config
        return {
            name: Planner(arm, cfg.limits, cfg.planning, valves=cfg.valves, controller=cfg.controller)
            for name, arm in exo.arms.items()
        }

    def with_wearer(self, wearer: str | WearerConfig | None) -> tuple[Exoskeleton, dict[str, Planner]]:
        """The exoskeleton and planners for ``wearer``: a profile name of the parameter file
        (``none``: the empty exo), a wearer, or None for the parameter file's default. Built
        once per distinct wearer and kept (``max_wearer_models``, least recently used dropped).

        Raises:
            InputError: an unknown profile or a cuff off its link."""
        resolved = resolve_wearer(self.exo.config, wearer)
        if resolved == self.exo.wearer:
            return self.exo, self.planners
        cache = self._by_wearer
        hit = cache.get(resolved)  # type: ignore[arg-type]
        if hit is not None:
            cache.move_to_end(resolved)  # type: ignore[arg-type]
            return hit
        exo = Exoskeleton(self.exo.config, resolved)
        built = (exo, self._planners(exo))
        cache[resolved] = built  # type: ignore[index]
        while len(cache) > self.settings.max_wearer_models:
            cache.popitem(last=False)
        return built

    def _planner(self, arm: str, wearer: str | WearerConfig | None = None) -> Planner:
        exo, planners = self.with_wearer(wearer)
        exo.arm(arm)  # raises UnknownArm
        return planners[arm]

    def _model_info(self) -> dict:
        cfg = self.exo.config
        arms = []
        for name, arm in self.exo.arms.items():
            joints = [
                {
                    "name": jn,
                    "lower": float(arm.chain.lower[i]),
                    "upper": float(arm.chain.upper[i]),
                    "actuation_range": [j.qmin, j.qmax],
                    "pulley_radius": j.r,
                    "muscles_a": cfg.joints[i].muscles_a,
                    "muscles_b": cfg.joints[i].muscles_b,
                }
                for i, (jn, j) in enumerate(zip(arm.joint_names, arm.joints.joints, strict=True))
            ]
            arms.append({"name": name, "end_effector": arm.hand_frame, "joints": joints})
        m = cfg.muscle
        return {
            "name": self.exo.name,
            "version": __version__,
            "parameters_sha256": self.parameters_sha256,
            "base_frame": cfg.robot.base_link,
            "arms": arms,
            "actuator": {
                "pressure_min": cfg.pressure.min_kpa,
                "pressure_max": cfg.pressure.max_kpa,
                "valve_time_constant": cfg.valves.time_constant,
                "valve_max_rate": cfg.valves.max_rate,
                "muscle": {
                    "diameter": m.diameter,
                    "nominal_length": m.nominal_length,
                    "max_contraction": m.max_contraction,
                    "kappa0": m.kappa0,
                    "kappa1": m.kappa1,
                },
            },
            "frames": list(FRAMES),
            "objectives": list(OBJECTIVES),
            "target_kinds": ["direction", "band", "matrix", "min_stiffness"],
            "stiffness_models": list(STIFFNESS_MODELS),
            "along": list(ALONG),
            "statuses": dict(STATUS_MEANINGS),
            "planning": {
                "smooth_pressure_weight": cfg.planning.smooth_pressure_weight,
                "stability_margin": cfg.planning.stability_margin,
            },
            "limits": {
                "max_body_bytes": self.settings.max_body_bytes,
                "max_message_bytes": self.settings.max_message_bytes,
                "max_streams": self.settings.max_streams,
                "max_trajectory_points": self.settings.max_trajectory_points,
                "max_request_cost": self.settings.max_request_cost,
                "point_costs": {
                    **POINT_COSTS,
                    "per_direction": PER_DIRECTION_COST,
                    "motion": MOTION_COST,
                    "smooth_factor": SMOOTH_COST,
                    "with_t_at_least": IN_REACH_COST,
                },
                "max_request_seconds": self.settings.max_request_seconds,
                "plan_deadline_ms": self.settings.plan_deadline_ms,
                "max_deadline_ms": self.settings.deadline_limit_ms,
                "deadline_margin_ms": self.settings.deadline_margin_ms,
                "max_hand_force": cfg.limits.max_hand_force,
                "min_target_stiffness": cfg.limits.min_target_stiffness,
                "max_target_stiffness": cfg.limits.max_target_stiffness,
            },
            "wearer": None
            if cfg.wearer is None
            else {
                "default": cfg.wearer.default,
                "profiles": {name: wearer_info(cfg, w) for name, w in cfg.wearer.profiles.items()},
                "support": SUPPORT_MEANING,
                "source": SEGMENT_SOURCE,
            },
        }
