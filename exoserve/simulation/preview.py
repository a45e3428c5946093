"""What valves could do with the whole run known ahead: an estimate of the valves' physics, not a controller.

The question it answers (docs/simulation.md, "Random scenes"): is a run's error the valves' (a
bundle near 0 kPa vents only through its lag; the rate caps every change), or the controller's?
:func:`following_commands` takes the pressures [kPa] another run had at every step (e.g. the same
scene with near-ideal valves) and finds, per bundle, the commands held over each frame, within the
supply range [p_min, p_max] [kPa], whose first-order lag (time constant tau [s], the valves' own
law at the loop's step dt [s]) follows those pressures best in least squares over the whole run:
the best any controller with a perfect preview of those pressures could command. The valves' rate
is left to the valves (the replay applies it). :class:`Replayed` plays such commands into a
:class:`~exoserve.simulation.run.Simulator` run open loop (no feedback), so the run's error is
what those pressures give through the real valves.

Plain NumPy and the planner's proxsuite QP (a bounded least squares per bundle); no web imports.
"""

from __future__ import annotations

import numpy as np

from exoserve.planning.planner import Planner
from exoserve.planning.qp import QPSolvers
from exoserve.planning.targets import BandTarget
from exoserve.simulation.controllers import Controller


def lag_matrix(frames: np.ndarray, dt: float, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, w) with the pressures at the n steps A @ c + w * p0 [kPa] for commands c (K,) [kPa]
    held from each of the K frames (``frames`` (n,) bool, the first step a frame) through a
    first-order lag of ``tau`` [s] stepped exactly every ``dt`` [s] from p0 [kPa] (no rate, no
    supply range): p[j + 1] = a p[j] + (1 - a) c[frame of j], a = exp(-dt / tau)."""
    frames = np.asarray(frames, bool)
    if frames.ndim != 1 or not frames.size or not frames[0]:
        raise ValueError("frames must be a 1-D bool array whose first step is a frame")
    if not (np.isfinite(dt) and dt > 0.0 and np.isfinite(tau) and tau > 0.0):
        raise ValueError(f"dt [s] and tau [s] must be positive numbers, got {dt!r}, {tau!r}")
    n, held = frames.size, np.cumsum(frames) - 1
    a = float(np.exp(-dt / tau))
    lag = np.zeros((n, int(frames.sum())))
    w = a ** np.arange(n, dtype=float)
    for j in range(n - 1):
        lag[j + 1] = a * lag[j]
        lag[j + 1, held[j]] += 1.0 - a
    return lag, w


def following_commands(
    pressures: np.ndarray,
    frames: np.ndarray,
    dt: float,
    tau: float,
    p_min: float,
    p_max: float,
    rate: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(commands (K, m) [kPa], miss (m,) [kPa]): per bundle, the commands held from each frame,
    within [p_min, p_max] [kPa], whose lag (:func:`lag_matrix`, from the first row) follows
    ``pressures`` (n, m) [kPa] best in least squares at every step, and the RMS of what they
    still miss [kPa]. Where a bundle must fall faster than its lag vents toward p_min (or rise
    faster than it fills toward p_max), the commands sit at the supply's end, starting as early
    as the least squares finds best, and the miss says how far the lag leaves it."""
    pressures = np.asarray(pressures, float)
    if pressures.ndim != 2 or pressures.shape[0] != np.asarray(frames).size:
        raise ValueError("pressures must be (n steps, m bundles), one row per step of frames")
    if not np.all(np.isfinite(pressures)):
        raise ValueError("pressures [kPa] must be finite")
    if rate is not None and not (np.isfinite(rate) and rate > 0.0):
        raise ValueError(f"rate [kPa/s] must be a positive number, got {rate!r}")
    lag, w = lag_matrix(frames, dt, tau)
    k = lag.shape[1]
    hessian, lo, hi = lag.T @ lag, np.full(k, float(p_min)), np.full(k, float(p_max))
    solver = QPSolvers(k, eps=1e-9, max_iter=100_000)
    starts = np.flatnonzero(frames)
    gap = np.eye(k) - lag[starts]  # c_k - p(frame k's start), less the start's own share
    commands = np.empty((k, pressures.shape[1]))
    miss = np.empty(pressures.shape[1])
    for b in range(pressures.shape[1]):
        rest = w * pressures[0, b]
        c_in = u_in = None
        if rate is not None:  # |c_k - p_k| <= rate * tau
            knee, p0 = rate * tau, w[starts] * pressures[0, b]
            c_in, u_in = np.vstack([gap, -gap]), np.concatenate([knee + p0, knee - p0])
        g = -lag.T @ (pressures[:, b] - rest)
        x = solver.solve(hessian, g, A=None, b=None, C=c_in, u=u_in, lo=lo, hi=hi)
        commands[:, b] = x
        miss[b] = float(np.sqrt(np.mean((lag @ x + rest - pressures[:, b]) ** 2)))
    return commands, miss


class Replayed(Controller):
    """Commands (K, 2h) [kPa] (pa1..pa4 then pb1..pb4), one per frame in order, played open loop
    from the start posture's plan (its first row is the valves' state at the start)."""

    name = "replayed"

    def __init__(
        self,
        planner: Planner,
        target: BandTarget,
        start: np.ndarray,
        commands: np.ndarray,
        objective: str = "min_pressure",
    ) -> None:
        self.commands = np.asarray(commands, float)
        super().__init__(planner, target, start, objective)

    def reset(self) -> None:
        super().reset()
        self.k = 0

    def command(
        self, q: np.ndarray, v: np.ndarray, t: float = 0.0, injected: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        if self.k >= len(self.commands):
            raise IndexError(f"replayed: {len(self.commands)} commands, asked for frame {self.k + 1}")
        c = self.commands[self.k]
        self.k += 1
        h = self.planner.h
        return c[:h].copy(), c[h:].copy()
