"""The compiled centring of the bounds barrier (exoserve/planning/_bounds_barrier.c) against its
reference, the Python centring of :func:`exoserve.planning.barrier.solve_bounds`: the same
answers, bit for bit (plan, verdict, Newton steps, gap), with either objective, joints held or
not, the margin binding or not; the same cuts under a work-budget deadline; errors as Python's.

The problems are min_stiffness's (tests/test_min_stiffness_bounds.py's ``_problems``: 2-6
bounds at random poses with hand loads) and the least-pressure solves along one direction of
random band plans where the margin binds (tests/test_solver_starts.py's ``_margin_problems``).
"""

from __future__ import annotations

import numpy as np
import pytest

from exoserve import deadline
from exoserve.deadline import Deadline, TimedOut, within
from exoserve.planning import barrier
from exoserve.planning.planner import Planner
from exoserve.planning.plans import Previous
from exoserve.stiffness.exoskeleton import Exoskeleton
from tests.bits import bits
from tests.test_min_stiffness_bounds import _problems
from tests.test_min_stiffness_kernels import solve_bounds_cases
from tests.test_solver_starts import _margin_problems


@pytest.fixture(scope="module")
def full():
    return Planner(Exoskeleton.default().arm("right"))


@pytest.fixture(scope="module")
def solves(full):
    """(args, kwargs) of solve_bounds: min_stiffness's problems with each objective (smooth's
    from a random previous plan and from every bundle at 0 kPa), all joints free and one held;
    and solve_along's problems where the margin binds."""
    rng = np.random.default_rng(2950)
    out = []
    for k, (p, ws, bounds, margin) in enumerate(_problems(full, 2951, 10)):
        zero = np.zeros(4)
        prev = Previous(zero, zero) if k % 2 else Previous(rng.uniform(0, 600, 4), rng.uniform(0, 600, 4))
        out += solve_bounds_cases(p, ws, bounds, margin, prev)
    for beta, w, h, b, lo, hi, margin, _, _ in _margin_problems(full, 8, 2952):
        scale = float(beta @ hi)
        start = barrier._inner_start(hi, w, h, b=b, lo=lo, margin=margin)
        kw = {"lo": lo, "hi": hi, "h": h, "margin": margin, "start": start}
        out.append((([float(x) / scale for x in beta], None, [w], [b]), kw))
    return out


def _end(sol) -> tuple:
    return (bits(sol.d.tolist()), sol.converged, sol.iterations, bits(sol.gap))


def test_the_compiled_centring_is_built_and_used():
    from exoserve.planning import _bounds_barrier

    assert barrier._native is _bounds_barrier and barrier._NATIVE


def test_the_solves_answer_as_the_python_centring_does(solves, monkeypatch):
    """Every solve's answer (D, converged, Newton steps, gap) is the same to the bit with the
    compiled centring as with the Python one; most solves take many steps (the test can tell)."""
    assert len(solves) >= 40, len(solves)
    long = quadratic = 0
    for args, kw in solves:
        ends = []
        for native in (True, False):
            monkeypatch.setattr(barrier, "_NATIVE", native)
            ends.append(_end(barrier.solve_bounds(*args, **kw)))
        assert ends[0] == ends[1]
        long += ends[0][2] > 20
        quadratic += args[1] is not None and ends[0][1]
    assert long >= 30 and quadratic >= 15, (long, quadratic)


def test_a_work_budget_cuts_both_centrings_at_the_same_iterate(solves, monkeypatch):
    """A deadline of k checks stops the compiled and the Python centring at the same check (at a
    Newton step's start or in its line search): TimedOut carries the same strictly feasible
    iterate, or both answer alike."""
    cuts = 0
    for args, kw in solves[:: max(len(solves) // 6, 1)]:
        for k in (0, 1, 2, 3, 5, 9, 17, 30, 61):
            outcomes = []
            for native in (True, False):
                monkeypatch.setattr(barrier, "_NATIVE", native)
                try:
                    with within(Deadline.after_checks(k)):
                        outcomes.append(("ended", _end(barrier.solve_bounds(*args, **kw))))
                except TimedOut as stop:
                    outcomes.append(("cut", bits(stop.best.tolist())))
            assert outcomes[0] == outcomes[1], (k, outcomes)
            cuts += outcomes[0][0] == "cut"
    assert cuts >= 20, cuts


def test_an_error_in_the_deadline_check_propagates(solves, monkeypatch):
    """A check that raises something other than TimedOut: that error, from the compiled centring
    as from Python."""
    args, kw = solves[0]
    calls = [0]
    check = deadline.check

    def broken(best=None):
        calls[0] += 1
        if calls[0] > 3:
            raise RuntimeError("the check itself failed")
        return check(best)

    monkeypatch.setattr(deadline, "check", broken)
    with pytest.raises(RuntimeError, match="the check itself failed"):
        barrier.solve_bounds(*args, **kw)
    assert calls[0] == 4


def test_the_compiled_centring_refuses_what_it_cannot_centre():
    """More than 4 joints, more than 8 bounds, or a point outside the barrier's domain: a
    ValueError, never a wrong answer."""
    native = barrier._native

    def problem(n: int, m: int = 1) -> dict:
        eye = [[float(i == j) for j in range(n)] for i in range(n)]
        one = [1.0] * n
        return {
            "linear": one, "quadratic": None, "ws": [one] * m, "bs": [10.0] * m, "lo": [0.0] * n,
            "hi": [10.0] * n, "h": eye, "margin": 0.0, "free": one,
        }  # fmt: skip

    centring = {"t": 1.0, "steps": 0, "max_newton": 60, "check": deadline.check, "timed_out": TimedOut}
    with pytest.raises(ValueError, match="1-4 joints"):
        native.centre(**problem(5), d=[1.0] * 5, **centring)
    with pytest.raises(ValueError, match="0-8 bounds"):
        native.centre(**problem(4, 9), d=[1.0] * 4, **centring)
    with pytest.raises(ValueError, match="outside the barrier's domain"):
        native.centre(**problem(4), d=[20.0] * 4, **centring)  # past hi
    with pytest.raises(ValueError, match="outside the barrier's domain"):
        native.centre(**{**problem(4), "bs": [0.1]}, d=[5.0] * 4, **centring)  # phi = 4/6 > b


def test_a_square_that_overflows_raises_as_python_s_does():
    """Where (D + H - m I)^-1 has an entry above 1e154, Python's x ** 2 raises OverflowError in
    the barrier's Hessian (barrier._derivs4, _derivs): so does the compiled centring, not an
    infinite Hessian; and so does the reaching barrier's."""
    x = [1e-160, 1.0, 1.0, 1.0]
    eye0 = [[0.0] * 4 for _ in range(4)]
    pb = barrier._Bounds(
        free_j=[0, 1, 2, 3],
        lo=[0.0] * 4,
        hi=[10.0] * 4,
        h_margin=eye0,
        h=eye0,
        ws=[[0.0, 1.0, 0.0, 0.0]],
        bs=[1e10],
    )
    found = barrier._terms4(x, pb)
    assert found is not None  # (inside the domain)
    with pytest.raises(OverflowError):
        barrier._derivs4(x, pb, found[1])
    with pytest.raises(OverflowError):
        barrier._derivs(x, pb, found[1])
    centring = {"t": 1.0, "steps": 0, "max_newton": 60, "check": deadline.check, "timed_out": TimedOut}
    problem = {
        "linear": [1.0] * 4, "quadratic": None, "ws": pb.ws, "bs": pb.bs, "lo": pb.lo, "hi": pb.hi,
        "h": eye0, "margin": 0.0, "free": [1.0] * 4,
    }  # fmt: skip
    with pytest.raises(OverflowError):
        barrier._native.centre(**problem, d=x, **centring)
    from exoserve.planning import stability_margin as sm

    reaching = {"g": [1.0] * 4, "w": [1.0] * 4, "h": eye0, "lo": pb.lo, "hi": pb.hi, "free": [1.0] * 4}
    with pytest.raises(OverflowError):
        sm._native.predict(**reaching, margin=0.0, b=0.1, d=x, value0=0.0, t=1.0, t_next=10.0)
