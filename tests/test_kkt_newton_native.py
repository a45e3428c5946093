"""The compiled Newton loop of the barriers' KKT finish (exoserve/planning/_kkt_newton.c)
against its reference, the Python loop of :func:`exoserve.planning.kkt_polish._newton`: the same
answers, bit for bit (D, the multipliers, u, the steps, y), the same verdicts where it gives up
(and whether whole steps diverged), with whole and with damped steps; and the solves that use
the finish (the least-pressure barrier along one direction, the reaching barrier) end alike.

The calls are those the real solves make, recorded on random band plans where the stability
margin binds (tests/test_solver_starts.py's ``_margin_problems``), and min_stiffness's
least-pressure solves (2-6 bounds: tests/test_min_stiffness_bounds.py's ``_problems``).
"""

from __future__ import annotations

import numpy as np
import pytest

from exoserve.planning import barrier, kkt_polish
from exoserve.planning import stability_margin as sm
from exoserve.planning.planner import Planner
from exoserve.stiffness.exoskeleton import Exoskeleton
from tests.bits import bits
from tests.test_min_stiffness_bounds import _problems
from tests.test_solver_starts import _margin_problems


@pytest.fixture(scope="module")
def full():
    return Planner(Exoskeleton.default().arm("right"))


@pytest.fixture(scope="module")
def margin_problems(full):
    return _margin_problems(full, 14, 2970)


@pytest.fixture(scope="module")
def calls(full, margin_problems):
    """Every _newton call of the finishes of real solves: (args, kwargs)."""
    recorded = []
    newton = kkt_polish._newton

    def record(*args, **kw):
        recorded.append((args, dict(kw)))
        return newton(*args, **kw)

    with pytest.MonkeyPatch.context() as m:
        m.setattr(kkt_polish, "_newton", record)
        for beta, w, h, b, lo, hi, margin, soft, cheap in margin_problems:
            barrier.solve_along(beta, w, h, b=b, lo=lo, hi=hi, margin=margin, start=hi)
            sm.least_pressure_reaching(beta, w, h, b, lo=lo, hi=hi, margin=margin, soft=soft, cheap=cheap)
        for p, ws, bounds, margin in _problems(full, 2971, 24):
            scale = float(p.beta @ p.d_hi)
            kw = {"lo": p.d_lo, "hi": p.d_hi, "h": p.coupling, "margin": margin, "start": p.d_hi}
            barrier.solve_bounds([float(x) / scale for x in p.beta], None, ws, bounds, **kw)
    return recorded


def _outcome(args, kw) -> tuple:
    diverged = [False]
    out = kkt_polish._newton(*args, **{**kw, "diverged": diverged if "diverged" in kw else None})
    if out is None:
        return (None, diverged[0])
    x, mu, u, steps, ys = out
    return (bits(x.tolist()), bits(mu.tolist()), bits(u.tolist()), steps, bits(ys.tolist()), diverged[0])


def test_the_compiled_loop_is_built_and_used():
    from exoserve.planning import _kkt_newton

    assert kkt_polish._native is _kkt_newton and kkt_polish._NATIVE


def test_each_newton_run_answers_as_the_python_loop_does(calls, monkeypatch):
    """Every recorded run, from its own start and from one 2-30 % off, with its active set and
    with a wrong one, with whole steps and damped: the same answer or the same refusal (and the
    same 'diverged'), to the bit. Runs of every kind are among them (the test can tell)."""
    assert len(calls) >= 40, len(calls)
    kinds = {"converged": 0, "refused": 0, "diverged": 0, "several bounds": 0}
    rng = np.random.default_rng(2972)
    runs = []
    for args, kw in calls:
        runs.append((args, kw))
        # the same run from a start 2-30 % off (more refusals, divergent whole steps)
        p, x0, v = args
        off = x0 * (1.0 + rng.choice([0.02, 0.1, 0.3]) * rng.normal(size=x0.size))
        runs.append(((p, np.abs(off), v), kw))
        # ... and with the wrong active set: the margin said not to bind, or a bound dropped
        # (finish never asks with nothing binding)
        if len(kw["a_idx"]):
            runs.append((args, {**kw, "margin_binds": not kw["margin_binds"]}))
        if len(kw["a_idx"]) > 1 or (len(kw["a_idx"]) and kw["margin_binds"]):
            runs.append((args, {**kw, "a_idx": kw["a_idx"][1:]}))
    for args, kw in runs:
        for damped in (False, True):
            run = {**kw, "damped": damped}
            ends = []
            for native in (True, False):
                monkeypatch.setattr(kkt_polish, "_NATIVE", native)
                ends.append(_outcome(args, run))
            assert ends[0] == ends[1], (damped, ends)
            kinds["converged" if ends[0][0] is not None else "refused"] += 1
            kinds["diverged"] += bool(ends[0][-1])
            kinds["several bounds"] += len(kw["a_idx"]) >= 2
    floors = {"converged": 150, "refused": 40, "diverged": 20, "several bounds": 10}
    assert all(kinds[k] >= floors[k] for k in kinds), kinds


def test_the_solves_that_finish_end_alike(full, margin_problems, monkeypatch):
    """The least-pressure barrier along one direction and the reaching barrier: the same plans,
    steps and verdicts to the bit with the compiled loop as with the Python one."""
    for beta, w, h, b, lo, hi, margin, soft, cheap in margin_problems:
        ends = []
        for native in (True, False):
            monkeypatch.setattr(kkt_polish, "_NATIVE", native)
            along = barrier.solve_along(beta, w, h, b=b, lo=lo, hi=hi, margin=margin, start=hi)
            reach = sm.least_pressure_reaching(
                beta, w, h, b, lo=lo, hi=hi, margin=margin, soft=soft, cheap=cheap
            )
            ends.append(
                (
                    bits(along.d.tolist()),
                    along.iterations,
                    bits(reach.d.tolist()),
                    reach.iterations,
                    reach.cut,
                )
            )
        assert ends[0] == ends[1]


def test_the_compiled_loop_refuses_what_it_cannot_solve():
    """More than 4 joints, indices out of range, a u of the wrong length: a ValueError."""
    native = kkt_polish._native
    eye = np.eye(4).tolist()
    base = {
        "h": eye, "g": [1.0] * 4, "ws": [[1.0] * 4], "bs": [0.5], "senses": [1.0], "free_idx": [0, 1, 2, 3],
        "active_idx": [0], "margin": 0.0, "scale_d": 1.0, "g_scale": 1.0, "margin_binds": False,
        "x": [1.0] * 4, "mu": [1.0], "u": [], "damped": False, "max_steps": 8, "quadratic_by": 4,
        "quadratic_left": 1e-4, "tolerance": 1e-12, "least_damping": 1.0 / 128.0,
    }  # fmt: skip
    code, x, *_ = native.newton(**base)
    assert code in (0, 1) and len(x) == 4
    with pytest.raises(ValueError, match="1-4 joints"):
        native.newton(**{**base, "g": [1.0] * 5})
    with pytest.raises(ValueError, match="free_idx: indices"):
        native.newton(**{**base, "free_idx": [0, 4]})
    with pytest.raises(ValueError, match="active_idx: indices"):
        native.newton(**{**base, "active_idx": [1]})
    with pytest.raises(ValueError, match="u: expected 4"):
        native.newton(**{**base, "margin_binds": True})
