r"""A run's figures: the force along the band against the ideal, the energy, the lag.

Along the band (c = (N - X)/l at the device's hand X): the rendered force :math:`(-F_u)\cdot c`
and the ideal :math:`k \max(0, l - l_0)` [N]; their difference as % of the run's largest ideal
force (RMS and worst). The energy the device puts into the user [J]:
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


@dataclass(frozen=True)
class Summary:
    """A run's figures (see the module doc). Units in the names: %, J, ms, m, m/s, s, kPa/s."""

    controller: str
    speed_m_s: float
    stretch_m: float
    stretch_capped: bool
    valve_time_constant_s: float
    valve_max_rate_kpa_s: float
    frame_rate_hz: float
    peak_ideal_force_n: float
    rms_error_percent: float
    max_error_percent: float
    injected_energy_j: float
    lag_ms: float
    plan_statuses: dict[str, int]

    def as_dict(self) -> dict:
        return asdict(self)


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


def summarize(trace: Trace) -> Summary:
    """The :class:`Summary` of a run."""
    rendered, ideal = along_band(trace)
    peak = float(ideal.max())
    error = (rendered - ideal) / peak * 100.0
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
        rms_error_percent=float(np.sqrt(np.mean(error**2))),
        max_error_percent=float(np.abs(error).max()),
        injected_energy_j=injected,
        lag_ms=lag(trace.t, rendered, ideal, trace.dt) * 1e3,
        plan_statuses=dict(trace.statuses),
    )
