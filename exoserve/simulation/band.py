r"""The ideal gymnastics band the device renders: its pull, potential and direction.

With the hand at X and the anchor N: length :math:`l = |N - X|` [m], unit direction
:math:`c = (N - X)/l`, pull :math:`F = k \max(0, l - l_0)\,c` [N] (k [N/m], rest length
:math:`l_0` [m]) and potential :math:`U = \tfrac12 k \max(0, l - l_0)^2` [J], so that
:math:`F = -\partial U/\partial X`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from exoserve.planning.targets import BandTarget


@dataclass(frozen=True)
class Band:
    """Anchor N [m] (base frame), stiffness k [N/m], rest length [m]."""

    anchor: np.ndarray
    stiffness: float
    rest_length: float

    def target(self) -> BandTarget:
        """The planner's band target (its pull in the torque command)."""
        return BandTarget(self.anchor, self.stiffness, self.rest_length)

    def lengths(self, x: np.ndarray) -> np.ndarray:
        """Band lengths l [m] for hand positions x (..., 3) [m]."""
        return np.linalg.norm(self.anchor - x, axis=-1)

    def directions(self, x: np.ndarray) -> np.ndarray:
        """Unit directions c (..., 3) from the hand positions x [m] to the anchor."""
        d = self.anchor - x
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def tension(self, x: np.ndarray) -> np.ndarray:
        """The ideal pull's magnitude k max(0, l - rest) [N] at hand positions x (..., 3) [m]."""
        return self.stiffness * np.maximum(self.lengths(x) - self.rest_length, 0.0)

    def force(self, x: np.ndarray) -> np.ndarray:
        """The ideal pull on the hand (..., 3) [N] at hand positions x [m]."""
        return self.tension(x)[..., None] * self.directions(x)

    def potential(self, x: np.ndarray) -> np.ndarray:
        """U = k max(0, l - rest)^2 / 2 [J] at hand positions x (..., 3) [m]."""
        stretch = np.maximum(self.lengths(x) - self.rest_length, 0.0)
        return 0.5 * self.stiffness * stretch * stretch

    def potential_at(self, x: Sequence[float] | np.ndarray) -> float:
        """:meth:`potential` [J] at one hand position x (3 floats) [m], on floats (the loop's
        per-frame energy balance: NumPy's per-call cost outweighs the arithmetic)."""
        n0, n1, n2 = self.anchor.tolist()
        x0, x1, x2 = x.tolist() if isinstance(x, np.ndarray) else x
        d0, d1, d2 = n0 - x0, n1 - x1, n2 - x2
        stretch = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2) - self.rest_length
        stretch = stretch if stretch > 0.0 else 0.0
        return 0.5 * self.stiffness * stretch * stretch

    def direction_at(self, x: Sequence[float] | np.ndarray) -> list[float]:
        """:meth:`directions` at one hand position x (3 floats) [m], on floats."""
        n0, n1, n2 = self.anchor.tolist()
        x0, x1, x2 = x.tolist() if isinstance(x, np.ndarray) else x
        d0, d1, d2 = n0 - x0, n1 - x1, n2 - x2
        length = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        return [d0 / length, d1 / length, d2 / length]
