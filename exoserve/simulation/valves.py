r"""Valves: each bundle's pressure follows its command with a first-order lag and a rate limit.

.. math::

    \dot p = \mathrm{clip}\big((p_{cmd} - p)/\tau_v,\ -\dot p_{max},\ \dot p_{max}\big),
    \qquad p \in [p_{min}, p_{max}]

:meth:`Valves.step` advances it by one step dt: the lag exactly (the exponential of a
first-order system) and its change capped at :math:`\dot p_{max}\,dt` (exact while the rate
binds over the whole step), then clipped to the supply range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from exoserve.model.config import ExoConfig


@dataclass(frozen=True)
class Valves:
    """Time constant tau_v [s], rate limit [kPa/s] and supply range [kPa] of every bundle."""

    time_constant: float
    max_rate: float
    p_min: float = 0.0
    p_max: float = 600.0

    @classmethod
    def from_config(cls, cfg: ExoConfig, time_constant: float | None = None) -> Valves:
        """The parameter file's ``[valves]`` (``time_constant`` [s] overrides its own)."""
        tau = cfg.valves.time_constant if time_constant is None else float(time_constant)
        return cls(tau, cfg.valves.max_rate, cfg.pressure.min_kpa, cfg.pressure.max_kpa)

    def step(self, p: np.ndarray, command: np.ndarray, dt: float) -> np.ndarray:
        """Pressures [kPa] after dt [s] from ``p`` [kPa] toward ``command`` [kPa]."""
        lag = -math.expm1(-dt / self.time_constant)
        cap = self.max_rate * dt
        change = np.minimum(np.maximum((command - p) * lag, -cap), cap)
        return np.minimum(np.maximum(p + change, self.p_min), self.p_max)

    def reachable(self, p: np.ndarray, horizon: float) -> tuple[np.ndarray, np.ndarray]:
        """(lowest, highest) pressures [kPa] the valves can reach from ``p`` within ``horizon``
        [s] at their rate limit, within the supply range."""
        cap = self.max_rate * horizon
        return np.maximum(p - cap, self.p_min), np.minimum(p + cap, self.p_max)
