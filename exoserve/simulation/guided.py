r"""Guidance scenes: the robot in charge carries the arm along the gymnastics path (docs/simulation.md).

The offline guided plan (:mod:`exoserve.planning.guidance`) of the gymnastics exercise's path,
(40, 15, 45, 10) deg to (65, 20, 65, 20) deg and back by minimum jerk in ``leg`` s each way,
sampled at the controller's frame rate, is played open loop by :class:`GuidedSchedule`: at
each frame the command of the latest point at or before it. :meth:`Simulator.run
<exoserve.simulation.run.Simulator.run>` (the same arm, valves and integrator as every other
run) simulates it with one of three wearers, as the user's force on the hand F_u [N]:

* ``relaxed``: no force of their own (F_u = 0; their arm's weight and inertia are the model's
  where the model has a wearer);
* ``resisting``: a spring of ``resist_stiffness`` [N/m] (500, ASSUMED) toward the hand's start
  position (the wearer holds back);
* ``leading``: the wearer's hand ``lead`` s (0.1, ASSUMED) ahead of the path, coupled by the
  parameter file's ``[user]`` impedance (the wearer pulls the arm along).

The path is sampled at the frames as the loop plays them: a 90 Hz frame falls on the first
1 ms step at or after its time (:func:`~exoserve.simulation.run.frame_steps`: 0, 12, 23, 34 ms
...), so each point's plan is for the time its command takes effect.

:func:`summarise` reports the tracking error (hand [m], joints [deg], RMS and worst), the force
at the cuffs (F_u [N]), the peak pressures and pressure rates against the valves' limits, the
joints' least margin to their actuation ranges [deg], the energy (the muscles' work against the
path's: :math:`\int \tau_m \cdot \dot q\,dt` of the run against
:math:`\int (M\ddot q + C\dot q + D\dot q + G)\cdot\dot q\,dt` along the path itself [J],
and what of the difference is left in the arm at the run's end: its potential and kinetic energy
there against the start's [J], the path itself ending where it starts; the difference's largest
value over the run's steps, the muscles' work so far against the path's need so far (its
energy there against its start's, plus its damping's loss so far) [J]; and
the difference once the arm is brought to rest under the end's constant pressures, where the
muscles are springs whose work to the path's end is the fall of their potential
:math:`\sum (k_0 + k_1 p) d^3 / 3` [J]) and the plan's statuses; for the resisting wearer,
the error the plan's stiffness predicts, :math:`e = (K_c + K_w I)^{-1} K_w (X_{path} - X_w)`
at each frame, against the measured one.
"""

from __future__ import annotations

import collections
import copy
from dataclasses import asdict, dataclass

import numpy as np
import pinocchio as pin

from exoserve.planning.guidance import Guide, GuidedPath, GuidedPlan, ValveModel, minimum_jerk
from exoserve.planning.targets import DirectionTarget
from exoserve.simulation.band import Band
from exoserve.simulation.run import Simulator, Trace, frame_steps
from exoserve.simulation.scenario import Scenario
from exoserve.simulation.user import HandCoupling

# The gymnastics exercise's path ends [deg] (exoserve/data/gymnastics.toml's middle points).
PATH_FROM_DEG = (40.0, 15.0, 45.0, 10.0)
PATH_TO_DEG = (65.0, 20.0, 65.0, 20.0)
WEARERS = ("relaxed", "resisting", "leading")
# ASSUMED scene numbers: the guidance stiffness along the path's chord [N/m] (within the
# reachable 74-150 N/m along it at both ends), the still time before and after [s], the
# resisting wearer's stiffness [N/m], the leading wearer's lead [s].
GUIDE_STIFFNESS = 100.0
PAUSE = 0.25
RESIST_STIFFNESS = 500.0
LEAD = 0.1


class _Still:
    """The still ``start`` [m] (a resisting wearer's hand, or no hand) as a path."""

    def __init__(self, x: np.ndarray, duration: float) -> None:
        self.x, self.duration = np.asarray(x, float), float(duration)

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = np.asarray(t).size
        return np.tile(self.x, (n, 1)), np.zeros((n, 3))


class _Sampled:
    """A hand path sampled at times [s] (positions [m], velocities [m/s]), linear between."""

    def __init__(self, t: np.ndarray, x: np.ndarray, v: np.ndarray, duration: float) -> None:
        self.t, self.x, self.v, self.duration = t, x, v, float(duration)

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t, float)
        cols = [np.interp(t, self.t, self.x[:, i]) for i in range(3)]
        vels = [np.interp(t, self.t, self.v[:, i]) for i in range(3)]
        return np.stack(cols, axis=1), np.stack(vels, axis=1)


class GuidedSchedule:
    """The guided plan played open loop: the controller interface :meth:`Simulator.run` calls
    (``initial``, ``command``, ``reset``, ``statuses``), each frame the command [kPa] of the
    latest point at or before the frame's time [s]."""

    name = "guided"

    def __init__(self, plan: GuidedPlan) -> None:
        self.plan = plan
        self.t = np.array([p.t for p in plan.points])
        self.statuses = plan.statuses
        # rate_limited points by the status of their plan before the cap (the summary's shares)
        self.capped_statuses = dict(
            collections.Counter(p.plan.uncapped_status for p in plan.points if p.plan.uncapped_status)
        )

    def reset(self) -> None:
        """Nothing to reset (the schedule has no state)."""

    def initial(self) -> tuple[np.ndarray, np.ndarray]:
        """The first point's plan [kPa]: the valves' state at the start."""
        first = self.plan.points[0].plan
        return first.pressure_a, first.pressure_b

    def command(
        self, q: np.ndarray, v: np.ndarray, t: float = 0.0, injected: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(pa, pb) [kPa] at time t [s]; the sensed pose is not used (open loop)."""
        i = int(np.clip(np.searchsorted(self.t, t + 1e-9, side="right") - 1, 0, self.t.size - 1))
        return self.plan.command_a[i], self.plan.command_b[i]


def exercise(
    leg: float, frame_rate: float, pause: float = PAUSE, step: float | None = None
) -> tuple[np.ndarray, ...]:
    """The gymnastics path there and back, ``leg`` [s] each way, still ``pause`` [s] before and
    after: (t (N,) [s] at ``frame_rate`` [Hz], q [rad], q' [rad/s], q'' [rad/s^2], each (N, 4)).
    ``step`` [s]: at the frames as a loop of that step plays them instead (the first step at
    or after each frame's time, :func:`~exoserve.simulation.run.frame_steps`), ending at the
    path's end."""
    duration = 2.0 * pause + 2.0 * leg
    t: np.ndarray
    if step is None:
        t = np.arange(int(round(duration * frame_rate)) + 1) / frame_rate
    else:
        n = int(round(duration / step)) + 1
        t = np.flatnonzero(frame_steps(n, step, 1.0 / frame_rate)) * step
        if t[-1] < (n - 1) * step:
            t = np.append(t, (n - 1) * step)
    return (t, *exercise_at(t, leg, pause))


def exercise_at(t: np.ndarray, leg: float, pause: float = PAUSE) -> tuple[np.ndarray, ...]:
    """The gymnastics path of :func:`exercise` at any times t (N,) [s]: (q [rad], q' [rad/s],
    q'' [rad/s^2]), each (N, 4), exact."""
    a, b = np.radians(PATH_FROM_DEG), np.radians(PATH_TO_DEG)
    out = minimum_jerk(a, b, leg, t - pause)
    back = minimum_jerk(b, a, leg, t - pause - leg)
    first = (t < pause + leg)[:, None]
    q, qd, qdd = (np.where(first, o, r) for o, r in zip(out, back, strict=True))
    return q, qd, qdd


@dataclass(frozen=True)
class GuidedSummary:
    """A guided run's figures (module doc); units in the names."""

    wearer: str
    leg_s: float
    valve_lead: bool
    feedforward: bool
    guide_stiffness_n_per_m: float
    hand_rms_error_m: float
    hand_worst_error_m: float
    joint_rms_error_deg: float
    joint_worst_error_deg: float
    cuff_rms_force_n: float
    cuff_max_force_n: float
    peak_pressure_kpa: float
    least_pressure_kpa: float
    peak_command_kpa: float
    least_command_kpa: float
    peak_rate_kpa_s: float
    valve_max_rate_kpa_s: float
    range_margin_deg: float
    muscle_work_j: float
    path_work_j: float
    excess_work_j: float
    end_energy_j: float
    peak_excess_work_j: float
    rest_excess_work_j: float
    predicted_rms_error_m: float | None
    error_to_prediction: float | None
    clipped_commands: int
    plan_statuses: dict[str, int]

    def as_dict(self) -> dict:
        """The fields (JSON-ready)."""
        return asdict(self)


@dataclass(frozen=True)
class _Options:
    """A guided run's settings: the wearer's behaviour, seconds per leg, the guidance stiffness
    [N/m], the valve lead and the feedforward."""

    wearer: str
    leg: float
    stiffness: float
    valve_lead: bool
    feedforward: bool


class GuidedScenes:
    """Guided runs on a :class:`Simulator` (its arm, dynamics and valves; the wearer its
    exoskeleton's). ``planned_on``: the simulator whose planner and inverse dynamics plan the
    path (default ``sim``'s; e.g. the empty exo's, to show a plan that ignores the wearer)."""

    def __init__(self, sim: Simulator, planned_on: Simulator | None = None) -> None:
        self.sim = sim
        self.planned_on = planned_on or sim
        cfg = sim.config
        self.valves = ValveModel(
            sim.valves.time_constant, sim.valves.max_rate, cfg.pressure.min_kpa, cfg.pressure.max_kpa
        )

    def direction(self) -> np.ndarray:
        """The path's chord (unit, robot frame): the guidance stiffness's direction."""
        chain = self.sim.arm.chain
        d = chain.position(np.radians(PATH_TO_DEG)) - chain.position(np.radians(PATH_FROM_DEG))
        return d / np.linalg.norm(d)

    def plan(
        self,
        leg: float,
        stiffness: float = GUIDE_STIFFNESS,
        valve_lead: bool = True,
        feedforward: bool = True,
    ) -> tuple[GuidedPath, GuidedPlan]:
        """The guided path and its offline plan at ``leg`` [s] per leg, ``stiffness`` [N/m]."""
        # at the frames as the loop plays them (on its steps), the motion exact, not differentiated
        t, q, qd, qdd = exercise(leg, self.sim.frame_rate, step=self.sim.dt)
        path = GuidedPath(t, q, DirectionTarget(self.direction(), stiffness), qd, qdd)
        guide = Guide(
            self.planned_on.planner,
            self.planned_on.inverse_dynamics,
            self.valves,
            path,
            feedforward=feedforward,
            valve_lead=valve_lead,
        )
        return path, guide.plan()

    def run(
        self,
        wearer: str,
        leg: float,
        stiffness: float = GUIDE_STIFFNESS,
        valve_lead: bool = True,
        feedforward: bool = True,
    ) -> tuple[Trace, GuidedSummary]:
        """Simulate one guided scene (module doc) and summarise it."""
        if wearer not in WEARERS:
            raise ValueError(f"wearer must be one of {list(WEARERS)}, got {wearer!r}")
        path, plan = self.plan(leg, stiffness, valve_lead, feedforward)
        sim = copy.copy(self.sim)  # the same arm, dynamics and valves; the wearer's coupling
        chain = sim.arm.chain
        x_path = np.array([chain.position(q) for q in path.q])
        duration = float(path.t[-1])
        hand: _Still | _Sampled
        if wearer == "relaxed":
            sim.user = HandCoupling(0.0, 0.0)
            hand = _Still(x_path[0], duration)
        elif wearer == "resisting":
            sim.user = HandCoupling(RESIST_STIFFNESS, 0.0)
            hand = _Still(x_path[0], duration)
        else:
            sim.user = self.sim.user
            v_path = np.gradient(x_path, path.t, axis=0)
            hand = _Sampled(path.t - LEAD, x_path, v_path, duration)
        none = Band(x_path[0] + np.array([0.0, 0.0, 10.0]), 0.0, 0.0)  # no band: no pull, no potential
        scene = Scenario(
            name="guided-" + wearer,
            arm=sim.arm.name,
            band=none,
            start=path.q[0],
            path=hand,  # type: ignore[arg-type]
            stretch_asked=0.0,
        )
        # each step at the valves' state in its middle: a led plan's pressures change within a
        # frame, and the step's start would lag them by half a step (docs/simulation.md)
        trace = sim.run(scene, GuidedSchedule(plan), hold="mid")  # type: ignore[arg-type]
        options = _Options(
            wearer=wearer, leg=leg, stiffness=stiffness, valve_lead=valve_lead, feedforward=feedforward
        )
        return trace, self.summarise(trace, path, plan, options)

    def summarise(self, trace: Trace, path: GuidedPath, plan: GuidedPlan, options: _Options) -> GuidedSummary:
        """The figures of a guided run (module doc)."""
        wearer, leg, stiffness = options.wearer, options.leg, options.stiffness
        valve_lead, feedforward = options.valve_lead, options.feedforward
        sim, dt = self.sim, trace.dt
        chain = sim.arm.chain
        q_path = np.stack([np.interp(trace.t, path.t, path.q[:, j]) for j in range(path.q.shape[1])], axis=1)
        x_path = np.array([chain.position(q) for q in q_path])
        hand_err = np.linalg.norm(trace.x - x_path, axis=1)
        joint_err = np.degrees(np.abs(trace.q - q_path))
        cuff = np.linalg.norm(trace.force, axis=1)
        rate = np.abs(np.diff(trace.p, axis=0)) / dt
        joints = sim.arm.joints
        margin = np.minimum(trace.q - joints.qmin, joints.qmax - trace.q)
        # energy: the muscles' work on the arm, and the path's own need
        dyn = sim.dynamics  # each step at its own pressures (as the integrator holds them), mid-step angles
        mid, dq = 0.5 * (trace.q[1:] + trace.q[:-1]), np.diff(trace.q, axis=0)
        held = trace.p if trace.p_held is None else trace.p_held
        work = [dyn.muscle_torque_stacked(q, p) @ d for q, p, d in zip(mid, held[:-1], dq, strict=True)]
        qd, qdd = path.motion()
        inv = sim.inverse_dynamics
        need = np.array(
            [
                (inv.inertia_coriolis_damping_torque(q, a, b) + chain.kinematics(q).gravity) @ a
                for q, a, b in zip(path.q, qd, qdd, strict=True)
            ]
        )
        muscle_work = float(np.sum(work))
        path_work = float(np.trapezoid(need, path.t))
        # the excess at every step: the muscles' work so far against the path's need so far,
        # the path's energy (exact, at the step's time) against its start's plus its damping's
        # dissipation so far (trapezoids at the step)
        model, data = dyn.model, dyn.data
        qp, vp, _ = exercise_at(trace.t, leg)
        path_energy = np.array(
            [
                pin.computeKineticEnergy(model, data, q, v) + pin.computePotentialEnergy(model, data, q)
                for q, v in zip(qp, vp, strict=True)
            ]
        )
        loss = dyn.damping * np.sum(vp**2, axis=1)
        needed = (
            path_energy
            - path_energy[0]
            + np.concatenate([[0.0], np.cumsum(0.5 * dt * (loss[1:] + loss[:-1]))])
        )
        peak_excess = float(np.max(np.concatenate([[0.0], np.cumsum(work)]) - needed))
        # brought to rest: at the end's (constant) pressures the muscles are springs, whose work
        # from the end's angles to the path's end (their equilibrium) is the fall of their
        # potential; the path needs nothing more
        pa, pb = trace.p[-1, : dyn.h], trace.p[-1, dyn.h :]
        settle = dyn.muscle_energy(trace.q[-1], pa, pb) - dyn.muscle_energy(path.q[-1], pa, pb)
        # what the excess left in the arm: its potential and kinetic energy at the run's end
        # against its start (the path's own end is its start: none there)
        v_end = (trace.q[-1] - trace.q[-2]) / dt
        end_energy = float(
            pin.computePotentialEnergy(model, data, trace.q[-1])
            + pin.computeKineticEnergy(model, data, trace.q[-1], v_end)
            - pin.computePotentialEnergy(model, data, trace.q[0])
        )
        predicted = ratio = None
        if wearer == "resisting":
            x_w = x_path[0]
            kc = [p.plan.cartesian_stiffness for p in plan.points]
            if all(k is not None for k in kc):
                k_at = np.array(kc)[np.clip(np.searchsorted(path.t, trace.t + 1e-9) - 1, 0, len(kc) - 1)]
                kw = RESIST_STIFFNESS * np.eye(3)
                e_pred = np.array(
                    [np.linalg.solve(k + kw, kw @ (xp - x_w)) for k, xp in zip(k_at, x_path, strict=True)]
                )
                predicted = float(np.sqrt(np.mean(np.sum(e_pred**2, axis=1))))
                ratio = float(np.sqrt(np.mean(hand_err**2))) / predicted
        return GuidedSummary(
            wearer=wearer,
            leg_s=float(leg),
            valve_lead=valve_lead,
            feedforward=feedforward,
            guide_stiffness_n_per_m=float(stiffness),
            hand_rms_error_m=float(np.sqrt(np.mean(hand_err**2))),
            hand_worst_error_m=float(hand_err.max()),
            joint_rms_error_deg=float(np.sqrt(np.mean(joint_err**2))),
            joint_worst_error_deg=float(joint_err.max()),
            cuff_rms_force_n=float(np.sqrt(np.mean(cuff**2))),
            cuff_max_force_n=float(cuff.max()),
            peak_pressure_kpa=float(trace.p.max()),
            least_pressure_kpa=float(trace.p.min()),
            peak_command_kpa=float(trace.p_cmd.max()),
            least_command_kpa=float(trace.p_cmd.min()),
            peak_rate_kpa_s=float(rate.max()),
            valve_max_rate_kpa_s=float(sim.valves.max_rate),
            range_margin_deg=float(np.degrees(margin.min())),
            muscle_work_j=muscle_work,
            path_work_j=path_work,
            excess_work_j=muscle_work - path_work,
            end_energy_j=end_energy,
            peak_excess_work_j=peak_excess,
            rest_excess_work_j=muscle_work - path_work + settle,
            predicted_rms_error_m=predicted,
            error_to_prediction=ratio,
            clipped_commands=plan.clipped,
            plan_statuses=dict(plan.statuses),
        )


def format_guided(rows: list[GuidedSummary]) -> str:
    """The guided runs as a table (hand [mm], joints [deg], cuff force [N], pressures [kPa],
    rates [kPa/s], energy [mJ])."""
    head = (
        "wearer     leg_s lead ff  hand_rms_mm hand_worst_mm joint_rms_deg joint_worst_deg cuff_rms_N "
        "cuff_worst_N p_min..p_max_kPa peak_rate/limit_kPa_s range_margin_deg muscle/path/left_mJ "
        "excess_end/peak/rest_mJ err/predicted clipped statuses"
    )
    lines = [head]
    for r in rows:
        ratio = "-" if r.error_to_prediction is None else f"{r.error_to_prediction:.3f}"
        lines.append(
            f"{r.wearer:<10} {r.leg_s:5.2f} {'yes' if r.valve_lead else 'no':<4} "
            f"{'yes' if r.feedforward else 'no':<3} {1e3 * r.hand_rms_error_m:11.3f} "
            f"{1e3 * r.hand_worst_error_m:12.3f} {r.joint_rms_error_deg:13.3f} "
            f"{r.joint_worst_error_deg:15.3f} "
            f"{r.cuff_rms_force_n:10.2f} {r.cuff_max_force_n:12.2f} "
            f"{r.least_pressure_kpa:6.1f}..{r.peak_pressure_kpa:6.1f} "
            f"{r.peak_rate_kpa_s:8.0f}/{r.valve_max_rate_kpa_s:.0f} {r.range_margin_deg:16.2f} "
            f"{1e3 * r.muscle_work_j:7.2f}/{1e3 * r.path_work_j:.2f}/{1e3 * r.end_energy_j:.2f} "
            f"{1e3 * r.excess_work_j:+.3f}/{1e3 * r.peak_excess_work_j:+.3f}/"
            f"{1e3 * r.rest_excess_work_j:+.3f} "
            f"{ratio:>13} {r.clipped_commands:7d} "
            + ",".join(f"{k}:{v}" for k, v in sorted(r.plan_statuses.items()))
        )
    return "\n".join(lines)
