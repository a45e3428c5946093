r"""Controllers in the loop: the service's planner at a frame rate on the sensed pose.

Each frame a controller gets the sensed joint angles q [rad] and velocities [rad/s] and returns
the bundles' commanded pressures (pa, pb) [kPa]:

* :class:`Held`: the start posture's plan, held (the paper's natural stiffness alone);
* :class:`Replan`: re-planned every frame at the reference posture of the sensed hand position;
* :class:`Predict`: re-planned every frame for where the hand will be when the air arrives:
  :math:`X + \dot X\,h` with the horizon h a fraction (``[controller] predict_lookahead``) of the
  valve time constant + sensor delay + half a frame;
* :class:`Render`: the rendering controller. It plans for where the scene's *intended* motion
  (the user's hand path, known to a VR scene) takes the sensed hand by the next frame, adds the
  arm's inverse dynamics of that motion to the torque command (M q'' + C q' + D q',
  :mod:`exoserve.stiffness.inverse_dynamics`; never the measured acceleration) and leads the
  valves: it keeps a model of the valves' state from its own commands and commands the pressure
  that the valves' first-order lag turns into the plan by the next frame, within the rate (the
  command stays within rate * tau_v of the valves' state, where the rate never binds) and the
  supply range. A passivity observer (:class:`PassivityObserver`) scales the feedforward and
  the lead down while the energy the device has put into the user exceeds the ideal band's.

The plans are :class:`exoserve.planning.planner.Planner`'s (the service's), band target with its
pull in the torque command. The reference posture (:mod:`exoserve.planning.posture`) keeps the
redundant joint near the start posture; planning at the sensed q would let it drift.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Protocol

import numpy as np

from exoserve.planning.planner import Planner
from exoserve.planning.plans import PlanResult, Previous
from exoserve.planning.posture import ReferencePosture
from exoserve.planning.rate_limit import RateLimit
from exoserve.planning.render import MEAN_OVER_FRAME, Frame, PassivityObserver, Renderer
from exoserve.planning.render import Intent as RenderIntent
from exoserve.planning.targets import BandTarget
from exoserve.simulation.scenario import FollowedPath
from exoserve.simulation.valves import Valves
from exoserve.stiffness.inverse_dynamics import InverseDynamics

CONTROLLERS = ("held", "replan", "predict", "render")

# The intended motion at a time [s]: the hand's position [m], velocity [m/s], acceleration [m/s^2].
Intent = Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]]


class Controller(ABC):
    """The planner on a band from a start posture [rad]; ``objective`` as the planner's."""

    name = "controller"

    rate_limit: tuple[float, float] | None = None  # (frame [s], the valves' rate [kPa/s])

    def __init__(self, planner: Planner, target: BandTarget, start: np.ndarray, objective: str) -> None:
        self.planner = planner
        self.target = target
        self.start = np.asarray(start, float)
        self.objective = objective
        self.posture = ReferencePosture(planner.arm, self.start)
        self.first = self.planner.plan(self.start, self.target, objective=self.objective)
        self.reset()

    def reset(self) -> None:
        """Back to the start posture's plan (a run starts here: runs do not depend on earlier ones)."""
        self.q_ref = self.start.copy()
        self.statuses: dict[str, int] = {self.first.status: 1}
        # rate_limited plans by the status of their plan before the cap (saturated_*: the
        # target out of the supply's reach too; infeasible: a joint's torque out of it), which
        # the run's summary counts with the plain statuses
        self.capped_statuses: dict[str, int] = {}
        self.last = self.first

    def _count(self, status: str, uncapped_status: str | None) -> None:
        """Count a plan by its status (and a capped plan by its status before the cap)."""
        self.statuses[status] = self.statuses.get(status, 0) + 1
        if uncapped_status:
            self.capped_statuses[uncapped_status] = self.capped_statuses.get(uncapped_status, 0) + 1

    def _plan(self, q: np.ndarray, torque_feedforward: np.ndarray | None = None) -> PlanResult:
        last = Previous(self.last.pressure_a, self.last.pressure_b)
        previous = last if self.objective == "smooth" else None
        limit = None if self.rate_limit is None else RateLimit(last, *self.rate_limit)
        res = self.planner.plan(
            q,
            self.target,
            objective=self.objective,
            previous=previous,
            rate_limit=limit,
            torque_feedforward=torque_feedforward,
        )
        self._count(res.status, res.uncapped_status)
        self.last = res
        return res

    def initial(self) -> tuple[np.ndarray, np.ndarray]:
        """The start posture's plan (pa, pb) [kPa]: the valves' state at the start."""
        return self.first.pressure_a, self.first.pressure_b

    @abstractmethod
    def command(
        self, q: np.ndarray, v: np.ndarray, t: float = 0.0, injected: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(pa, pb) [kPa] from the sensed angles q [rad] and velocities v [rad/s] at the frame's
        time t [s]; ``injected`` [J]: the energy the device has put into the user so far beyond
        the ideal band's (its passivity observer's input; None: not measured)."""

    def _at(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The plan at the reference posture of hand position x [m]."""
        self.q_ref = self.posture.reference(x, self.q_ref)
        res = self._plan(self.q_ref)
        return res.pressure_a, res.pressure_b


class Held(Controller):
    """The start posture's pressures, held."""

    name = "held"

    def command(
        self, q: np.ndarray, v: np.ndarray, t: float = 0.0, injected: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        return self.initial()


class Replan(Controller):
    """Re-planned every frame at the sensed hand position's reference posture."""

    name = "replan"

    def command(
        self, q: np.ndarray, v: np.ndarray, t: float = 0.0, injected: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        return self._at(self.planner.arm.chain.position(q))


class Predict(Controller):
    """Re-planned every frame for the hand position ``horizon`` [s] ahead (X + J v horizon)."""

    name = "predict"
    horizon = 0.0

    def command(
        self, q: np.ndarray, v: np.ndarray, t: float = 0.0, injected: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        kin = self.planner.arm.chain.kinematics(q)
        return self._at(kin.position + kin.jacobian @ v * self.horizon)


def _still(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.zeros(3), np.zeros(3), np.zeros(3)


class RemoteSession(Protocol):
    """A rendering session run elsewhere (a live service's stream, ``exoserve simulate
    --service``): :meth:`open` makes the next frame open it anew at the start posture [rad];
    :meth:`step` sends a frame and returns the commanded (pa, pb) [kPa] and the plan's status
    and message."""

    def open(self, start: np.ndarray) -> None: ...

    def step(self, frame: Frame) -> tuple[np.ndarray, np.ndarray, str, str | None]: ...


class Render(Controller):
    """The rendering controller (module doc): :class:`exoserve.planning.render.Renderer`, the
    stream's rendering session's own step, fed each frame as a client would feed the session.
    Set up by :meth:`configure` (else: no intended motion, no lead)."""

    name = "render"
    intent: Intent | FollowedPath = staticmethod(_still)
    frame = 0.0
    valves: Valves | None = None
    sensor_delay = 0.0
    dynamics: InverseDynamics | None = None
    observe: bool = True  # the passivity observer scales the feedforward and the lead
    within_reach: bool = True  # each plan within the frame means the lead can make (Renderer's)
    reach_slack = 0.0  # kPa: a plan missing that reach by less is kept (Renderer's)
    posture_iterations = 8  # the reference posture's most Gauss-Newton steps a frame (Renderer's)
    posture_tolerance = 1e-4  # rad: ... fewer once a step moves no joint by more (Renderer's)
    feedforward_share = 0.9  # the share of the inverse dynamics fed forward (Renderer's)
    observer_reserve = 1.0  # the observer's reserve, times the arm's kinetic energy (Renderer's)
    observer_horizon = 0.15  # s: the observer dissipates its excess within this (Renderer's)
    max_joint_speed: float | None = None  # rad/s: the fastest joint velocity taken (Renderer's)
    remote: RemoteSession | None = None  # the session run by a live service instead

    def configure(
        self,
        intent: Intent | FollowedPath | None,
        frame: float,
        valves: Valves | None,
        sensor_delay: float,
        dynamics: InverseDynamics | None,
    ) -> None:
        """``intent``: the intended hand motion by time [s] (None: still), or by the wearer's
        progress (a :class:`~exoserve.simulation.scenario.FollowedPath`); ``frame`` [s]: the
        time to the next frame; ``valves``: the valves' model to lead (None: no lead);
        ``sensor_delay`` [s]: the sensed pose's age; ``dynamics``: the feedforward's inverse
        dynamics (None: quasi-static)."""
        self.intent = intent or _still
        self.frame, self.valves, self.sensor_delay, self.dynamics = frame, valves, sensor_delay, dynamics
        self.reset()

    def renderer(self) -> Renderer:
        """The session's step with this controller's parts."""
        rate = None if self.rate_limit is None else self.rate_limit[1]
        return Renderer(
            self.planner,
            self.frame,
            self.valves,
            sensor_delay=self.sensor_delay,
            dynamics=self.dynamics,
            observe=self.observe,
            rate_limit=rate,
            within_reach=self.within_reach,
            reach_slack=self.reach_slack,
            posture_iterations=self.posture_iterations,
            posture_tolerance=self.posture_tolerance,
            feedforward_share=self.feedforward_share,
            observer_reserve=self.observer_reserve,
            observer_horizon=self.observer_horizon,
            max_joint_speed=self.max_joint_speed,
        )

    def reset(self) -> None:
        super().reset()
        if isinstance(self.intent, FollowedPath):
            self.intent.reset()
        self.session = self.renderer()
        self.state = self.session.start_state(self.start, (self.first.pressure_a, self.first.pressure_b))
        self.last_feedforward = np.zeros(self.planner.h)
        self.frames: list[Frame] = []  # what a client would have sent the session, in order
        if self.remote is not None:
            self.remote.open(self.start)

    @property
    def observer(self) -> PassivityObserver:
        return self.state.observer

    def frame_input(
        self, q: np.ndarray, t: float, injected: float | None, wearer_hand: np.ndarray | None = None
    ) -> Frame:
        """The frame a client sends the session: the sensed q [rad] at t [s], the intended hand
        motion at the frame's middle (where the plan is aimed), the injected energy [J]."""
        aim = t + MEAN_OVER_FRAME * 0.5 * self.frame + (1 - MEAN_OVER_FRAME) * self.frame
        if isinstance(self.intent, FollowedPath):  # by the wearer's progress
            if self.intent.tracked:  # the wearer's own hand, as a VR tracker on it sees it
                if wearer_hand is None:
                    raise ValueError("a tracked intent needs the wearer's hand [m] each frame")
                x = np.asarray(wearer_hand, float)
            else:  # the device's hand, from the sensed angles
                x = self.planner.arm.chain.position(np.asarray(q, float))
            _, v_then, a_then = self.intent(aim, x, t - self.sensor_delay)
        else:
            _, v_then, a_then = self.intent(aim)
        intent = RenderIntent(aim, np.asarray(v_then, float), np.asarray(a_then, float))
        return Frame(float(t), np.asarray(q, float).copy(), None, intent, injected)

    def command(
        self,
        q: np.ndarray,
        v: np.ndarray,
        t: float = 0.0,
        injected: float | None = None,
        wearer_hand: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`Controller.command`; ``wearer_hand`` [m]: the wearer's hand sensed with
        the pose (a tracked intent's input, ``[controller] intent_index = "tracked"``)."""
        frame = self.frame_input(q, t, injected, wearer_hand)
        self.frames.append(frame)
        if self.remote is not None:
            pa, pb, status, uncapped = self.remote.step(frame)
            self._count(status, uncapped)
            return pa, pb
        step = self.session.step(self.state, self.target, frame, objective=self.objective)
        self._count(step.plan.status, step.plan.uncapped_status)
        self.last, self.q_ref, self.last_feedforward = step.plan, step.q_ref, step.feedforward
        return step.command_a, step.command_b


def make_controller(
    name: str,
    planner: Planner,
    target: BandTarget,
    start: np.ndarray,
    horizon: float = 0.0,
    objective: str = "min_pressure",
    rate_limit: tuple[float, float] | None = None,
) -> Controller:
    """A controller by name (:data:`CONTROLLERS`); ``horizon`` [s] is ``predict``'s look-ahead;
    ``rate_limit`` (frame [s], the valves' rate [kPa/s]): each plan capped at what the valves can
    make by the next frame from the last command (status ``rate_limited`` where that binds)."""
    kinds: dict[str, type[Controller]] = {
        "held": Held,
        "replan": Replan,
        "predict": Predict,
        "render": Render,
    }
    if name not in kinds:
        raise ValueError(f"controller must be one of {list(CONTROLLERS)}, got {name!r}")
    ctl = kinds[name](planner, target, start, objective)
    if isinstance(ctl, Predict):
        ctl.horizon = float(horizon)
    ctl.rate_limit = rate_limit
    return ctl
