"""min_stiffness's barrier (:func:`exoserve.planning.barrier.solve_bounds`) written out at 4 joints
(issue 28's CPU tail: the smooth objective's 60-100 Newton steps).

The barrier's terms (``_terms4``), its gradient and Hessian (``_derivs4``), the Newton system's
solve (``small_linalg.gauss_solve4``), the objective and the decrement are written out at 4
joints; they must give the loops' floats bit for bit (every give-up rule of the barrier
compares floats, so a last-bit change can change a plan). Held here: the kernels against the
loops at random points, inside the domain and out, and whole solves of random poses' problems
with the written-out kernels against the same solves through the loops."""

from __future__ import annotations

import numpy as np
import pytest

from exoserve.planning import barrier
from exoserve.planning import small_linalg as sl
from exoserve.planning.objectives import LeastChange, smooth_terms
from exoserve.planning.planner import Planner
from exoserve.planning.plans import Previous
from exoserve.stiffness.exoskeleton import Exoskeleton
from tests.bits import bits
from tests.test_min_stiffness_bounds import _problems


@pytest.fixture(scope="module")
def full():
    return Planner(Exoskeleton.default().arm("right"))


def solve_bounds_cases(p, ws, bounds, margin: float, prev: Previous) -> list[tuple[tuple, dict]]:
    """(args, kwargs) of barrier.solve_bounds for one of :func:`_problems`' problems: least
    pressure and smooth's objective from ``prev``, each with every joint free and with joint 1
    held at its stiffest."""
    scale = float(p.beta @ p.d_hi)
    linear = [float(x) / scale for x in p.beta]
    terms = smooth_terms(p, LeastChange(prev, rho=0.0))
    q_scale = max(float(terms.cc @ (p.d_hi - p.d_lo) ** 2), 1e-12)
    quad = ([float(x) for x in terms.cc], [float(x) for x in terms.t], q_scale)
    lo_held = p.d_lo.copy()
    lo_held[1] = p.d_hi[1]  # (joint 1 held at its stiffest)
    cases = []
    for lin, q in ((linear, None), ([float(x) for x in terms.beta_rho], quad)):
        for lo in (p.d_lo, lo_held):
            kw = {"lo": lo, "hi": p.d_hi, "h": p.coupling, "margin": margin, "start": p.d_hi}
            cases.append(((lin, q, ws, bounds), kw))
    return cases


def _bounds_at(rng: np.random.Generator, k: int) -> tuple[list[float], barrier._Bounds]:
    """A random point x [N m/rad] and barrier: couplings H zero, dense or indefinite, 1-6
    bounds (w with zero and -0.0 entries), margins from 0 to near lambda_min, some joints held,
    points outside the box, the margin or a bound."""
    a = rng.normal(size=(4, 4)) * 10.0 ** rng.uniform(-2.0, 0.5)
    h = np.zeros((4, 4)) if k % 4 == 0 else 0.5 * (a + a.T)
    lo = np.abs(rng.normal(size=4)) * 10.0 ** rng.uniform(-1.0, 1.0)
    hi = lo + np.abs(rng.normal(size=4)) * 10.0 ** rng.uniform(0.0, 2.0)
    x = lo + (hi - lo) * rng.uniform(-0.05, 1.05, 4) if k % 6 == 0 else lo + (hi - lo) * rng.random(4)
    free_j = [i for i in range(4) if k % 5 or i != k % 4]
    top = float(np.linalg.eigvalsh(h + np.diag(x))[0])
    margin = max(top, 0.0) * rng.choice([0.0, 0.3, 0.9, 1.02], p=[0.3, 0.3, 0.3, 0.1])
    ws = rng.normal(size=(int(rng.integers(1, 7)), 4))
    ws[rng.random(ws.shape) < 0.1] = 0.0
    ws[rng.random(ws.shape) < 0.05] = -0.0
    phis = [float(w @ np.linalg.solve(h + np.diag(x), w)) if top > 0.0 else 1.0 for w in ws]
    bs = [abs(p) * rng.choice([0.7, 1.01, 3.0, 30.0], p=[0.03, 0.07, 0.45, 0.45]) + 1e-12 for p in phis]
    hl = h.tolist()
    pb = barrier._Bounds(
        free_j=free_j,
        lo=lo.tolist(),
        hi=hi.tolist(),
        h_margin=sl.shifted(hl, margin),
        h=hl,
        ws=ws.tolist(),
        bs=bs,
    )
    return x.tolist(), pb


def test_the_written_out_barrier_terms_are_the_loops_to_the_bit():
    """_terms4 and _derivs4 against _terms and _derivs: the same value, gradient and Hessian,
    bit for bit, and None at the same points."""
    rng = np.random.default_rng(2901)
    inside = outside = 0
    for k in range(6000):
        x, pb = _bounds_at(rng, k)
        want = barrier._terms(x, pb)
        got = barrier._terms4(x, pb)
        assert bits(got) == bits(want)
        if want is None:
            outside += 1
            continue
        inside += 1
        assert bits(barrier._derivs4(x, pb, got[1])) == bits(barrier._derivs(x, pb, want[1]))
    assert inside > 1500 and outside > 1500, (inside, outside)


def test_the_written_out_solve_is_the_loops_solve_to_the_bit(full, monkeypatch):
    """solve_bounds at random poses (2-6 bounds, the margin binding or not), both objectives,
    all joints free and one held: the written-out kernels give the plan, the verdict, the
    Newton steps and the gap of the same solve through the loops, bit for bit (the Python
    centring: the compiled one is held to it in tests/test_bounds_native.py)."""
    monkeypatch.setattr(barrier, "_NATIVE", False)
    rng = np.random.default_rng(2902)
    compared = 0
    for p, ws, bounds, margin in _problems(full, 2903, 12):
        prev = Previous(rng.uniform(0, 600, 4), rng.uniform(0, 600, 4))
        for (lin, q, _, _), kw in solve_bounds_cases(p, ws, bounds, margin, prev):
            written = barrier.solve_bounds(lin, q, ws, bounds, **kw)
            with monkeypatch.context() as m:
                m.setattr(barrier, "_WRITTEN_OUT", 0)
                loops = barrier.solve_bounds(lin, q, ws, bounds, **kw)
            assert bits(written.d.tolist()) == bits(loops.d.tolist())
            assert (written.converged, written.iterations) == (loops.converged, loops.iterations)
            assert bits(written.gap) == bits(loops.gap)
            compared += written.iterations > 10
    assert compared >= 30


def test_the_mirrored_hessian_is_the_loops_where_2y_overflows_too():
    """_derivs4 mirrors its upper triangle (2 y_i is exact, so the loop's Hessian is symmetric to
    the bit); at |y_i| > 8e307, where 2 y_i could round to infinity, it is the loop itself: both
    against _derivs on factors made up around such y (and the largest y below the switch)."""
    rng = np.random.default_rng(2904)
    x, pb = _bounds_at(rng, 1)
    while barrier._terms(x, pb) is None:
        x, pb = _bounds_at(rng, 1)
    chol_m, chol_d, _ = barrier._terms(x, pb)[1]
    for big in (1.7e308, 9e307, 8e307, 1e300):
        y = [big, 1e-10, -3.0, -0.0]
        found = (chol_m, chol_d, [(-0.5, y, 2.0), (-1e-3, [1.0, -2.0, 3.0, 0.0], 0.5)])
        assert bits(barrier._derivs4(x, pb, found)) == bits(barrier._derivs(x, pb, found))


def test_the_central_path_predictor_changes_the_steps_not_the_plan(full, monkeypatch):
    """Smooth's quadratic objective (min_stiffness from a previous plan: every bundle at 0 kPa,
    the slow corner, or a random one) at random poses: solve_bounds with each centring started
    from the predictor along the central path reaches the same optimum as from the last centre
    (a convex problem: the same objective to 1e-9 of itself, the same plan to 1e-5 of its
    stiffnesses), strictly inside the margin, in fewer Newton steps over the set."""
    rng = np.random.default_rng(2904)
    steps = {True: 0, False: 0}
    for k, (p, ws, bounds, margin) in enumerate(_problems(full, 2905, 24)):
        zero = np.zeros(4)
        prev = Previous(zero, zero) if k % 2 else Previous(rng.uniform(0, 600, 4), rng.uniform(0, 600, 4))
        terms = smooth_terms(p, LeastChange(prev, rho=0.0))
        q_scale = max(float(terms.cc @ (p.d_hi - p.d_lo) ** 2), 1e-12)
        cc, t = [float(x) for x in terms.cc], [float(x) for x in terms.t]
        lin = [float(x) for x in terms.beta_rho]
        kw = {"lo": p.d_lo, "hi": p.d_hi, "h": p.coupling, "margin": margin, "start": p.d_hi}
        out = {}
        for predict in (True, False):
            with monkeypatch.context() as m:
                m.setattr(barrier, "_PREDICT", predict)
                out[predict] = barrier.solve_bounds(lin, (cc, t, q_scale), ws, bounds, **kw)
            steps[predict] += out[predict].iterations

        def objective(d: np.ndarray) -> float:
            return float(np.sum(terms.cc * (d - terms.t) ** 2) + terms.beta_rho @ d) / q_scale

        a, b = out[True], out[False]
        assert a.converged and b.converged
        assert objective(a.d) == pytest.approx(objective(b.d), rel=1e-9, abs=1e-12)
        np.testing.assert_allclose(a.d, b.d, rtol=1e-5, atol=1e-9)
        assert float(np.linalg.eigvalsh(np.diag(a.d) + p.coupling)[0]) > margin
        m_inv = np.linalg.inv(np.diag(a.d) + p.coupling)
        assert all(float(w @ m_inv @ w) <= bj for w, bj in zip(ws, bounds, strict=True))
    assert steps[True] < 0.9 * steps[False]
