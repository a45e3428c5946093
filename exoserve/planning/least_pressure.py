r"""Least total pressure for one stiffness along a direction, in closed form (KKT conditions).

Solves

.. math::

    \min_s \sum_i \frac{\beta_i}{s_i} \quad \text{s.t.} \quad \sum_i w_i s_i = b,\;
    \ell_i \le s_i \le u_i, \qquad \beta_i > 0,\ w_i \ge 0,

the planner's ``min_pressure`` problem for a ``direction`` or ``band`` target: s are the joint
compliances [rad/(N m)], :math:`\beta_i/s_i` joint i's total pressure up to a constant [kPa],
:math:`w_i = (j_i^T c)^2` [m^2/rad^2] and b the target compliance along c [m/N].

The KKT conditions give :math:`s_i(\lambda) = \mathrm{clip}(\sqrt{\beta_i / (\lambda w_i)},
\ell_i, u_i)` for :math:`w_i > 0` (and :math:`s_i = u_i` for :math:`w_i = 0`). The constraint
value :math:`\varphi(\lambda) = \sum_i w_i s_i(\lambda)` is non-increasing and of the form
:math:`F + T/\sqrt{\lambda}` between consecutive breakpoints :math:`\beta_i/(w_i u_i^2)`,
:math:`\beta_i/(w_i \ell_i^2)`; a bisection over the sorted breakpoints finds the piece that
holds :math:`\varphi = b`, on which :math:`\lambda` is explicit. Exact, O(h log h).
"""

from __future__ import annotations

import math
from collections.abc import Sequence


def least_inverse_sum(
    beta: Sequence[float], w: Sequence[float], b: float, lo: Sequence[float], hi: Sequence[float]
) -> list[float]:
    """Minimiser s of sum(beta / s) on {w.s = b, lo <= s <= hi}.

    Requires beta > 0, w >= 0, 0 < lo <= hi and w.lo <= b <= w.hi (the caller clips b).
    """
    h = len(beta)
    idx = [i for i in range(h) if w[i] > 0.0]
    ratio = {i: beta[i] / w[i] for i in idx}
    lam_hi = {i: ratio[i] / (hi[i] * hi[i]) for i in idx}  # s_i leaves hi above this
    lam_lo = {i: ratio[i] / (lo[i] * lo[i]) for i in idx}  # s_i reaches lo above this
    base = sum(w[i] * hi[i] for i in range(h) if w[i] <= 0.0)  # 0: these terms weigh nothing

    def phi(lam: float) -> float:
        total = base
        for i in idx:
            s = math.sqrt(ratio[i] / lam)
            total += w[i] * (lo[i] if s < lo[i] else hi[i] if s > hi[i] else s)
        return total

    bps = sorted(set(lam_hi.values()) | set(lam_lo.values()))
    # phi(bps[0]) = w.hi >= b >= w.lo = phi(bps[-1]); find k with phi(bps[k]) >= b >= phi(bps[k+1]).
    left, right = 0, len(bps) - 1
    while right - left > 1:
        mid = (left + right) // 2
        if phi(bps[mid]) >= b:
            left = mid
        else:
            right = mid
    lam_a, lam_b = bps[left], bps[right] if right > left else bps[left] * 4.0
    probe = math.sqrt(lam_a * lam_b)
    fixed_sum, t = 0.0, 0.0
    free = []
    for i in idx:
        if probe >= lam_lo[i]:
            fixed_sum += w[i] * lo[i]
        elif probe <= lam_hi[i]:
            fixed_sum += w[i] * hi[i]
        else:
            free.append(i)
            t += math.sqrt(beta[i] * w[i])
    s = [hi[i] for i in range(h)]
    if t > 0.0 and b > fixed_sum:
        sqrt_lam = t / (b - fixed_sum)
        lam = sqrt_lam * sqrt_lam
    else:  # no joint free on this piece: phi is flat and equal to b here
        lam = probe
    for i in idx:
        v = math.sqrt(ratio[i] / lam)
        s[i] = lo[i] if v < lo[i] else hi[i] if v > hi[i] else v
    return s
