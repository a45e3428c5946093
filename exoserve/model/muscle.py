r"""One bundle of pneumatic artificial muscles fed in parallel (model.md §2, eqs. 17-22).

A bundle of m muscles at pressure p [kPa] and contraction C [m] (0 <= C <= Cmax) pulls with

.. math::

    F(p, C) = (k_0 + k_1 p)\,(C_{max} - C)^2 \quad [N], \qquad k_0 = m\kappa_0,\; k_1 = m\kappa_1

and has the stiffness :math:`k = -\partial F/\partial C = 2 (k_0 + k_1 p)(C_{max} - C)` [N/m].

The functions take floats or NumPy arrays (and then broadcast).
"""

from __future__ import annotations

import numpy as np

ArrayLike = np.ndarray | float


def bundle_force(p: ArrayLike, c: ArrayLike, k0: ArrayLike, k1: ArrayLike, cmax: float) -> ArrayLike:
    """Pulling force F(p, C) [N] of a bundle at pressure p [kPa] and contraction c [m] (eq. 20)."""
    d = cmax - c
    return (k0 + k1 * p) * d * d


def bundle_stiffness(p: ArrayLike, c: ArrayLike, k0: ArrayLike, k1: ArrayLike, cmax: float) -> ArrayLike:
    """Bundle stiffness k = -dF/dC = 2 (k0 + k1 p)(Cmax - C) [N/m] (eq. 22)."""
    return 2.0 * (k0 + k1 * p) * (cmax - c)


def bundle_pressure(force: ArrayLike, c: ArrayLike, k0: ArrayLike, k1: ArrayLike, cmax: float) -> ArrayLike:
    """Pressure p(F, C) = (F / (Cmax - C)^2 - k0) / k1 [kPa] giving ``force`` [N] at ``c`` [m].

    Requires c < Cmax (a fully contracted bundle pulls with no force at any pressure).
    """
    d = cmax - c
    return (force / (d * d) - k0) / k1
