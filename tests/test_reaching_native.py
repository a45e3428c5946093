"""The compiled centring and predictor of the reaching barrier (exoserve/planning/_reaching_barrier.c)
against their reference, the Python centring of
:func:`exoserve.planning.stability_margin.least_pressure_reaching`: the same answers, bit for
bit, with and without the budget; the same cuts under a work-budget deadline; errors as Python's.

The problems are random band plans where the stability margin binds (tests/test_solver_starts.py's
``_margin_problems``) and band_rest:80697 of bench/bench_plan_cpu.py (468 Newton steps, its last
centrings each running all 60: tests/test_kkt_finish.py).
"""

from __future__ import annotations

import numpy as np
import pytest

from exoserve import deadline
from exoserve.deadline import Deadline, TimedOut, within
from exoserve.planning import stability_margin as sm
from exoserve.planning.planner import Planner
from exoserve.stiffness.exoskeleton import Exoskeleton
from tests.bits import bits
from tests.test_kkt_finish import _CREEP, _CREEP_B, _CREEP_MARGIN
from tests.test_solver_starts import _margin_problems


@pytest.fixture(scope="module")
def problems():
    full = Planner(Exoskeleton.default().arm("right"))
    out = []
    for beta, w, h, b, lo, hi, margin, soft, cheap in _margin_problems(full, 16, 2820):
        out.append(((beta, w, h, b), {"lo": lo, "hi": hi, "margin": margin, "soft": soft, "cheap": cheap}))
    creep = {k: np.array(v) for k, v in _CREEP.items()}
    args = (creep.pop("beta"), creep.pop("w"), creep.pop("h"), _CREEP_B)
    out.append((args, {**creep, "margin": _CREEP_MARGIN}))
    return out


def _end(sol) -> tuple:
    return (bits(sol.d.tolist()), bits(sol.value), sol.converged, sol.iterations, sol.cut)


def test_the_compiled_centring_is_built_and_used():
    from exoserve.planning import _reaching_barrier

    assert sm._native is _reaching_barrier and sm._NATIVE


@pytest.mark.parametrize("budget", [sm._BUDGET, 10**9])
def test_the_reaching_solves_answer_as_the_python_centring_does(problems, monkeypatch, budget):
    """Every problem's answer (D, its pressure, converged, the Newton steps, cut) is the same
    to the bit with the compiled centring as with the Python one, at the budget (band_rest:80697
    is cut there) and with it lifted (80697 converges at its 468th step)."""
    monkeypatch.setattr(sm, "_BUDGET", budget)
    assert len(problems) >= 12, len(problems)
    converged = cut = 0
    for args, kw in problems:
        ends = []
        for native in (True, False):
            monkeypatch.setattr(sm, "_NATIVE", native)
            ends.append(_end(sm.least_pressure_reaching(*args, **kw)))
        assert ends[0] == ends[1]
        converged += ends[0][2]
        cut += ends[0][4]
    assert converged >= 10 and cut == (budget == sm._BUDGET == 200), (converged, cut)


def test_a_work_budget_cuts_both_centrings_at_the_same_iterate(problems, monkeypatch):
    """A deadline of k checks stops the compiled and the Python centring at the same check:
    TimedOut carries the same strictly feasible iterate (or both answer alike)."""
    args, kw = problems[0]
    cuts = 0
    for k in (0, 1, 2, 5, 9, 17, 30, 44):
        outcomes = []
        for native in (True, False):
            monkeypatch.setattr(sm, "_NATIVE", native)
            try:
                with within(Deadline.after_checks(k)):
                    outcomes.append(("ended", _end(sm.least_pressure_reaching(*args, **kw))))
            except TimedOut as stop:
                outcomes.append(("cut", bits(stop.best.tolist())))
        assert outcomes[0] == outcomes[1], (k, outcomes)
        cuts += outcomes[0][0] == "cut"
    assert cuts >= 5, cuts


def test_an_error_in_the_deadline_check_propagates(problems, monkeypatch):
    args, kw = problems[0]
    calls = [0]
    check = deadline.check

    def broken(best=None):
        calls[0] += 1
        if calls[0] > 3:  # (past the Python part's own checks before the first centring)
            raise RuntimeError("the check itself failed")
        return check(best)

    monkeypatch.setattr(deadline, "check", broken)
    with pytest.raises(RuntimeError, match="the check itself failed"):
        sm.least_pressure_reaching(*args, **kw)


def test_the_compiled_centring_refuses_what_it_cannot_centre():
    """More than 4 joints, or a point outside the barrier's domain: a ValueError, never a
    wrong answer."""
    native = sm._native

    def barrier(n: int) -> dict:
        eye = [[float(i == j) for j in range(n)] for i in range(n)]
        one = [1.0] * n
        return {"g": one, "w": one, "h": eye, "lo": [0.0] * n, "hi": [10.0] * n, "free": one, "margin": 0.0}

    centring = {"t": 1.0, "value0": 0.0, "steps": 0, "max_newton": 60, "budget": 200, "centred": 1e-10}
    centring |= {"check": deadline.check, "timed_out": TimedOut}
    with pytest.raises(ValueError, match="1-4 joints"):
        native.centre(**barrier(5), b=0.1, d=[1.0] * 5, **centring)
    outside = [20.0] * 4  # past hi
    with pytest.raises(ValueError, match="outside the barrier's domain"):
        native.centre(**barrier(4), b=0.1, d=outside, **centring)
    with pytest.raises(ValueError, match="outside the barrier's domain"):
        native.predict(**barrier(4), b=0.1, d=outside, value0=0.0, t=1.0, t_next=10.0)
