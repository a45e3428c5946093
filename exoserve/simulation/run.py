r"""The closed loop: arm, valves, user and a controller, stepped at a fixed step (1 kHz default).

Each step (dt [s], from the parameter file's ``[dynamics].step``):

1. at a frame (every 1/frame_rate s) the controller plans from the pose sensed
   ``sensor_delay`` s ago; its pressures become the valves' command;
2. the user's coupling force F_u [N] from the hand's position and velocity;
3. ABA for q'' under tau_m(q, p) - D q' + J^T F_u, integrated by a classical Runge-Kutta step
   (``integrator="rk4"``, the default) at the step's pressures (``hold="start"``, the default:
   the valves' state at the step's start, which lags their continuous state by half a step;
   ``hold="mid"``: their exact state at the step's middle, a second-order hold, for pressures
   that change within a frame as much as a led plan's do), the user's hand interpolated
   linearly over the step; its energy error at the runs' 1 ms step is tested
   (tests/test_simulation.py: 8e-6 J over a 1 s undamped swing, where the semi-implicit Euler
   step, ``integrator="semi_implicit"``, v += dt q'', q += dt v, gains 0.4 J);
4. the valves advance toward their command (:mod:`exoserve.simulation.valves`).

Everything is deterministic: no clocks, no random numbers. :class:`Simulator` holds what is
built once (the exoskeleton, the dynamics, the planner); :meth:`Simulator.run` one run.
"""

from __future__ import annotations

import gc
from collections.abc import Callable
from dataclasses import dataclass, field
from itertools import chain
from typing import Any

import numpy as np

from exoserve.model.config import ExoConfig, WearerConfig, load_config
from exoserve.planning.planner import Planner
from exoserve.planning.rate_limit import saturated_before_cap
from exoserve.simulation.controllers import Controller, Render, _still, make_controller
from exoserve.simulation.dynamics import ArmDynamics
from exoserve.simulation.scenario import (
    FollowedPath,
    Scenario,
    joint_motion_per_metre,
    joint_motion_per_metre_rows,
)
from exoserve.simulation.stepper import JOINTS, ScalarRk4, valve_stepper
from exoserve.simulation.user import ForceProfile, HandCoupling
from exoserve.simulation.valves import Valves
from exoserve.stiffness.exoskeleton import Exoskeleton
from exoserve.stiffness.inverse_dynamics import InverseDynamics

INTEGRATORS = ("rk4", "semi_implicit")
HOLDS = ("start", "mid")


@dataclass
class Trace:
    """A run's samples, one row per step (N rows), robot frame.

    Attributes:
        t: (N,) time [s]; q: (N, 4) joint angles [rad]; x: (N, 3) hand position [m];
        x_user: (N, 3) the user's hand [m]; p_cmd, p: (N, 8) commanded and actual pressures
        [kPa], pa1..pa4 then pb1..pb4; force: (N, 3) the force the device applies to the hand
        (-F_u) [N]; ideal: (N, 3) the ideal band's pull at the hand [N]; power: (N,) the
        device's power into the user (-F_u . dX/dt) [W]; p_held: (N, 8) the pressures each
        step was integrated at [kPa] (``hold="mid"``; None: ``p``, the step's start);
        capped_statuses: the ``rate_limited`` plans among ``statuses`` counted by the status
        of their plan before the cap (the summary counts a ``saturated_*`` one as saturated,
        an ``infeasible`` one as not holding its torque); ``capped_saturated``: of those, the
        ``saturated_*``.
    """

    controller: str
    scenario: Scenario
    t: np.ndarray
    q: np.ndarray
    x: np.ndarray
    x_user: np.ndarray
    p_cmd: np.ndarray
    p: np.ndarray
    force: np.ndarray
    ideal: np.ndarray
    power: np.ndarray
    statuses: dict[str, int] = field(default_factory=dict)
    dt: float = 0.001
    valve_time_constant: float = 0.0
    valve_max_rate: float = 0.0
    frame_rate: float = 0.0
    joint_motion_per_m: float = 0.0  # the largest |J^+ c| at the frames [rad/m] (scenario.py)
    p_held: np.ndarray | None = None
    capped_statuses: dict[str, int] = field(default_factory=dict)  # rate_limited, by uncapped status

    @property
    def capped_saturated(self) -> int:
        """The ``rate_limited`` plans whose plan before the cap was ``saturated_*``."""
        return sum(n for s, n in self.capped_statuses.items() if saturated_before_cap(s))


class Simulator:
    """What a run needs, built once: the exoskeleton of ``config`` (default: the packaged
    parameters), one arm's dynamics and planner, the valves, the user's coupling.

    Args:
        config: the parameter file.
        arm: ``right`` or ``left``.
        valve_time_constant: overrides ``[valves].time_constant`` [s].
        damping: overrides ``[dynamics].joint_damping`` [N m s/rad].
        user: overrides ``[user]`` (a :class:`HandCoupling`).
        wearer: a wearer's arm in the model (a profile name of the parameter file's
            ``[wearer]``, ``none``, or a :class:`~exoserve.model.config.WearerConfig`); default:
            the empty exoskeleton.
    """

    def __init__(
        self,
        config: ExoConfig | None = None,
        arm: str = "right",
        valve_time_constant: float | None = None,
        damping: float | None = None,
        user: HandCoupling | None = None,
        wearer: str | WearerConfig | None = None,
    ) -> None:
        self.config = cfg = config or load_config()
        self.exo = Exoskeleton(cfg) if wearer is None else Exoskeleton.with_wearer(cfg, wearer)
        self.arm = self.exo.arm(arm)
        jd = cfg.dynamics.joint_damping if damping is None else float(damping)
        self.dynamics = ArmDynamics(self.arm, jd)
        self.inverse_dynamics = InverseDynamics(self.arm.dynamics, jd)
        self.planner = Planner(self.arm, cfg.limits, cfg.planning)
        self.valves = Valves.from_config(cfg, valve_time_constant)
        self.user = user or HandCoupling(cfg.user.stiffness, cfg.user.damping)
        self.dt = cfg.dynamics.step
        self.frame_rate = cfg.controller.frame_rate
        self.sensor_delay = cfg.controller.sensor_delay

    def controller(
        self,
        name: str,
        scenario: Scenario,
        objective: str = "min_pressure",
        rate_limited: bool = False,
        feedforward: bool = True,
        valve_lead: bool = True,
        passivity_observer: bool = True,
    ) -> Controller:
        """A controller of :data:`~exoserve.simulation.controllers.CONTROLLERS` on the scenario's
        band; ``predict`` looks ahead by ``[controller] predict_lookahead`` times (the valve time
        constant + the sensor delay + half a frame) [s]; ``rate_limited``: plans capped at the
        valves' rate over a frame. ``render`` follows the scenario's intended motion (indexed by
        the wearer's progress along the stretch, :class:`~exoserve.simulation.scenario.FollowedPath`,
        or by the clock: ``[controller] intent_index``), with the arm's inverse dynamics fed
        forward (``feedforward``) and the valves led (``valve_lead``), both backed off by its
        passivity observer (``passivity_observer``)."""
        lag = self.valves.time_constant + self.sensor_delay + 0.5 / self.frame_rate
        horizon = self.config.controller.predict_lookahead * lag
        limit = (1.0 / self.frame_rate, self.valves.max_rate) if rate_limited else None
        ctl = make_controller(
            name,
            self.planner,
            scenario.band.target(),
            scenario.start,
            horizon=horizon,
            objective=objective,
            rate_limit=limit,
        )
        if isinstance(ctl, Render):
            cc = self.config.controller
            intent: Callable[[float], Any] | FollowedPath = scenario.intent.motion
            if cc.intent_index == "progress":
                intent = FollowedPath(
                    scenario.intent, scenario.band, self.config.user.stiffness, cc.intent_lock_speed
                )
            elif cc.intent_index == "tracked":
                intent = FollowedPath(
                    scenario.intent,
                    scenario.band,
                    self.config.user.stiffness,
                    cc.intent_lock_speed,
                    tracked=True,
                )
            ctl.configure(
                intent,
                1.0 / self.frame_rate,
                self.valves if valve_lead else None,
                self.sensor_delay,
                self.inverse_dynamics if feedforward else None,
            )
            ctl.observe = passivity_observer
            ctl.reach_slack = cc.reach_slack
            ctl.posture_iterations, ctl.posture_tolerance = cc.posture_iterations, cc.posture_tolerance
            ctl.feedforward_share, ctl.observer_reserve = cc.feedforward_share, cc.observer_reserve
            ctl.observer_horizon, ctl.max_joint_speed = cc.observer_horizon, cc.max_joint_speed
        return ctl

    def run(
        self,
        scenario: Scenario,
        controller: str | Controller,
        integrator: str = "rk4",
        push: ForceProfile | None = None,
        plain: bool = False,
        hold: str = "start",
    ) -> Trace:
        """Simulate ``scenario`` under ``controller`` (a name or a built one) [see module doc].
        ``push``: the user pushes with this force profile instead of moving along the
        scenario's path (no coupling; the run lasts the profile; ``x_user`` is then the hand).
        ``plain``: RK4 by :func:`rk4_step` itself instead of its scalar copy
        (:mod:`exoserve.simulation.stepper`; the reference the fast loop is tested against: the
        same figures to rounding, slower). ``hold``: the pressures each step is integrated at,
        ``start`` or ``mid`` (module doc).

        Python's cyclic garbage collector is paused for the run (and resumed after it, if it
        was running): the loop keeps several lists of floats a step, none in a cycle, and the
        collector's passes over them cost about 8 % of a run."""
        if integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {list(INTEGRATORS)}, got {integrator!r}")
        if hold not in HOLDS:
            raise ValueError(f"hold must be one of {list(HOLDS)}, got {hold!r}")
        collecting = gc.isenabled()
        gc.disable()
        try:
            return self._run(scenario, controller, integrator=integrator, push=push, plain=plain, hold=hold)
        finally:
            if collecting:
                gc.enable()

    def _run(
        self,
        scenario: Scenario,
        controller: str | Controller,
        *,
        integrator: str,
        push: ForceProfile | None,
        plain: bool,
        hold: str,
    ) -> Trace:
        """:meth:`run`, its arguments checked."""
        ctl = self.controller(controller, scenario) if isinstance(controller, str) else controller
        if push is not None and isinstance(ctl, Render):
            ctl.intent = _still  # a push has no intended path
        ctl.reset()
        dyn, valves, user, dt = self.dynamics, self.valves, self.user, self.dt
        duration = scenario.path.duration if push is None else push.duration
        n = int(round(duration / dt)) + 1
        t = np.arange(n) * dt
        if push is None:
            xu, vu = scenario.path.at(t)
            pushed = None
        else:  # no coupling: F_u is the profile's
            xu, vu = np.zeros((n, 3)), np.zeros((n, 3))
            pushed = push.at(t)
        tracked = (
            isinstance(ctl, Render)
            and isinstance(ctl.intent, FollowedPath)
            and ctl.intent.tracked
            and push is None
        )
        frames = frame_steps(n, dt, 1.0 / self.frame_rate).tolist()  # bools (indexed per step)
        delay = int(round(self.sensor_delay / dt))
        band = scenario.band
        ku, du, damping = user.stiffness, user.damping, dyn.damping
        pa, pb = ctl.initial()
        q0 = scenario.start.copy()
        u0 = float(band.potential(dyn.hand(q0)[0]))
        potential_at = band.potential_at  # the energy balance at the frames, on floats
        fast = integrator == "rk4" and not plain and dyn.h == JOINTS  # else the NumPy step
        # The state and the samples: lists of floats in the fast loop (the scalar RK4 of
        # exoserve.simulation.stepper), NumPy arrays otherwise; one row per step either way.
        q: Any = q0
        v: Any = np.zeros(dyn.h)
        p: Any = np.concatenate([pa, pb])
        p_cmd: Any = p.copy()
        if fast:
            stepper = ScalarRk4(dyn, dt, ku, du)
            valve_step = valve_stepper(valves, dt)
            half_step = valve_stepper(valves, 0.5 * dt)
            q, v, p, p_cmd = q.tolist(), v.tolist(), p.tolist(), p_cmd.tolist()
            if pushed is None:
                xs, vs = xu.tolist(), vu.tolist()
            else:
                fs = pushed.tolist()
        q_rows: list[Any] = []
        v_rows: list[Any] = []
        x_rows: list[Any] = []
        f_rows: list[Any] = []
        p_cmd_rows: list[Any] = []
        p_rows: list[Any] = []
        power: list[float] = []
        work: list[float] = []  # the device's work on the user so far [J] (trapezoids), for observers
        held: list[Any] | None = [] if hold == "mid" else None  # the pressures each step ran at
        motion = 0.0  # the largest joint motion per metre along the band [rad/m], at the frames
        x: Any
        for k in range(n):
            q_rows.append(q)
            v_rows.append(v)
            # the sample: the hand, its velocity and F_u at the step's start
            if fast:  # the step's first stage gives them
                j = min(k + 1, n - 1)
                ends = (xs[k], xs[j], vs[k], vs[j]) if pushed is None else (fs[k], fs[j])
                x, xdot, fu = stepper.begin(q, v, ends, pushed is not None)
                pw = -(fu[0] * xdot[0] + fu[1] * xdot[1] + fu[2] * xdot[2])
                f_rows.append([-fu[0], -fu[1], -fu[2]])
            else:
                x, jac = dyn.hand(q)
                xdot = jac @ v
                if pushed is None:
                    fu = ku * (xu[k] - x) + du * (vu[k] - xdot)  # HandCoupling.force, inlined
                else:
                    fu = pushed[k]
                pw = -float(fu @ xdot)
                f_rows.append(-fu)
            if pushed is not None:
                xu[k] = x
            x_rows.append(x)
            power.append(pw)
            work.append(work[k - 1] + 0.5 * dt * (pw + power[k - 1]) if k > 0 else 0.0)
            if frames[k]:  # a frame: plan from the pose sensed `delay` steps ago
                ks = max(k - delay, 0)
                if ks < k:
                    injected = work[ks] + potential_at(x_rows[ks]) - u0
                else:  # this step's work is not in yet
                    injected = work[k - 1] if k > 0 else 0.0
                    injected += potential_at(x) - u0
                qs, vs_ = np.array(q_rows[ks], float), np.array(v_rows[ks], float)
                if tracked:  # the wearer's hand, sensed with the pose
                    assert isinstance(ctl, Render)
                    pa, pb = ctl.command(qs, vs_, k * dt, injected, wearer_hand=xu[ks])
                else:
                    pa, pb = ctl.command(qs, vs_, k * dt, injected)
                if fast:  # the figure on floats, from the step's own Jacobian
                    p_cmd = pa.tolist() + pb.tolist()
                    per_metre = joint_motion_per_metre_rows(stepper.jac[:3], band.direction_at(x))
                else:
                    p_cmd = np.concatenate([pa, pb])
                    c = band.directions(np.asarray(x))
                    per_metre = joint_motion_per_metre(self.arm, np.array(q, float), c, jac)
                motion = max(motion, per_metre)
            p_cmd_rows.append(p_cmd)
            p_rows.append(p)
            if k == n - 1:
                if held is not None:
                    held.append(p)  # the last sample's (no step follows)
                break
            ps = p
            if held is not None:  # the valves' state at the step's middle
                ps = half_step(p, p_cmd) if fast else valves.step(p, p_cmd, 0.5 * dt)
                held.append(ps)
            if fast:
                q, v = stepper.finish(ps)
                p = valve_step(p, p_cmd)
                continue
            if integrator == "semi_implicit":
                tau = dyn.muscle_torque_stacked(q, ps) - damping * v + jac.T @ fu
                v = v + dt * dyn.acceleration(q, v, tau)
                q = q + dt * v
            else:
                force: Callable[[np.ndarray, np.ndarray, float], np.ndarray]
                if pushed is None:
                    force = _Coupled(user, xu[k], vu[k], xu[k + 1], vu[k + 1])
                else:
                    force = _Pushed(pushed[k], pushed[k + 1])
                q, v = rk4_step(dyn, q, v, ps, dt=dt, user_force=force)
            p = valves.step(p, p_cmd, dt)
        stack = _stacked if fast else _arrays
        x_out = stack(x_rows, 3)
        ideal = scenario.band.force(x_out)
        return Trace(
            controller=ctl.name,
            scenario=scenario,
            t=t,
            q=stack(q_rows, dyn.h),
            x=x_out,
            x_user=xu,
            p_cmd=stack(p_cmd_rows, 2 * dyn.h),
            p=stack(p_rows, 2 * dyn.h),
            force=stack(f_rows, 3),
            ideal=ideal,
            power=np.array(power),
            statuses=dict(ctl.statuses),
            capped_statuses=dict(ctl.capped_statuses),
            dt=dt,
            valve_time_constant=valves.time_constant,
            valve_max_rate=valves.max_rate,
            frame_rate=self.frame_rate,
            joint_motion_per_m=motion,
            p_held=None if held is None else stack(held, 2 * dyn.h),
        )


def _stacked(rows: list[list[float]], width: int) -> np.ndarray:
    """(N, width) float array of N rows of ``width`` floats, by one pass over their items (the
    fast loop's samples: a third quicker than NumPy's conversion of a list of lists)."""
    return np.fromiter(chain.from_iterable(rows), float, len(rows) * width).reshape(len(rows), width)


def _arrays(rows: list[Any], width: int) -> np.ndarray:
    """(N, width) float array of N rows (arrays or sequences of ``width`` numbers)."""
    return np.array(rows, float).reshape(len(rows), width)


def frame_steps(n: int, dt: float, frame: float) -> np.ndarray:
    """(n,) bool: the loop's steps (dt [s] each, from t = 0) at which a frame falls, every
    ``frame`` [s]: the first step at or after each frame's time (the frames fall on the steps,
    so a frame that is not a whole number of steps starts up to one step late)."""
    out = np.zeros(n, dtype=bool)
    next_frame = 0.0
    for k in range(n):
        if k * dt >= next_frame - 1e-12:
            out[k] = True
            next_frame += frame
    return out


class _Coupled:
    """The user's force F_u [N] over one step, the user's hand interpolated linearly."""

    def __init__(self, user: HandCoupling, x0, v0, x1, v1) -> None:
        self.user, self.x0, self.v0, self.dx, self.dv = user, x0, v0, x1 - x0, v1 - v0

    def __call__(self, x: np.ndarray, xdot: np.ndarray, s: float) -> np.ndarray:
        return self.user.force(self.x0 + s * self.dx, self.v0 + s * self.dv, x, xdot)


class _Pushed:
    """The user's pushing force F_u [N] over one step, linear between its ends."""

    def __init__(self, f0: np.ndarray, f1: np.ndarray) -> None:
        self.f0, self.df = f0, f1 - f0

    def __call__(self, x: np.ndarray, xdot: np.ndarray, s: float) -> np.ndarray:
        return self.f0 + s * self.df


def rk4_step(
    dyn: ArmDynamics,
    q: np.ndarray,
    v: np.ndarray,
    p: np.ndarray,
    dt: float,
    user_force: Callable[[np.ndarray, np.ndarray, float], np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """One classical Runge-Kutta step dt [s] of (q [rad], v [rad/s]) at fixed pressures p (8,)
    [kPa] (pa then pb); ``user_force(X [m], dX/dt [m/s], s)`` [N] is the user's force on the
    hand at the fraction s in [0, 1] of the step (None: no user)."""
    damping = dyn.damping

    def f(qq: np.ndarray, vv: np.ndarray, s: float) -> np.ndarray:
        tau = dyn.muscle_torque_stacked(qq, p) - damping * vv
        if user_force is not None:
            x, jac = dyn.hand(qq)
            tau = tau + jac.T @ user_force(x, jac @ vv, s)
        return dyn.acceleration(qq, vv, tau)

    a1 = f(q, v, 0.0)
    q2, v2 = q + 0.5 * dt * v, v + 0.5 * dt * a1
    a2 = f(q2, v2, 0.5)
    q3, v3 = q + 0.5 * dt * v2, v + 0.5 * dt * a2
    a3 = f(q3, v3, 0.5)
    q4, v4 = q + dt * v3, v + dt * a3
    a4 = f(q4, v4, 1.0)
    return q + dt / 6.0 * (v + 2.0 * v2 + 2.0 * v3 + v4), v + dt / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
