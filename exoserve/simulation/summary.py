r"""A run's figures: the force along the band against the ideal, the energy, the lag.

Along the band (c = (N - X)/l at the device's hand X): the rendered force :math:`(-F_u)\cdot c`
and the ideal :math:`k \max(0, l - l_0)` [N]; their difference in N (RMS), as % of the swing
k * stretch (the force the stretch itself adds: RMS and worst, the headline) and as % of the
run's largest ideal force (RMS and worst; a preloaded band makes these small). The felt slope
[N/m]: the least-squares slope of the rendered force against the band's length during each
cruise (the user at constant speed, out and back), against the ideal k. The share of the plans
whose status is ``saturated_*`` (the target out of the plans' reach), and of those that are
``infeasible`` (a joint's torque command out of the supply's reach: the arm is not held where the
plan says, so the force departs from the band's whatever the valves do); each with the
``rate_limited`` plans whose plan before the valves' cap had that status. How near a singularity the
run went: the largest joint motion per metre of hand motion along the band, |J^+ c| [rad/m] at
the frames (:func:`exoserve.simulation.scenario.joint_motion_per_metre`); past
:data:`NEAR_SINGULAR` the joints' own damping and inertia, which a quasi-static plan does not
hold, dominate the force the user feels (docs/simulation.md, "Point 1").
The energy the device puts into the user [J]:
:math:`\int (-F_u)\cdot\dot X\,dt + U(X_{end}) - U(X_0)`, the work at the hand in excess of the
ideal band's (U its potential): positive where the rendering injects energy (not passive).
The lag [ms]: the shift of the ideal force that best matches the rendered one (least RMS); the
rendering is not a pure delay (stiffer out than back), so judge by RMS, worst and energy too.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from exoserve.simulation.run import Trace

# The largest lag [s] searched, each way.
MAX_LAG = 0.3
# ASSUMED [rad/m]: a run whose joints move more than this per metre of the hand along the band is
# near a singularity (the default scene reaches 4.3 at its far end; there the joint damping,
# 0.3 N m s/rad, reflects to D |J^+ c|^2 = 5.6 N s/m along the band; at 8 rad/m, 19 N s/m).
NEAR_SINGULAR = 8.0
# A run with more than this share [0, 1] of its plans saturated says so.
SATURATED_FLAG = 0.1
# A run with more than this share [0, 1] of its plans infeasible (a joint's torque command out of
# the supply's reach: the device does not hold the arm where the plan says) says so: any.
INFEASIBLE_FLAG = 0.0
# ASSUMED [J]: a run that puts more than this into the user beyond the ideal band's injects energy
# (the RK4 step's own drift is 8e-6 J over a 1 s undamped swing, tests/test_feedforward.py).
INJECTING = 1e-4


@dataclass(frozen=True)
class Summary:
    """A run's figures (see the module doc). Units in the names: %, N, N/m, J, ms, m, m/s, s, kPa/s,
    ``joint_motion_per_m`` rad/m; ``saturated_share`` and ``infeasible_share`` are fractions
    [0, 1]."""

    controller: str
    speed_m_s: float
    stretch_m: float
    stretch_capped: bool
    valve_time_constant_s: float
    valve_max_rate_kpa_s: float
    frame_rate_hz: float
    peak_ideal_force_n: float
    swing_n: float
    rms_error_n: float
    rms_error_swing_percent: float
    worst_error_swing_percent: float
    rms_error_percent: float
    worst_error_percent: float
    band_stiffness_n_per_m: float
    slope_out_n_per_m: float
    slope_back_n_per_m: float
    saturated_share: float
    infeasible_share: float
    joint_motion_per_m: float
    injected_energy_j: float
    lag_ms: float
    plan_statuses: dict[str, int]

    def as_dict(self) -> dict:
        """The fields, NaN (a slope with no cruise) as None (JSON has no NaN)."""
        return {k: (None if isinstance(v, float) and v != v else v) for k, v in asdict(self).items()}


def along_band(trace: Trace) -> tuple[np.ndarray, np.ndarray]:
    """(rendered, ideal) force along the band [N] at each sample."""
    band = trace.scenario.band
    c = band.directions(trace.x)
    return np.einsum("ij,ij->i", trace.force, c), band.tension(trace.x)


def stretch(trace: Trace) -> np.ndarray:
    """The band's length beyond its length at the start [m], at each sample."""
    lengths = trace.scenario.band.lengths(trace.x)
    return lengths - lengths[0]


def lag(t: np.ndarray, rendered: np.ndarray, ideal: np.ndarray, dt: float) -> float:
    """The shift [s] of ``ideal`` (later: positive) that best matches ``rendered`` (least RMS)."""
    steps = int(round(MAX_LAG / dt))
    n = t.size
    best, best_err = 0, np.inf
    for s in range(-steps, steps + 1):
        if s >= 0:
            err = np.mean((rendered[s:] - ideal[: n - s]) ** 2)
        else:
            err = np.mean((rendered[: n + s] - ideal[-s:]) ** 2)
        if err < best_err:
            best, best_err = s, err
    return best * dt


def cruise_slopes(trace: Trace, rendered: np.ndarray) -> tuple[float, float]:
    """(out, back) [N/m]: the least-squares slope of ``rendered`` [N] against the band's length
    [m] while the user's hand is at its constant speed, going out and coming back (the middle
    half of each leg where the leg never reaches its speed; NaN for a run with no path)."""
    path = trace.scenario.path
    leg = path.leg
    ramp, dur = leg.ramp, leg.duration
    if dur - 2.0 * ramp < 0.25 * dur:  # a triangle or a short cruise: the middle half
        a, b = 0.25 * dur, 0.75 * dur
    else:
        a, b = ramp, dur - ramp
    length = trace.scenario.band.lengths(trace.x)
    out = []
    for start in (path.pause, path.pause + dur):
        sel = (trace.t >= start + a) & (trace.t <= start + b)
        if sel.sum() < 3 or np.ptp(length[sel]) <= 0.0:
            out.append(float("nan"))
            continue
        out.append(float(np.polyfit(length[sel], rendered[sel], 1)[0]))
    return out[0], out[1]


def saturated_share(statuses: dict[str, int], capped_saturated: int = 0) -> float:
    """The share [0, 1] of the plans whose status is ``saturated_low`` or ``saturated_high``,
    with ``capped_saturated`` more: ``rate_limited`` plans (capped at the valves' reach) whose
    target is out of the supply's reach as well."""
    total = sum(statuses.values())
    sat = capped_saturated + sum(n for s, n in statuses.items() if s.startswith("saturated"))
    return sat / total if total else 0.0


def infeasible_share(statuses: dict[str, int], capped_statuses: dict[str, int] | None = None) -> float:
    """The share [0, 1] of the plans whose status is ``infeasible`` (some joint cannot hold its
    torque command at any pressure), with the ``rate_limited`` plans among ``statuses`` whose
    plan before the cap was ``infeasible`` (``capped_statuses``: those plans by that status)."""
    total = sum(statuses.values())
    bad = statuses.get("infeasible", 0) + (capped_statuses or {}).get("infeasible", 0)
    return bad / total if total else 0.0


def summarize(trace: Trace) -> Summary:
    """The :class:`Summary` of a run."""
    rendered, ideal = along_band(trace)
    peak = float(ideal.max())
    error = (rendered - ideal) / peak * 100.0
    k = trace.scenario.band.stiffness
    swing = k * trace.scenario.path.stretch
    error_n = rendered - ideal
    slope_out, slope_back = cruise_slopes(trace, rendered)
    band = trace.scenario.band
    work = float(np.sum(trace.power[1:] + trace.power[:-1]) * 0.5 * trace.dt)  # trapezoids
    potential = band.potential(trace.x)
    injected = work + float(potential[-1] - potential[0])
    path = trace.scenario.path
    return Summary(
        controller=trace.controller,
        speed_m_s=path.speed,
        stretch_m=path.stretch,
        stretch_capped=trace.scenario.capped,
        valve_time_constant_s=trace.valve_time_constant,
        valve_max_rate_kpa_s=trace.valve_max_rate,
        frame_rate_hz=trace.frame_rate,
        peak_ideal_force_n=peak,
        swing_n=swing,
        rms_error_n=float(np.sqrt(np.mean(error_n**2))),
        rms_error_swing_percent=float(np.sqrt(np.mean(error_n**2)) / swing * 100.0),
        worst_error_swing_percent=float(np.abs(error_n).max() / swing * 100.0),
        band_stiffness_n_per_m=k,
        slope_out_n_per_m=slope_out,
        slope_back_n_per_m=slope_back,
        saturated_share=saturated_share(trace.statuses, trace.capped_saturated),
        infeasible_share=infeasible_share(trace.statuses, trace.capped_statuses),
        joint_motion_per_m=trace.joint_motion_per_m,
        rms_error_percent=float(np.sqrt(np.mean(error**2))),
        worst_error_percent=float(np.abs(error).max()),
        injected_energy_j=injected,
        lag_ms=lag(trace.t, rendered, ideal, trace.dt) * 1e3,
        plan_statuses=dict(trace.statuses),
    )


def _share_percent(share: float) -> str:
    """A share [0, 1] as a percentage, one under 0.5 % not shown as 0 (it is not none)."""
    return f"{100 * share:.0f}" if share >= 0.005 else f"{100 * share:.1f}"


def injects_energy(summary: Summary) -> bool:
    """Whether the run put more than :data:`INJECTING` [J] into the user beyond the ideal band's."""
    return summary.injected_energy_j > INJECTING


def flags(summary: Summary) -> list[str]:
    """What the table and the figure say about a run: ``injects energy +E J`` (not passive),
    ``saturated NN %`` (more than :data:`SATURATED_FLAG` of the plans), ``infeasible NN %`` (more
    than :data:`INFEASIBLE_FLAG`), ``near-singular NN rad/m`` (past :data:`NEAR_SINGULAR`)."""
    out = []
    if injects_energy(summary):
        out.append(f"injects energy {summary.injected_energy_j:+.3f} J")
    if summary.saturated_share > SATURATED_FLAG:
        out.append(f"saturated {100 * summary.saturated_share:.0f} %")
    if summary.infeasible_share > INFEASIBLE_FLAG:
        out.append(f"infeasible {_share_percent(summary.infeasible_share)} %")
    if summary.joint_motion_per_m > NEAR_SINGULAR:
        out.append(f"near-singular {summary.joint_motion_per_m:.0f} rad/m")
    return out
