"""min_stiffness leaves out of its barrier the bounds that no plan can break (issue 28, item 5).

A bound phi_j(D) = w_j^T (D + H)^-1 w_j <= b_j that holds at the softest joints (D = lo, where
lo + H is positive definite) or at the margin (|w_j|^2 / m) holds at every plan: checked here at
random plans in the box with the margin, and the barrier without those bounds against the
barrier with all of them (the same optimum).
"""

from __future__ import annotations

import numpy as np
import pytest

from exoserve.planning import barrier
from exoserve.planning.min_stiffness import _binding_somewhere
from exoserve.planning.objectives import LeastChange, smooth_terms
from exoserve.planning.planner import Planner
from exoserve.planning.plans import Previous
from exoserve.planning.problem import acting
from exoserve.planning.targets import MinStiffnessTarget
from exoserve.stiffness.exoskeleton import Exoskeleton
from exoserve.stiffness.joint_space import compliance_only, is_stable
from tests.conftest import random_q
from tests.oracles import unit


@pytest.fixture(scope="module")
def full():
    return Planner(Exoskeleton.default().arm("right"))


def _problems(full, seed, count):
    """(point, ws, bounds [m/N], margin) at random poses with hand loads: 2-6 directions, their
    stiffness bounds spread from far below what the softest joints give to near the stiffest."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        q = random_q(full.arm, rng)
        dirs = np.array([unit(rng.normal(size=3)) for _ in range(int(rng.integers(2, 7)))])
        force = rng.normal(scale=10.0, size=3) if rng.random() < 0.6 else None
        target = MinStiffnessTarget(dirs, np.ones(len(dirs)))
        try:
            p = full.prepare(q, force, target, "full")
        except Exception:  # noqa: BLE001 - a pose the planner refuses: draw another
            continue
        margin = full.margin("full")
        if p.clamp or not is_stable(p.d_hi, p.coupling, margin):
            continue
        ws = np.array([acting(w, p.jacobian) for w in dirs @ p.jacobian])
        phi_hi = np.array([compliance_only(p.d_hi, p.coupling, w) for w in ws])
        bounds = phi_hi * 10.0 ** rng.uniform(0.05, 4.0, size=len(ws))  # each met by the stiffest
        out.append((p, ws, bounds, margin))
    return out


def test_a_bound_left_out_holds_at_every_plan(full):
    """At 400 random points of each box that keep the margin, every left-out bound holds;
    and some problems do leave bounds out (the test can fail)."""
    rng = np.random.default_rng(2810)
    left_out = 0
    for p, ws, bounds, margin in _problems(full, 2811, 40):
        kept_w, _ = _binding_somewhere(ws, bounds, p.d_lo, p.coupling, margin)
        dropped = [j for j, w in enumerate(ws) if not any(np.array_equal(w, k) for k in kept_w)]
        left_out += len(dropped)
        for _ in range(400):
            d = p.d_lo + (p.d_hi - p.d_lo) * rng.random(4) ** 3  # (weighted toward the soft end)
            if not is_stable(d, p.coupling, margin):
                continue
            for j in dropped:
                assert compliance_only(d, p.coupling, ws[j]) <= bounds[j]
    assert left_out >= 10


def test_the_barrier_without_the_left_out_bounds_has_the_same_optimum(full):
    """Both objectives: the barrier on the bounds kept against the barrier on all of them: the
    same objective, every bound met."""

    def value(lin, q, d):  # the barrier's objective (with ``quadratic``, over its scale)
        if q is None:
            return float(np.dot(lin, d))
        quad = sum(c * (x - t) ** 2 for c, x, t in zip(q[0], d, q[1], strict=True))
        return (quad + float(np.dot(lin, d))) / q[2]

    rng = np.random.default_rng(2813)

    compared = 0
    for p, ws, bounds, margin in _problems(full, 2812, 30):
        kept_w, kept_b = _binding_somewhere(ws, bounds, p.d_lo, p.coupling, margin)
        if len(kept_b) == len(bounds):
            continue
        kw = {"lo": p.d_lo, "hi": p.d_hi, "h": p.coupling, "margin": margin, "start": p.d_hi}
        scale = float(p.beta @ p.d_hi)
        linear = [float(x) / scale for x in p.beta]
        previous = Previous(rng.uniform(0.0, 600.0, 4), rng.uniform(0.0, 600.0, 4))
        terms = smooth_terms(p, LeastChange(previous, rho=0.0))
        q_scale = max(float(terms.cc @ (p.d_hi - p.d_lo) ** 2), 1e-12)  # as min_stiffness scales it
        quad = ([float(x) for x in terms.cc], [float(x) for x in terms.t], q_scale)
        for lin, q in ((linear, None), ([0.0] * 4, quad)):
            every = barrier.solve_bounds(lin, q, ws, bounds, **kw)
            fewer = barrier.solve_bounds(lin, q, kept_w, kept_b, **kw)
            if every.converged and fewer.converged:  # (a flat optimum's D may differ)
                assert value(lin, q, fewer.d) == pytest.approx(value(lin, q, every.d), rel=1e-9, abs=1e-12)
                for w, b in zip(ws, bounds, strict=True):  # every bound, those left out too
                    assert compliance_only(fewer.d, p.coupling, w) <= b * (1.0 + 1e-9)
                compared += 1
    assert compared >= 10
