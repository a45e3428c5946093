r"""Random reachable scenes: how the controllers generalise (``exoserve simulate --random N``).

Each scene is drawn from a seeded generator (``numpy.random.default_rng(seed)``), so a seed gives
the same scenes on every machine:

* a start posture uniform within the actuation ranges (the middle 80 % of each);
* a band of 50-200 N/m whose anchor lies in a random direction from the hand, 0.3-0.8 m away;
  half the scenes start near the rest length (0-3 cm past it), half preloaded (15-40 cm past);
* a stretch of 5-25 cm asked for, cut where the scene stops being reachable along the band's
  line: where the arm can no longer follow it (the hand's reach, a joint at a range end), where
  the plan at the line's reference posture is not ``ok`` (the band's stiffness and pull out of
  the plans' reach: ``saturated_*``, ``infeasible``, ``unstable``) or where the line runs near a
  singularity (joint motion per metre along it past
  :data:`~exoserve.simulation.summary.NEAR_SINGULAR`, where the joints' own damping and inertia
  dominate what the user feels). A scene with less than 5 cm (the asked range's lower end) left
  is drawn again, as is one whose pull the planner's limits refuse; ``refused`` counts why;
* a user of 1-3 kN/m (damping 30 N s/m), valves of 10-80 ms (the parameter file's rate);
* the user moves at the speeds asked for; the motion the scene *intends* (the ``render``
  controller's) is the same path at a speed off by up to 15 % either way, drawn per scene (a
  VR scene's nominal motion is not what the user does).

:func:`random_study` runs each controller on each scene and :func:`format_random` prints each
controller's median, p90 and worst of the RMS and worst errors (% of the swing k * stretch),
the felt slopes' largest miss of k [%], the runs that inject energy and the largest drift of
the redundant joint [deg] (the posture's distance from the reference posture of the hand's
position, at the frames).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from exoserve.errors import InputError
from exoserve.model.config import ExoConfig, load_config, parse_config
from exoserve.planning.planner import Planner
from exoserve.planning.posture import ReferencePosture
from exoserve.simulation.band import Band
from exoserve.simulation.controllers import CONTROLLERS
from exoserve.simulation.run import Simulator
from exoserve.simulation.scenario import Scenario, joint_motion_per_metre, reachable_stretch
from exoserve.simulation.summary import (
    INFEASIBLE_FLAG,
    NEAR_SINGULAR,
    SATURATED_FLAG,
    Summary,
    injects_energy,
    summarize,
)
from exoserve.simulation.user import HandCoupling, StretchPath
from exoserve.stiffness.exoskeleton import Arm

# The smallest stretch within reach [m] a drawn scene keeps: the asked range's lower end.
MIN_STRETCH = 0.05
# The intended motion's speed is the user's times 1 + U(-INTENT_SPEED_ERROR, +INTENT_SPEED_ERROR).
INTENT_SPEED_ERROR = 0.15


@dataclass(frozen=True)
class RandomScene:
    """One drawn scene: the scenario per speed, the user's stiffness [N/m], the valves' time
    constant [s] and whether it starts preloaded."""

    scenarios: list[Scenario]
    user_stiffness: float
    valve_time_constant: float
    preloaded: bool


@dataclass(frozen=True)
class RandomRun:
    """One controller on one scene at one speed: its summary, the redundant joint's largest
    drift [deg], the scene's index."""

    scene: int
    summary: Summary
    posture_drift_deg: float
    preloaded: bool


# Why a drawn scene was drawn again (the keys of ``refused``).
REFUSED_SHORT = "less than 5 cm reachable"
REFUSED_PULL = "pull refused by the planner's limits"


def draw_scenes(
    n: int,
    seed: int,
    speeds: Sequence[float],
    config: ExoConfig | None = None,
    refused: dict[str, int] | None = None,
) -> list[RandomScene]:
    """``n`` reachable scenes from ``seed`` (module doc), one scenario per speed [m/s] each;
    ``refused``: counts the scenes drawn again, by why (what ended the reach of a short one)."""
    cfg = config or load_config()
    rng = np.random.default_rng(seed)
    sim = Simulator(cfg)
    arm, planner = sim.arm, sim.planner
    lo = np.radians([j.actuation_range_deg[0] for j in cfg.joints])
    hi = np.radians([j.actuation_range_deg[1] for j in cfg.joints])
    out: list[RandomScene] = []
    while len(out) < n:
        start = lo + (hi - lo) * rng.uniform(0.1, 0.9, lo.size)
        k = float(rng.uniform(50.0, 200.0))
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        length = float(rng.uniform(0.3, 0.8))
        preloaded = bool(rng.uniform() < 0.5)
        past = float(rng.uniform(0.15, 0.40) if preloaded else rng.uniform(0.0, 0.03))
        stretch = float(rng.uniform(0.05, 0.25))
        ku = float(rng.uniform(1000.0, 3000.0))
        tau = float(rng.uniform(0.010, 0.080))
        intent_factor = 1.0 + float(rng.uniform(-INTENT_SPEED_ERROR, INTENT_SPEED_ERROR))
        x0 = arm.chain.position(start)
        band = Band(x0 + length * direction, k, max(length - past, 0.0))
        why: list[str] = []
        renderable = _renderable(arm, planner, band, -direction, why)
        try:  # the planner must take the band's pull at the start and at the far end
            planner.check_hand_force(band.force(x0))
            reach = reachable_stretch(arm, start, -direction, stretch, accept=renderable)
            planner.check_hand_force(band.force(x0 - reach * direction))
        except InputError:
            _count(refused, REFUSED_PULL)
            continue
        if reach < MIN_STRETCH:
            _count(refused, f"{REFUSED_SHORT} ({why[-1] if why else 'the arm reach or a range end'})")
            continue
        hold = x0 - band.force(x0) / ku
        scs = []
        for v in speeds:
            path = StretchPath(hold, -direction, reach, float(v), acceleration=10.0, pause=0.2)
            scs.append(
                Scenario(
                    name=f"random-{seed}-{len(out)}",
                    arm="right",
                    band=band,
                    start=start,
                    path=path,
                    stretch_asked=stretch,
                    intended=replace(path, speed=float(v) * intent_factor),
                )
            )
        out.append(RandomScene(scs, ku, tau, preloaded))
    return out


def _renderable(
    arm: Arm, planner: Planner, band: Band, away: np.ndarray, why: list[str]
) -> Callable[[np.ndarray, float], bool]:
    """The test of a posture q [rad] on the line (module doc): the plan at q meets the band
    (status ``ok``), and the joints move no more than :data:`NEAR_SINGULAR` per metre of the
    hand along unit ``away``; a failure appends its reason to ``why``."""

    def test(q: np.ndarray, s: float) -> bool:
        if joint_motion_per_metre(arm, q, away) > NEAR_SINGULAR:
            why.append("near-singular line")
            return False
        try:
            status = planner.plan(q, band.target()).status
        except InputError:
            status = "refused"
        if status != "ok":
            why.append(f"plan {status}")
            return False
        return True

    return test


def _count(counts: dict[str, int] | None, key: str) -> None:
    if counts is not None:
        counts[key] = counts.get(key, 0) + 1


def posture_drift(
    sim: Simulator, trace_q: np.ndarray, trace_x: np.ndarray, start: np.ndarray, every: int
) -> float:
    """The largest distance [deg] of the posture from the reference posture of the hand's
    position (the redundant motion), at every ``every``-th sample."""
    ik = ReferencePosture(sim.arm, start, iterations=8)
    q_ref = start.copy()
    worst = 0.0
    for k in range(0, trace_q.shape[0], every):
        q_ref, _ = ik.solve(trace_x[k], q_ref)
        worst = max(worst, float(np.degrees(np.abs(trace_q[k] - q_ref).max())))
    return worst


def scene_simulator(
    scene: RandomScene, config: ExoConfig, time_constant: float | None = None, max_rate: float | None = None
) -> Simulator:
    """The simulator of ``scene``: ``config`` with the scene's valves (time constant [s], or
    ``time_constant``; the parameter file's rate [kPa/s], or ``max_rate``) and its user's
    stiffness [N/m] (the parameter file's damping)."""
    data = config.model_dump()
    data["valves"]["time_constant"] = scene.valve_time_constant if time_constant is None else time_constant
    if max_rate is not None:
        data["valves"]["max_rate"] = max_rate
    return Simulator(
        parse_config(data, "random scene"), user=HandCoupling(scene.user_stiffness, config.user.damping)
    )


def random_study(
    n: int,
    seed: int,
    speeds: Sequence[float] = (0.3,),
    controllers: Sequence[str] = CONTROLLERS,
    config: ExoConfig | None = None,
    passivity_observer: bool = True,
    progress: Callable[[int, int], None] | None = None,
    refused: dict[str, int] | None = None,
) -> list[RandomRun]:
    """Each controller on ``n`` random scenes (:func:`draw_scenes`, ``refused`` as its) at each
    speed [m/s] (``passivity_observer``: the ``render`` controller's); ``progress(done,
    total)``: called after each run (counts of runs)."""
    cfg = config or load_config()
    runs: list[RandomRun] = []
    scenes = draw_scenes(n, seed, speeds, cfg, refused)
    total = sum(len(s.scenarios) for s in scenes) * len(controllers)
    for i, scene in enumerate(scenes):
        sim = scene_simulator(scene, cfg)
        for sc in scene.scenarios:
            for name in controllers:
                trace = sim.run(sc, sim.controller(name, sc, passivity_observer=passivity_observer))
                drift = posture_drift(sim, trace.q, trace.x, sc.start, every=10)
                runs.append(RandomRun(i, summarize(trace), drift, scene.preloaded))
                if progress is not None:
                    progress(len(runs), total)
    return runs


def _stats(values: list[float]) -> tuple[float, float, float]:
    a = np.asarray(values, float)
    return float(np.median(a)), float(np.percentile(a, 90)), float(a.max())


def format_random(runs: Sequence[RandomRun], n: int, seed: int, refused: dict[str, int] | None = None) -> str:
    """Per controller and speed: median / p90 / worst of the RMS and worst errors [% of the
    swing], the slopes' largest miss of k [%], runs injecting energy, the largest posture drift,
    the runs with more than a tenth of their plans saturated and those with any plan infeasible;
    ``refused`` (:func:`draw_scenes`'): a line saying how many draws were drawn again, and why."""
    rows = [
        f"{n} random scenes, seed {seed} (errors as % of the swing k * stretch: median / p90 / worst)",
        f"{'controller':>10} {'speed':>5} {'rms %':>20} {'worst %':>20} {'slope miss %':>20} "
        f"{'inject':>6} {'drift deg':>9} {'sat>10%':>7} {'infeas':>6}",
    ]
    keys = sorted({(r.summary.controller, r.summary.speed_m_s) for r in runs}, key=lambda k: (k[1], k[0]))
    order = {c: i for i, c in enumerate(CONTROLLERS)}
    keys.sort(key=lambda k: (k[1], order.get(k[0], 99)))
    for name, speed in keys:
        sel = [r for r in runs if r.summary.controller == name and r.summary.speed_m_s == speed]
        rms = _stats([r.summary.rms_error_swing_percent for r in sel])
        worst = _stats([r.summary.worst_error_swing_percent for r in sel])
        miss = []
        for r in sel:
            s, k = r.summary, r.summary.band_stiffness_n_per_m
            slopes = [x for x in (s.slope_out_n_per_m, s.slope_back_n_per_m) if x == x]
            miss.append(max((abs(x / k - 1.0) * 100.0 for x in slopes), default=float("nan")))
        slope = _stats([m for m in miss if m == m] or [float("nan")])
        inject = sum(1 for r in sel if injects_energy(r.summary))
        drift = max(r.posture_drift_deg for r in sel)
        sat = sum(1 for r in sel if r.summary.saturated_share > SATURATED_FLAG)
        infeasible = sum(1 for r in sel if r.summary.infeasible_share > INFEASIBLE_FLAG)

        def fmt(t: tuple[float, float, float]) -> str:
            return f"{t[0]:6.2f} {t[1]:6.2f} {t[2]:6.1f}"

        rows.append(
            f"{name:>10} {speed:5.2f} {fmt(rms):>20} {fmt(worst):>20} {fmt(slope):>20} "
            f"{inject:>3}/{len(sel):<2} {drift:9.1f} {sat:>7} {infeasible:>6}"
        )
    if refused:
        why = "; ".join(f"{v} {k}" for k, v in sorted(refused.items(), key=lambda kv: -kv[1]))
        rows.append(f"drawn again (not reachable): {sum(refused.values())} ({why})")
    return "\n".join(rows)
