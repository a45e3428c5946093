r"""The rendering controller's per-frame step: one implementation for the simulation and the stream.

A :class:`Renderer` holds what is fixed (the arm's planner, the frame [s], the valves' model, the
sensed pose's age [s], the arm's inverse dynamics); a :class:`SessionState` holds what one
session keeps from frame to frame (the posture reference, the valves' commanded state, the last
plan, the velocity estimate, the passivity observer). :meth:`Renderer.step` turns one
:class:`Frame` (the time t [s], the sensed angles q [rad], optionally their velocities [rad/s],
the intended hand motion and the energy the device has put into the user [J]) into the bundles'
commanded pressures [kPa]:

1. the passivity observer (:class:`PassivityObserver`): from the energy put into the user
   (looked ahead by the time its action takes to reach the hand) and the arm's kinetic energy
   at the measured joint velocity, the joint damping [N m s/rad] it adds at that velocity and,
   only where that damping cannot dissipate the excess, the share alpha in [0, 1] of the
   feedforward and the lead;
2. the valves' state by the model, from the last command over the time since it (the valves'
   lag and rate limit, :func:`valve_response`);
3. the hand position the plan is for: the sensed hand plus the intended motion from the pose's
   time (t - ``sensor_delay``) to the middle of the frame (t + frame / 2). The intended motion
   is the :class:`Intent` (a hand velocity [m/s] and acceleration [m/s^2] known at a time,
   extrapolated at constant acceleration); where it gives no velocity, or there is none, the
   hand velocity of the velocity estimate (the frame's q', else the difference of the last two
   frames' q over their t) stands in, and without an intent there is no acceleration;
4. the reference posture of that hand position (:mod:`exoserve.planning.posture`: IK toward
   the session's preferred posture, so the redundant joint does not drift), iterated from the
   last frame's until a step moves no joint by more than ``posture_tolerance`` [rad] (at most
   ``posture_iterations`` steps). Two steps a frame, the earlier fixed count, left it lagging
   where the closest posture to the preferred one moves fast along the redundant motion for
   little hand motion: on a random scene (seed 11, the 5th) by up to 7.6 deg of J4, and the arm
   followed the lagging reference (10.9 deg from the converged one);
5. the plan there (:class:`~exoserve.planning.planner.Planner`) with alpha times
   ``feedforward_share`` (the parameter file's ``[controller] feedforward_share``, 0.9: a passive
   margin against compensating more than the arm's own dynamics) of the arm's
   inverse dynamics of the intended motion in the torque command (M q'' + C q' + D q',
   :mod:`exoserve.stiffness.inverse_dynamics`; never the measured acceleration; without an
   intent, none), less the observer's damping torque (damping q' at the measured q'). The
   intended motion's joint motion is the least-norm one of the intended hand motion plus the
   reference posture's own motion along the redundant motion: the null space's share of its
   velocity and acceleration by differences of the last three frames' references (where the
   reference swings along the redundant motion, the arm is moved with it rather than pulled
   after it by the posture stiffness: seed 11's 5th random scene 8.85 -> 6.10 % RMS);
6. the valve lead (:func:`valve_lead`): the command whose first-order lag makes the
   pressure's course over the frame closest to the plan in least squares (:func:`lead_share`;
   alpha of the way from the plan itself), within rate * tau_v of the valves' state and within
   the supply range. The frame it inverts is the
   renderer's, or the session's typical interval between frames when the client keeps a longer
   one (the mean of the last four, an outlier capped: :meth:`Renderer.lead_frame`).

The plan of step 5 is made within what the lead can deliver (``within_reach``, the default):
a command inside the supply range [p_min, p_max] leads a bundle from the valves' state p at
most the lead's share r of the way to either end (:func:`lead_share`), so
each bundle's plan is kept within [p_min + (1 - r)(p - p_min), p_max - (1 - r)(p_max - p)]
(the planner's reach, :class:`~exoserve.planning.rate_limit.RateLimit` with decay 1 - r, also
within the valves' rate over the frame). Where the plan leaves that box the planner plans
again within it (status ``rate_limited``): the joint's other bundle makes up the torque a
bundle cannot yet exhaust. A plan that misses the box by less than ``reach_slack`` [kPa] is
kept as it is (the lead then misses it by as much): most misses are a fraction of a kPa, and
each would cost a second plan. Without it the lead asked for less than the supply's floor, the
bundle stayed above its plan for several time constants, and the torque error deflected the
redundant joint (71 ms valves: a pb4 held 5-10 kPa above a plan of 0 kPa for 0.15 s, J4 1.1 deg
off its reference, 2.5 N too much on a 6.9 N swing).

``exoserve.simulation.controllers.Render`` drives this in the closed-loop simulation; the
WebSocket stream's rendering session (``render`` in a stream message, docs/api.md) drives it
on a lane, the session's state travelling with each frame. Plain NumPy and Pinocchio: no web
imports.
"""

from __future__ import annotations

import math
import statistics
from contextlib import nullcontext
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from exoserve.errors import InputError, NonFiniteInput
from exoserve.planning.planner import Planner
from exoserve.planning.plans import PlanResult, Previous
from exoserve.planning.posture import ReferencePosture
from exoserve.planning.rate_limit import RateLimit
from exoserve.planning.targets import Target
from exoserve.stiffness.inverse_dynamics import InverseDynamics

# The valve lead's aim: 1 (the default), the frame's mean pressure at the plan of the frame's
# middle; 0, the plan reached by the next frame (chosen on 12 random scenes, seed 11: median RMS
# 16.2 against 19.2 % of the swing; on the default scene 0 does better with 30 ms valves).
MEAN_OVER_FRAME = 1

# Below this size [m/s, m/s^2] the intended hand motion cannot overflow the feedforward's
# arithmetic (the damped pseudo-inverse scales it by at most 1/sqrt(1e-9), its square stays
# far from 1e308), so NumPy's overflow warnings need no silencing.
_NO_OVERFLOW = 1e50
# The session's estimates by differences (the measured joint velocity, where a frame gives no
# qd; the reference posture's own velocity and acceleration) span at least this share of the
# renderer's frame: a message sooner after the last difference keeps that one's estimates. Over
# a microsecond (a client's burst: t 0, 0.011, 0.011001 s) the reference's acceleration by
# differences fed forward 1.4e3 N m, and 1e30 N m over 1e-20 s, answered 200 (issue 29)
_MIN_DIFFERENCE = 0.5


class ValveModel(Protocol):
    """What the lead needs of the valves: time constant [s], rate [kPa/s], supply range [kPa]."""

    @property
    def time_constant(self) -> float: ...
    @property
    def max_rate(self) -> float: ...
    @property
    def p_min(self) -> float: ...
    @property
    def p_max(self) -> float: ...


@dataclass(frozen=True)
class ValveLead:
    """The valves' model the lead inverts: time constant tau_v [s], rate limit [kPa/s] and
    supply range [kPa] (the parameter file's ``[valves]`` and ``[pressure]``)."""

    time_constant: float
    max_rate: float
    p_min: float = 0.0
    p_max: float = 600.0


@dataclass(frozen=True)
class Intent:
    """The intended hand motion known at time ``t`` [s]: velocity [m/s] (None: the session's
    velocity estimate) and acceleration [m/s^2] (robot frame), extrapolated at constant
    acceleration."""

    t: float
    velocity: np.ndarray | None
    acceleration: np.ndarray

    def at(self, s: float, velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(displacement from the hand at ``t`` [m], velocity [m/s], acceleration [m/s^2]) at s
        [s]; ``velocity`` [m/s] stands in for a velocity of None."""
        d = s - self.t
        v = velocity if self.velocity is None else self.velocity
        a = self.acceleration
        return v * d + 0.5 * a * d * d, v + a * d, a


@dataclass(frozen=True)
class Frame:
    """One frame's input: time t [s] (increasing within a session), sensed joint angles q
    [rad], their velocities ``qd`` [rad/s] (None: estimated from the last frame), the intended
    hand motion (None: none known), and ``injected`` [J]: the energy the device has put into
    the user beyond the ideal band's, if measured (the passivity observer's input; None: the
    observer holds its share)."""

    t: float
    q: np.ndarray
    qd: np.ndarray | None = None
    intent: Intent | None = None
    injected: float | None = None


# CHOSEN [1] on seed 29's random scenes (docs/simulation.md; 1, 2 and 3 tried): the passivity
# observer looks ahead by this many times the time its back-off takes to reach the hand.
OBSERVER_LOOKAHEAD = 2.0


@dataclass
class PassivityObserver:
    """Time-domain passivity in two stages: a passivity observer and its controllers.

    The observer's input is ``injected`` [J], the energy the device has put into the user beyond
    the ideal band's (measured at the hand: the device's power -F_u . X'), looked ahead at its
    present rate of rise by :data:`OBSERVER_LOOKAHEAD` times the ``lag`` [s] its caller
    gives, the time an action takes to reach the hand (the valves' time constant + the sensor
    delay + a frame: waiting for the energy itself, the action comes that much late and the
    energy overshoots), plus ``reserve`` times the arm's kinetic energy [J] at the sensed motion
    (what the moving arm can still give back when it stops). Its *excess* is that sum less
    ``threshold`` [J].

    1. **Damping.** While the excess is positive, the session adds joint damping ``damping``
       [N m s/rad] at the measured joint velocity q' to the torque command (-damping q' [N m]):
       enough to dissipate the excess within ``horizon`` [s] at the measured motion,
       excess / (|q'|^2 horizon), at most ``damping_max``. It is 0 while the excess is not
       positive. The feedforward and the valve lead stay whole.
    2. **Share.** Only while energy has been injected (``injected``, looked ahead, above
       ``threshold``, the reserve left out) *and* the damping is at ``damping_max`` (it cannot dissipate the
       excess within the horizon: the arm barely moves, or the excess is large) does the
       compensation's share alpha in [0, 1] of the feedforward and the valve lead back off, to
       0 within ``back_off`` [s]; it comes back, to 1 within ``recover`` [s], while ``injected``
       is not above ``threshold``.

    All numbers ASSUMED: the reserve (1, the parameter file's ``[controller] observer_reserve``:
    the arm's kinetic energy counted once; 2 until the feedforward's share of 0.9 gave a passive
    margin of its own, docs/simulation.md) and the horizon (0.15 s, ``[controller]
    observer_horizon``: the longest of 0.1-0.2 s with no run injecting on seeds 29 and 8080's
    random scenes; 0.1 s, chosen on seed 11 before the share, damped more and rendered worse)
    were chosen on random scenes; the most
    damping is three times the assumed joint damping (0.3 N m s/rad); the times of the share are
    as before (not tuned).
    """

    threshold: float = 1e-6  # J: above the rounding of the energy balance at rest (~1e-16 J)
    reserve: float = 1.0  # [1] times the arm's kinetic energy [J]
    horizon: float = 0.15  # s
    damping_max: float = 0.9  # N m s/rad
    back_off: float = 0.05  # s
    recover: float = 0.5  # s
    alpha: float = 1.0
    damping: float = 0.0
    damped: int = 0  # frames at which it added damping
    backed_off: int = 0  # frames at which the share backed off
    last: float | None = None  # the last frame's energy [J] (its rate's other end)

    def update(
        self,
        injected: float | None,
        dt: float,
        kinetic: float = 0.0,
        dissipation: float = 0.0,
        lag: float = 0.0,
    ) -> tuple[float, float]:
        """(alpha, damping) after a frame of dt [s] with ``injected`` [J] (None: both held),
        the arm's kinetic energy ``kinetic`` [J], ``dissipation`` = |q'|^2 [rad^2/s^2], the
        power [W] that 1 N m s/rad of joint damping dissipates at the measured motion, and the
        look-ahead's ``lag`` [s] (0: none)."""
        if injected is None:
            return self.alpha, self.damping
        rise = 0.0 if self.last is None or dt <= 0.0 else max(injected - self.last, 0.0) / dt  # W
        self.last = injected
        ahead = injected + rise * OBSERVER_LOOKAHEAD * lag
        excess = ahead + self.reserve * kinetic - self.threshold
        if excess > 0.0:
            need = excess / (dissipation * self.horizon) if dissipation > 0.0 else math.inf
            self.damping = min(self.damping_max, need)
            self.damped += 1
        else:
            self.damping = 0.0
        if ahead > self.threshold and self.damping >= self.damping_max:
            self.alpha = max(0.0, self.alpha - dt / self.back_off)
            self.backed_off += 1
        elif injected <= self.threshold:
            self.alpha = min(1.0, self.alpha + dt / self.recover)
        return self.alpha, self.damping


LEAD_INTERVALS = 4  # the plan's reach and the valve lead take the mean of the last this many frame intervals
LEAD_OUTLIER = 3.0  # ... each counted at most this many times their median (a gap is one outlier)


@dataclass
class SessionState:
    """What a rendering session keeps between frames (picklable: the stream sends it to a lane
    with each frame). Angles [rad], pressures [kPa] (pa1..pa4 then pb1..pb4), times [s].

    Attributes:
        preferred: the posture reference of the redundant joint (the session's start posture).
        q_ref: the last reference posture (the next IK's warm start).
        first: the start posture's plan (pa, pb): the valves' state at the start.
        last: the last plan (pa, pb): ``smooth``'s reference and the rate limit's origin.
        p_model: the valves' state by the model at ``t_last``; c_last: the last command.
        t_last: the last frame's t (None: no frame yet).
        q_last: the sensed q at ``t_q`` (the velocity estimate's other end); t_q: its time
            (both None before a first frame); qd_estimate: the last velocity estimate by differences [rad/s].
        t_ref: the time of the frame that solved ``q_ref_then`` (None: the start posture's), the
            reference's last difference (frames sooner than half a frame after it keep its
            estimates, :data:`_MIN_DIFFERENCE`).
        ref_velocity, ref_acceleration: the reference posture's joint velocity [rad/s] and
            acceleration [rad/s^2] by those differences (None: not yet two, three).
        observer: the passivity observer.
        intervals: the frame intervals [s] before this one (the reach's and the lead's,
            :meth:`Renderer.lead_frame`).
        notes: what the frame being planned says of its inputs (reset each frame).
    """

    preferred: np.ndarray
    q_ref: np.ndarray
    first: tuple[np.ndarray, np.ndarray]
    last: tuple[np.ndarray, np.ndarray]
    p_model: np.ndarray
    c_last: np.ndarray
    t_last: float | None = None
    q_last: np.ndarray | None = None
    t_ref: float | None = None
    ref_velocity: np.ndarray | None = None
    observer: PassivityObserver = field(default_factory=PassivityObserver)
    t_q: float | None = None
    qd_estimate: np.ndarray | None = None
    q_ref_then: np.ndarray | None = None
    ref_acceleration: np.ndarray | None = None
    intervals: tuple[float, ...] = ()
    notes: list[str] = field(default_factory=list)

    @classmethod
    def at_start(
        cls,
        start: np.ndarray,
        first: tuple[np.ndarray, np.ndarray],
        reserve: float = 1.0,
        horizon: float = 0.15,
    ) -> SessionState:
        """A session at its start posture [rad] whose plan (pa, pb) [kPa] is ``first``; its
        observer counts ``reserve`` [1] times the arm's kinetic energy and dissipates its excess
        within ``horizon`` [s]."""
        start = np.asarray(start, float).copy()
        p0 = np.concatenate(first)
        observer = PassivityObserver(reserve=float(reserve), horizon=float(horizon))
        return cls(start, start.copy(), first, first, p_model=p0, c_last=p0.copy(), observer=observer)


@dataclass(frozen=True)
class Step:
    """One frame's answer: the commanded pressures ``command_a``, ``command_b`` [kPa] (the
    lead's), the plan they lead to (its status tells how it was planned), the reference
    posture q_ref [rad] it was planned at, the torque [N m] added to its torque command (the
    feedforward and the observer's damping), the observer's share alpha [1] and its damping
    [N m s/rad]."""

    command_a: np.ndarray
    command_b: np.ndarray
    plan: PlanResult
    q_ref: np.ndarray
    feedforward: np.ndarray
    alpha: float
    damping: float = 0.0
    notes: tuple[str, ...] = ()  # what the frame's inputs needed (a capped joint velocity)


class Renderer:
    """The rendering controller's fixed parts (module doc).

    Args:
        planner: the arm's planner.
        frame: the time from one frame to the next [s] (the lead's and the observer's step).
        valves: the valves' model to lead (None: the plan is commanded as it is).
        sensor_delay: the sensed pose's age when a frame starts [s].
        dynamics: the arm's inverse dynamics for the feedforward (None: quasi-static).
        observe: whether the passivity observer scales the feedforward and the lead.
        rate_limit: the valves' rate [kPa/s] each plan is capped at over a frame from the last
            plan (status ``rate_limited`` where it binds); None: not capped.
        within_reach: with ``valves`` and no ``rate_limit``, each plan kept within the frame
            means the lead can make from the valves' state (module doc); False: planned as if
            the lead reached any plan.
        reach_slack: how far [kPa] a plan may miss that reach and be kept as it is (the lead
            then misses it by as much); further, it is planned again within the reach.
        posture_iterations: the most Gauss-Newton steps [1] of a frame's reference posture
            (warm-started from the last frame's), fewer once a step moves no joint by more than
            ``posture_tolerance`` [rad] (module doc, step 4).
        feedforward_share: the share [1] of the arm's inverse dynamics of the intended motion
            fed forward (module doc, step 5), before the observer's share alpha.
        observer_reserve: the sessions' passivity observers' ``reserve`` [1].
        observer_horizon: the sessions' passivity observers' ``horizon`` [s].
        max_joint_speed: the fastest joint velocity [rad/s] estimated from q over t that the
            prediction and the observer take (a faster estimate is scaled down to it and said; a
            sent qd is not); None: any.
    """

    def __init__(
        self,
        planner: Planner,
        frame: float,
        valves: ValveModel | None = None,
        sensor_delay: float = 0.0,
        dynamics: InverseDynamics | None = None,
        observe: bool = True,
        rate_limit: float | None = None,
        within_reach: bool = True,
        reach_slack: float = 0.0,
        posture_iterations: int = 8,
        posture_tolerance: float = 1e-4,
        feedforward_share: float = 0.9,
        observer_reserve: float = 1.0,
        observer_horizon: float = 0.15,
        max_joint_speed: float | None = None,
    ) -> None:
        self.planner, self.frame, self.valves = planner, float(frame), valves
        self.max_joint_speed = None if max_joint_speed is None else float(max_joint_speed)
        self.within_reach, self.reach_slack = within_reach, float(reach_slack)
        self.sensor_delay, self.dynamics, self.observe = float(sensor_delay), dynamics, observe
        self.rate_limit = rate_limit
        self.posture = ReferencePosture(planner.arm, np.zeros(planner.h), iterations=int(posture_iterations))
        self.posture_tolerance = float(posture_tolerance)
        self.feedforward_share, self.observer_reserve = float(feedforward_share), float(observer_reserve)
        self.observer_horizon = float(observer_horizon)
        # The arm's reach [m]: the lengths of its chain, shoulder to hand (any posture's).
        joints = planner.arm.chain.joint_positions(np.zeros(planner.h))
        self.reach = float(np.sum(np.linalg.norm(np.diff(joints, axis=0), axis=1)))

    def open(self, target: Target, start: np.ndarray, **options: Any) -> SessionState:
        """A session from the start posture ``start`` [rad] (its posture reference): the start
        posture's plan for ``target`` is the valves' state. ``options``: the planner's
        (``objective``, ``hand_force``, ``stiffness_model``, ``deadline``, ...)."""
        first = self.planner.plan(np.asarray(start, float), target, **options)
        return self.start_state(start, (first.pressure_a, first.pressure_b))

    def start_state(self, start: np.ndarray, first: tuple[np.ndarray, np.ndarray]) -> SessionState:
        """A session at its start posture [rad] whose plan (pa, pb) [kPa] is ``first``, its
        observer with this renderer's reserve and horizon."""
        return SessionState.at_start(start, first, self.observer_reserve, self.observer_horizon)

    def step(self, state: SessionState, target: Target, frame: Frame, **options: Any) -> Step:
        """One frame (module doc); updates ``state``. ``options``: the planner's, as for
        :meth:`open` (``objective`` ``smooth`` plans relative to the last plan).

        Raises:
            ValueError: t not after the session's last frame; InputError: the hand motion
                extrapolated to the frame moves the hand farther than the arm's workspace is
                across (2 ``reach``), or is not finite, or its feedforward is not (NonFiniteInput);
                and as the planner."""
        h, valves, t = self.planner.h, self.valves, float(frame.t)
        if state.t_last is not None and not t > state.t_last:
            raise ValueError(f"frame t {t:g} s is not after the session's last ({state.t_last:g} s)")
        state.notes = []
        q = np.asarray(frame.q, float)
        arrive = t + MEAN_OVER_FRAME * 0.5 * self.frame + (1 - MEAN_OVER_FRAME) * self.frame
        intent, feed = frame.intent, True
        if intent is None:  # the measured motion, for the prediction only
            intent, feed = Intent(t - self.sensor_delay, None, np.zeros(3)), False
        # On floats (3-vectors: NumPy's per-call cost outweighs the arithmetic); Python floats
        # overflow to inf and nan quietly, which the check below answers.
        capped = None  # the hand velocity [m/s] of the estimate capped at max_joint_speed, where it was
        if intent.velocity is not None:
            vel = intent.velocity.tolist()
        else:
            with np.errstate(over="ignore", invalid="ignore"):  # overflow is answered below
                vel, capped = self._hand_velocity(state, frame)
        acc = intent.acceleration.tolist()
        d0, d1 = t - self.sensor_delay - intent.t, arrive - intent.t  # Intent.at, written out
        here = self.planner.arm.chain.position(q).tolist()
        shift_l, v_then_l, x_l = _extrapolated(here, vel, acc, d0, d1)
        # the workspace check on the motion as sent or estimated (poses a radian apart 1 us
        # apart are a 422 that says where it came from, not a capped plan)
        finite = all(map(math.isfinite, x_l + v_then_l + acc))
        moved = math.hypot(*shift_l) if finite else math.nan
        if not finite or moved > 2.0 * self.reach:
            raise (InputError if finite else NonFiniteInput)(
                f"render: the hand's motion extrapolated to t = {arrive:g} s moves it {moved:g} m "
                f"(velocity {v_then_l} m/s), beyond the arm's whole workspace "
                f"({2.0 * self.reach:g} m across): {self._motion_source(frame)}"
            )
        if capped is not None:  # then predicted with the capped estimate
            shift_l, v_then_l, x_l = _extrapolated(here, capped, acc, d0, d1)
        alpha, damping, qd_meas = 1.0, 0.0, None
        dyn = self.dynamics
        if self.observe:
            kinetic = dissipation = 0.0
            if dyn is not None:
                qd_meas = self._measured_velocity(state, frame)
                if not all(map(math.isfinite, qd_meas.tolist())):
                    raise NonFiniteInput(
                        f"render: qd must be finite joint velocities [rad/s], got {qd_meas.tolist()}"
                    )
                kinetic = dyn.kinetic_energy(q, qd_meas)
                dissipation = float(qd_meas @ qd_meas)
            lag = (0.0 if valves is None else valves.time_constant) + self.sensor_delay + self.frame
            alpha, damping = state.observer.update(frame.injected, self.frame, kinetic, dissipation, lag)
            if dyn is None:  # no arm dynamics, no damping torque: the share is the observer's only means
                damping = 0.0
        self._valves_until(state, t)  # the valves since the last frame
        q_ref_last = state.q_ref if state.q_ref_then is None else state.q_ref_then
        state.q_ref = self.posture.reference(
            x_l, state.q_ref, state.preferred, step_tolerance=self.posture_tolerance
        )
        ref_velocity = ref_acceleration = None  # the reference's own motion, by differences
        # held, too, where this frame's joint velocity was beyond max_joint_speed (a pose off):
        # its reference is planned at, but not differenced into the feedforward (a 0.3 rad
        # glitch of J3 fed 10 N m forward and swung the commands 90-135 kPa for five frames)
        glitch = bool(state.notes)
        if (
            state.t_ref is not None
            and t > state.t_ref
            and (glitch or t - state.t_ref < _MIN_DIFFERENCE * self.frame)
        ):
            ref_velocity, ref_acceleration = state.ref_velocity, state.ref_acceleration  # held
        else:
            if state.t_ref is not None and t > state.t_ref:
                gap = t - state.t_ref
                ref_velocity = (state.q_ref - q_ref_last) / gap
                if state.ref_velocity is not None:
                    ref_acceleration = (ref_velocity - state.ref_velocity) / gap
            state.t_ref, state.ref_velocity, state.ref_acceleration = t, ref_velocity, ref_acceleration
            state.q_ref_then = state.q_ref
        ff = None
        if dyn is not None and feed:
            # NumPy's overflow warnings silenced only where the motion is large enough to overflow
            # (entering np.errstate costs more than the feedforward's arithmetic)
            large = max(map(abs, v_then_l + acc)) > _NO_OVERFLOW
            with np.errstate(over="ignore", invalid="ignore") if large else nullcontext():
                try:
                    ff = (
                        alpha
                        * self.feedforward_share
                        * dyn.feedforward_for_hand(state.q_ref, v_then_l, acc, ref_velocity, ref_acceleration)
                    )
                except ValueError:  # the joint motion of that hand motion overflows
                    ff = np.full(h, np.nan)
            if not all(map(math.isfinite, ff.tolist())):
                raise NonFiniteInput(
                    f"render: the intended hand motion (velocity {v_then_l} m/s, acceleration "
                    f"{acc} m/s^2 at t = {arrive:g} s) gives a non-finite feedforward "
                    "torque: send hand_velocity [m/s] and hand_acceleration [m/s^2] a hand can make"
                )
        if dyn is not None and qd_meas is not None and damping > 0.0:  # the observer's damping
            ff = (np.zeros(h) if ff is None else ff) - damping * qd_meas
        lead_frame = self.lead_frame(state, t)  # once: the reach's and the lead's
        res = self._plan(state, target, ff, options, lead_frame)
        want = res.pressure_a.tolist() + res.pressure_b.tolist()
        if valves is None:
            command = np.array(want)
        else:  # the command whose lag makes the frame's mean `want`, within the rate and the supply
            lead = valve_lead(
                want,
                state.p_model.tolist(),
                alpha=alpha,
                frame=lead_frame,
                valves=valves,
            )
            command = np.array(lead)
        self._interval(state, t)
        state.c_last, state.t_last = command, t
        self._sensed(state, q, t, None if frame.qd is not None else qd_meas)  # (kept if not held)
        feedforward = np.zeros(h) if ff is None else ff
        q_ref = state.q_ref.copy()
        notes = tuple(state.notes)
        return Step(
            command[:h], command[h:], res, q_ref, feedforward, alpha=alpha, damping=damping, notes=notes
        )

    def lead_frame(self, state: SessionState, t: float) -> float:
        """The frame [s] the plan's reach and the valve lead take at time ``t`` [s]: the
        renderer's ``frame``, or the session's typical interval between frames when that is
        longer: the mean of the last :data:`LEAD_INTERVALS` intervals (this one, t less its last
        t, and the ones before), each counted at most :data:`LEAD_OUTLIER` times their median.

        The valves' model decays over the real interval, so a lead for a shorter frame than the
        client keeps over-drives the valves every frame: with 30 ms valves and 90 Hz frames, a
        client at 60 Hz (a browser's frame rate) or one answer every other 90 Hz frame made the
        model's error grow 1.6 to 2.2 times per frame, alternating in sign, until the commands
        swung 60-75 kPa about the plan (the lead's reach, rate * tau_v, is 90 kPa), one frame
        high and the next low, for as long as the client kept its rate. Inverting over the
        interval the client keeps, the error shrinks each frame (x 0.77 at 24 ms, as x 0.88 at
        the renderer's 11 ms). A client faster than ``frame`` keeps the longer frame's gentler
        lead (x 0.42 at 8 ms).

        The typical interval, not the last alone: a client whose intervals alternate (11 and
        33 ms) made the plans zig-zag with the interval (501, 537, 411, 446 kPa), and one 0.25 s
        gap swung a bundle 510 -> 130 -> 387 kPa, the plan reaching as if the next frame were
        0.25 s away too (the next frames come at the client's rate). Now the first reads 22 ms
        every frame, and a gap among 11 ms frames 17 ms for four frames; a steady client its own
        interval (60 Hz: 16.7 ms); the simulation's loop, whose frames are 11 and 12 ms apart,
        11.25-11.5 ms."""
        if state.t_last is None:
            return self.frame
        window = (*state.intervals, t - state.t_last)
        top = LEAD_OUTLIER * statistics.median(window)
        return max(self.frame, sum(x if x < top else top for x in window) / len(window))

    def commanded(self, state: SessionState, command: np.ndarray, t: float, q: np.ndarray) -> None:
        """Record a command [kPa] (8,) made at t [s] at the sensed q [rad] without
        :meth:`step` (an answer given in its place, e.g. at a missed deadline): the valves'
        model then follows it."""
        self._valves_until(state, t)
        self._interval(state, float(t))
        state.c_last, state.t_last = np.asarray(command, float).copy(), float(t)
        self._sensed(state, q, float(t), None)

    @staticmethod
    def _interval(state: SessionState, t: float) -> None:
        """Keep the interval from the last frame to ``t`` [s] among the lead's (:meth:`lead_frame`)."""
        if state.t_last is not None:
            state.intervals = (*state.intervals, t - state.t_last)[-(LEAD_INTERVALS - 1) :]

    def _sensed(self, state: SessionState, q: np.ndarray, t: float, estimate: np.ndarray | None) -> None:
        """The sensed q [rad] at t [s] as the velocity estimate's other end, unless t is sooner
        than half a frame after the last one (:data:`_MIN_DIFFERENCE`); ``estimate``: the
        velocity [rad/s] estimated by differences this frame, kept with it (None: none made)."""
        t_q = state.t_q
        if state.q_last is None or t_q is None or t - t_q >= _MIN_DIFFERENCE * self.frame:
            state.q_last, state.t_q = q.copy(), t
            if estimate is not None:
                state.qd_estimate = estimate

    def _valves_until(self, state: SessionState, t: float) -> None:
        """Move the session's model of the valves (``p_model`` [kPa]) from its last command to
        time t [s] (:func:`valve_response`); nothing without valves or before a first frame."""
        if self.valves is not None and state.t_last is not None:
            state.p_model = np.array(
                valve_response(
                    state.p_model.tolist(),
                    state.c_last.tolist(),
                    t - state.t_last,
                    self.valves.time_constant,
                    self.valves.max_rate,
                )
            )

    @staticmethod
    def _motion_source(frame: Frame) -> str:
        """What to fix when the frame's hand motion leaves the workspace: the fields it came from."""
        intent = frame.intent
        if intent is not None and intent.velocity is not None:
            given = ["hand_velocity [m/s]"]
        elif frame.qd is not None:
            given = ["qd [rad/s]"]
        else:
            given = [
                "the velocity estimated from this and the last message's q over their t (send qd "
                "[rad/s], or t [s] as the poses' own times)"
            ]
        if intent is not None:
            given += ["hand_acceleration [m/s^2]", "intent_t [s] (too far from t)"]
        return f"check {', '.join(given)}"

    def _joint_velocity(self, state: SessionState, frame: Frame, cap: bool = True) -> np.ndarray:
        """The frame's q' [rad/s], else the difference of the frame's q and the velocity
        estimate's other end (``q_last`` at ``t_q``) over their t (zero at a session's first
        frame). The hand's prediction uses it, and so the check that it stays in the workspace.
        The estimate (not a sent qd: the client's measurement, which the workspace check
        answers) is scaled down, where a joint exceeds ``max_joint_speed``, until the fastest is
        at it: one pose off (a tracker's glitch) says so in the answer (:attr:`SessionState.notes`)."""
        if frame.qd is not None:
            return np.asarray(frame.qd, float)
        q = np.asarray(frame.q, float)
        t_q = state.t_q  # (set with q_last, by _sensed alone)
        if state.q_last is None or t_q is None or not frame.t > t_q:
            return np.zeros_like(q)
        qd = np.asarray((q - state.q_last) / (frame.t - t_q), float)
        return self._capped(state, qd) if cap else qd

    def _capped(self, state: SessionState, qd: np.ndarray) -> np.ndarray:
        """The estimated ``qd`` [rad/s] scaled down until its fastest joint is at
        ``max_joint_speed``, with a note; as it is when within it, or not finite (the caller
        answers that)."""
        cap = self.max_joint_speed
        if cap is None or not qd.size:
            return qd
        fastest = float(np.max(np.abs(qd)))
        if not (math.isfinite(fastest) and fastest > cap):
            return qd
        note = (
            f"the joint velocity estimated from q over t reached {fastest:.4g} rad/s, beyond the "
            f"parameter file's [controller] max_joint_speed ({cap:g} rad/s, assumed): scaled to it "
            "(a pose off: a tracker's glitch?)"
        )
        if note not in state.notes:
            state.notes.append(note)
        return qd * (cap / fastest)

    def _measured_velocity(self, state: SessionState, frame: Frame) -> np.ndarray:
        """:meth:`_joint_velocity` for the observer (the arm's kinetic energy, its damping), but
        for a frame without qd sooner than half a frame after that other end: the last estimate
        held (zero if none yet; :data:`_MIN_DIFFERENCE`)."""
        t_q = state.t_q  # (set with q_last, by _sensed alone)
        if frame.qd is None and t_q is not None and frame.t - t_q < _MIN_DIFFERENCE * self.frame:
            return np.zeros(len(frame.q)) if state.qd_estimate is None else state.qd_estimate.copy()
        return self._joint_velocity(state, frame)

    def _hand_velocity(self, state: SessionState, frame: Frame) -> tuple[list[float], list[float] | None]:
        """The hand velocity [m/s] of the frame's q' [rad/s], else of the last two frames' q;
        and that of the estimate capped at ``max_joint_speed`` where the estimate was beyond
        it (None where not: :meth:`_joint_velocity`)."""
        q = np.asarray(frame.q, float)
        jacobian = self.planner.arm.chain.kinematics(q).jacobian
        raw = self._joint_velocity(state, frame, cap=False)
        vel = (jacobian @ raw).tolist()
        if frame.qd is not None:
            return vel, None
        capped = self._capped(state, raw)
        return vel, (None if capped is raw else (jacobian @ capped).tolist())

    def lead_reach(self, state: SessionState, frame: float) -> RateLimit | None:
        """The plans [kPa] the lead can aim a frame of ``frame`` [s] at from the session's
        valve model with a command in the supply range (module doc): a :class:`RateLimit` from
        the model's state with decay 1 - :func:`lead_share` and the valves' rate; None without
        valves."""
        valves = self.valves
        if valves is None:
            return None
        h = self.planner.h
        model = Previous(state.p_model[:h], state.p_model[h:])
        decay = 1.0 - lead_share(frame, valves.time_constant)
        return RateLimit(model, frame, valves.max_rate, decay, slack=self.reach_slack)

    def _plan(
        self,
        state: SessionState,
        target: Target,
        ff: np.ndarray | None,
        options: dict[str, Any],
        frame: float,
    ) -> PlanResult:
        """The plan at the session's reference posture; ``frame`` [s]: the lead's (the reach's)."""
        last = Previous(*state.last)
        opts = dict(options)
        if opts.get("objective") == "smooth" and opts.get("previous") is None:
            opts["previous"] = last
        if self.rate_limit is not None:
            opts["rate_limit"] = RateLimit(last, self.frame, self.rate_limit)
        elif self.within_reach and opts.get("rate_limit") is None:
            opts["rate_limit"] = self.lead_reach(state, frame)
        res = self.planner.plan(state.q_ref, target, torque_feedforward=ff, **opts)
        state.last = (res.pressure_a, res.pressure_b)
        return res


def lead_share(frame: float, tau: float) -> float:
    r"""The lead's share s in (0, 1) over ``frame`` [s] with valves of time constant ``tau`` [s]:
    from the valves' state p, the command p + (m - p) / s makes the pressure's course over the
    frame, :math:`p(t) = c + (p - c) e^{-t/\tau}`, closest to the plan m in least squares
    (:math:`\int (p(t) - m)^2 dt` least): s = 1 / (1 + G) with
    :math:`G = \int e(1 - e) / \int (1 - e)^2`, e = exp(-t / tau) over the frame.

    Aiming the frame's *mean* at the plan (:func:`mean_reach`, the earlier lead) takes the
    course from below the plan to beyond it within each frame (the gain 1 / r, 13 with 71 ms
    valves), and the next frame's command must undo the overshoot. With
    the whole run known ahead, commands that follow an ideal-valve run's pressures step by step
    come within 0.1-0.6 points of its random p90, commands that follow its frame means only
    within 1.8-3.6 (seeds 8080 and 29, docs/simulation.md); the least-squares course is that
    aim for one frame (s = 0.105 against r = 0.080 at 66 ms: a gentler lead)."""
    x = frame / tau
    e1, e2 = -math.expm1(-x), -math.expm1(-2.0 * x)  # int_0^T e dt = tau e1, int e^2 = tau e2 / 2
    cross = tau * e1 - 0.5 * tau * e2  # int e (1 - e)
    square = frame - 2.0 * tau * e1 + 0.5 * tau * e2  # int (1 - e)^2
    return 1.0 / (1.0 + cross / square)


def mean_reach(frame: float, tau: float) -> float:
    """The share r in (0, 1) of the way to a held command that a first-order lag of time
    constant ``tau`` [s] takes the pressure over ``frame`` [s]: averaged over the frame
    (:data:`MEAN_OVER_FRAME`), 1 - tau / frame (1 - exp(-frame / tau)); else at its end,
    1 - exp(-frame / tau)."""
    if MEAN_OVER_FRAME:
        return 1.0 + tau / frame * math.expm1(-frame / tau)
    return -math.expm1(-frame / tau)


def valve_lead(
    want: list[float], p_model: list[float], *, alpha: float, frame: float, valves: ValveModel
) -> list[float]:
    """The valve lead (module doc, step 6): per bundle, the command [kPa] held over ``frame`` [s]
    whose first-order lag, from the valves' state ``p_model`` [kPa], makes the pressure's course
    over the frame closest to the plan ``want`` [kPa] in least squares (:func:`lead_share`),
    alpha of the way from the plan itself, within rate * tau_v of the valves' state and within
    the supply range."""
    tau_v = valves.time_constant
    reach = lead_share(frame, tau_v)
    span = valves.max_rate * tau_v  # the lead's reach, never short of the plan
    low, high = valves.p_min, valves.p_max
    lead = []
    # min and max written out as conditionals (min(a, b) is a unless b < a; max(a, b) is a
    # unless b > a): eight bundles a frame, five calls each
    for w, pm in zip(want, p_model, strict=True):
        c = w + alpha * (pm + (w - pm) / reach - w)
        floor, ceiling = pm - span, pm + span
        if floor < w:
            w_lo = floor
        else:
            w_lo = w
        if ceiling > w:
            w_hi = ceiling
        else:
            w_hi = w
        if w_lo > c:
            c = w_lo
        if w_hi < c:
            c = w_hi
        if low > c:
            c = low
        if high < c:
            c = high
        lead.append(c)
    return lead


def valve_response(p: list[float], command: list[float], dt: float, tau: float, rate: float) -> list[float]:
    r"""The valves' pressures [kPa] dt [s] after ``p`` [kPa] under a held ``command`` [kPa]: the
    valves' own law :math:`\dot p = \mathrm{clip}((p_{cmd} - p)/\tau_v, \pm\dot p_{max})`
    solved exactly (time constant ``tau`` [s], rate limit ``rate`` [kPa/s]). Where the error
    e = p_cmd - p exceeds rate * tau the rate binds: p moves at the rate until the error is down
    to rate * tau, then decays at the lag. (A lag alone, the model before, let the model run
    ahead of rate-limited valves after a large change; the lead then under- and over-drove them
    on alternate frames.)"""
    knee = rate * tau  # the error [kPa] below which the lag is slower than the rate
    out = []
    for pj, cj in zip(p, command, strict=True):
        e = cj - pj
        size = abs(e)
        if size <= knee:
            e *= math.exp(-dt / tau)
        else:
            linear = (size - knee) / rate  # [s] at the rate
            if dt <= linear:
                e = math.copysign(size - rate * dt, e)
            else:
                e = math.copysign(knee * math.exp(-(dt - linear) / tau), e)
        out.append(cj - e)
    return out


def _extrapolated(
    here: list[float], vel: list[float], acc: list[float], d0: float, d1: float
) -> tuple[list[float], list[float], list[float]]:
    """The hand at ``here`` [m] moving at ``vel`` [m/s] with ``acc`` [m/s^2] from the intent's
    time: its shift [m] from d0 to d1 [s] after it, its velocity [m/s] at d1 and where it is
    then [m] (Intent.at written out on floats)."""
    shift = [
        (v * d1 + 0.5 * a * d1 * d1) - (v * d0 + 0.5 * a * d0 * d0) for v, a in zip(vel, acc, strict=True)
    ]
    v_then = [v + a * d1 for v, a in zip(vel, acc, strict=True)]
    return shift, v_then, [p + d for p, d in zip(here, shift, strict=True)]


def copy_state(state: SessionState) -> SessionState:
    """An independent copy of ``state`` (its observer too)."""
    return replace(state, observer=replace(state.observer))
