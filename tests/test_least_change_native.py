"""The compiled Newton method of least change (exoserve/planning/_least_change_newton.c) against
its reference, the Python method of :func:`exoserve.planning.least_change._kkt_newton`: the same
ends, bit for bit, the same side effects (the faces met, for the later starts), the same cuts
under a work-budget deadline, and errors as Python's.

The plans' own problems (band plans from far previous pressures, where least change is not
convex) come from tests/test_solver_starts.py; random problems of 1-4 joints with an indefinite
coupling H check what those plans do not reach.
"""

from __future__ import annotations

import copy
import itertools

import numpy as np
import pytest

from exoserve import deadline
from exoserve.deadline import Deadline, TimedOut, within
from exoserve.planning import least_change
from exoserve.planning.small_linalg import phi_floats
from tests.bits import bits
from tests.test_solver_starts import _non_convex_problems, full  # noqa: F401 (a fixture)


def test_the_compiled_method_is_built_and_used():
    """An install builds it (pyproject.toml's ext-modules): a checkout that lost it plans at
    Python speed, which only this test would notice."""
    from exoserve.planning import _least_change_newton

    assert least_change._native is _least_change_newton and least_change._NATIVE


def _end(sol) -> tuple:
    return (bits(sol.d.tolist()), sol.value, sol.converged, sol.iterations, sol.cut)


def _both(monkeypatch, *args, **kw) -> tuple[tuple, tuple]:
    """The compiled and the Python method's ends on one start: (end, faces list after, the
    solution) each, each run with its own copy of the faces list."""
    ends = []
    for native in (True, False):
        monkeypatch.setattr(least_change, "_NATIVE", native)
        kw_i = dict(kw, faces=copy.deepcopy(kw.get("faces")))
        sol = least_change._kkt_newton(*args, **kw_i)
        ends.append((_end(sol), kw_i["faces"], sol))
    monkeypatch.setattr(least_change, "_NATIVE", True)
    return ends[0], ends[1]


def test_every_start_of_the_plans_problems_ends_where_the_python_method_ends(full, monkeypatch):  # noqa: F811
    """Every start least change runs (with the optima and faces its earlier starts found, and
    with and without a stability margin) ends at the same bits, value, convergence and
    iteration count, and records the same faces."""
    newton = least_change._kkt_newton
    calls: list = []

    def recorded(*args, **kw):
        calls.append((args, dict(kw, faces=copy.deepcopy(kw.get("faces")), known=list(kw.get("known", ())))))
        return newton(*args, **kw)

    monkeypatch.setattr(least_change, "_kkt_newton", recorded)
    for margin in (0.0, 0.5):
        problems = _non_convex_problems(full, seed=2817, margin=margin, rhos=(0.0, 1e-3), draws=800)
        for args, kw, starts in itertools.islice(problems, 40):
            least_change.least_change(*args, **kw, starts=starts)
    monkeypatch.setattr(least_change, "_kkt_newton", newton)
    assert len(calls) >= 150, len(calls)
    converged = faces_met = 0
    for args, kw in calls:
        (ours, our_faces, _), (theirs, their_faces, _) = _both(monkeypatch, *args, **kw)
        assert ours == theirs
        assert our_faces == their_faces
        converged += ours[2]
        faces_met += len(our_faces or ()) > len(kw["faces"] or ())
    assert converged >= 30 and faces_met >= 1, (converged, faces_met)


def _random_problem(rng, n: int):
    """Least change on n joints with a random symmetric coupling H [N m/rad] (indefinite half
    the time), its box [N m/rad], w [m/rad] and a target b [m/N] between the stiffest plan's
    compliance and 4 times it; None where the stiffest plan is unstable."""
    a = rng.normal(size=(n, n))
    h = (a + a.T) * rng.uniform(1.0, 8.0)
    lo = rng.uniform(0.5, 10.0, n)
    hi = lo + rng.uniform(20.0, 120.0, n)
    w = rng.normal(size=n) * rng.uniform(0.05, 0.5)
    phi_hi, chol, _ = phi_floats(hi.tolist(), h.tolist(), w.tolist())
    if chol is None:
        return None
    b = phi_hi * rng.uniform(1.05, 4.0)
    c = rng.uniform(0.1, 50.0, n)
    target = rng.uniform(lo, hi)
    beta = rng.uniform(0.0, 3.0, n)
    return (c, target, beta), {"w": w, "h": h, "b": b, "lo": lo, "hi": hi}


def test_random_problems_of_one_to_four_joints_end_alike(monkeypatch):
    """Random problems of 1-4 joints, from the stiffest plan, the preferred point and random
    points of the box, with and without a margin: the same ends and faces."""
    rng = np.random.default_rng(2818)
    runs = converged = 0
    for n in (1, 2, 3, 4):
        for _ in range(120):
            drawn = _random_problem(rng, n)
            if drawn is None:
                continue
            args, kw = drawn
            starts = [kw["hi"], np.clip(args[1], kw["lo"], kw["hi"])] + [
                rng.uniform(kw["lo"], kw["hi"]) for _ in range(2)
            ]
            faces: list = []
            known: list = []
            for start in starts:
                margin = float(rng.choice([0.0, 0.0, 1.0]))
                (ours, our_faces, sol), (theirs, _, _) = _both(
                    monkeypatch, *args, **kw, start=start, known=known, margin=margin, faces=faces
                )
                assert ours == theirs, (n, start)
                faces[:] = our_faces
                if sol.converged:
                    known.append(sol.d)
                runs += 1
                converged += ours[2]
    assert runs >= 800 and converged >= 200, (runs, converged)


def test_a_work_budget_cuts_both_methods_at_the_same_iterate(full, monkeypatch):  # noqa: F811
    """A deadline of k checks (Deadline.after_checks) stops both methods at the same check:
    both raise TimedOut carrying the same stable iterate, or both end alike."""
    args, kw, starts = next(iter(_non_convex_problems(full, seed=2819, rhos=(0.0,), draws=400)))
    cuts = 0
    for start in starts[:4]:
        for k in range(0, 25, 3):
            outcomes = []
            for native in (True, False):
                monkeypatch.setattr(least_change, "_NATIVE", native)
                try:
                    with within(Deadline.after_checks(k)):
                        sol = least_change._kkt_newton(*args, **kw, start=start, faces=[])
                    outcomes.append(("ended", _end(sol)))
                except TimedOut as stop:
                    outcomes.append(("cut", bits(stop.best.tolist())))
            assert outcomes[0] == outcomes[1], (k, outcomes)
            cuts += outcomes[0][0] == "cut"
    assert cuts >= 4, cuts


def test_an_error_in_the_deadline_check_propagates(full, monkeypatch):  # noqa: F811
    """Only TimedOut is the method's to answer; anything else the check raises reaches the
    caller as it was raised."""
    args, kw, starts = next(iter(_non_convex_problems(full, seed=2819, rhos=(0.0,), draws=400)))

    def broken(best=None):
        raise RuntimeError("the check itself failed")

    monkeypatch.setattr(deadline, "check", broken)
    with pytest.raises(RuntimeError, match="the check itself failed"):
        least_change._kkt_newton(*args, **kw, start=starts[0], faces=[])


def test_the_compiled_method_refuses_what_it_was_not_built_for():
    """More than 4 joints, or inputs of the wrong length: a ValueError, never a wrong answer
    (least change runs the Python method past 4 joints)."""
    native = least_change._native
    limits = (60, 1e-3, 1e-4, 3, 12, 4, ((1e-3, 6),))
    rest = {"b": 0.1, "known": [], "margin": 0.0, "faces": None, "steps": 60, "check": deadline.check}
    rest |= {"timed_out": TimedOut, "kkt_tolerance": 1e-9, "limits": limits}

    def problem(n: int) -> dict:
        one = [1.0] * n
        eye = [[float(i == j) for j in range(n)] for i in range(n)]
        return {"c": one, "target_d": one, "beta": one, "w": one, "h": eye, "lo": one, "hi": one}

    with pytest.raises(ValueError, match="1-4 joints"):
        native.kkt_newton(**problem(5), start=[1.0] * 5, **rest)
    with pytest.raises(ValueError, match="start: expected 4 entries"):
        native.kkt_newton(**problem(4), start=[1.0] * 5, **rest)
    with pytest.raises(TypeError):  # (every argument named: a missing one is an error)
        native.kkt_newton(**problem(4), start=[1.0] * 4)


def _convex_runs(full):  # noqa: F811
    """(args, kw) of least_change_convex on the plans' convex problems (smooth band plans from
    0 kPa), from the least-pressure plan, the stiffest and the softest plan, with and without a
    margin."""
    from exoserve.planning import least_pressure_coupled
    from tests.test_solver_starts import _smooth_problems

    runs = []
    for terms, problem, beta in _smooth_problems(full, 40, seed=2821):
        cheapest = least_pressure_coupled.least_pressure(
            beta, problem.w, problem.h, problem.b, lo=problem.lo, hi=problem.hi
        ).d
        for start, margin in ((cheapest, 0.0), (problem.hi, 0.0), (problem.lo, 0.0), (cheapest, 0.5)):
            args = (terms.cc, terms.t, terms.beta_rho, problem.w)
            kw = {"h": problem.h, "b": problem.b, "lo": problem.lo, "hi": problem.hi, "start": start}
            runs.append((args, {**kw, "margin": margin}))
    return runs


def _convex_end(monkeypatch, native: bool, args, kw):
    monkeypatch.setattr(least_change, "_NATIVE", native)
    try:
        return ("ended", *_end(least_change.least_change_convex(*args, **kw)))
    except TimedOut as stop:
        return ("cut", None if stop.best is None else bits(stop.best.tolist()))
    finally:
        monkeypatch.setattr(least_change, "_NATIVE", True)


def test_the_convex_solve_ends_where_the_python_method_ends(full, monkeypatch):  # noqa: F811
    """least_change_convex compiled (convex_newton) against its Python method: the same end,
    bit for bit, from every start, with and without a margin; and random problems of 1-4
    joints."""
    runs = _convex_runs(full)
    rng = np.random.default_rng(2822)
    for n in (1, 2, 3, 4):
        for _ in range(60):
            drawn = _random_problem(rng, n)
            if drawn is not None:
                (c, target, beta), kw = drawn
                for start in (kw["hi"], rng.uniform(kw["lo"], kw["hi"])):
                    rest = {k: v for k, v in kw.items() if k != "w"}
                    runs.append(((c, target, beta, kw["w"]), {**rest, "start": start, "margin": 0.0}))
    converged = 0
    for args, kw in runs:
        ours, theirs = _convex_end(monkeypatch, True, args, kw), _convex_end(monkeypatch, False, args, kw)
        assert ours == theirs, (ours, theirs)
        converged += ours[0] == "ended" and ours[3]
    assert len(runs) >= 300 and converged >= 150, (len(runs), converged)


def test_a_work_budget_cuts_both_convex_solves_alike(full, monkeypatch):  # noqa: F811
    """A deadline of k checks: both raise TimedOut with the same last iterate that keeps the
    margin (None where none has yet), or both end alike."""
    args, kw = _convex_runs(full)[3]  # (a start with the margin)
    kinds = set()
    for k in range(0, 12):
        with within(Deadline.after_checks(k)):
            ours = _convex_end(monkeypatch, True, args, kw)
        with within(Deadline.after_checks(k)):
            theirs = _convex_end(monkeypatch, False, args, kw)
        assert ours == theirs, (k, ours, theirs)
        kinds.add(ours[0])
    assert kinds == {"cut", "ended"}, kinds


def test_soften_set_answers_as_the_python_function_does(monkeypatch):
    """least_change.soften_set compiled and in Python: the same D to the bit, or None alike, on
    random problems of 1-4 joints (couplings dense or indefinite, every subset of joints, targets
    from below the stiffest plan's phi to past the softest's, some unstable at lo); every
    outcome occurs (the test can tell)."""
    rng = np.random.default_rng(2980)
    outcomes = {"softened": 0, "base": 0, "none": 0}
    for k in range(400):
        n = 1 + k % 4
        a = rng.normal(size=(n, n)) * 10.0 ** rng.uniform(-1.0, 1.0)
        h = 0.5 * (a + a.T) if k % 3 else np.zeros((n, n))
        lo = np.abs(rng.normal(size=n)) * 10.0 ** rng.uniform(-1.0, 1.0)
        base = (
            lo
            + np.abs(rng.normal(size=n)) * 10.0 ** rng.uniform(0.5, 2.0)
            + max(0.0, -np.linalg.eigvalsh(h)[0])
        )
        w = rng.normal(size=n)
        w[rng.random(n) < 0.1] = 0.0
        phi_base = float(w @ np.linalg.solve(h + np.diag(base), w))
        b = phi_base * float(rng.choice([0.5, 1.0, 1.5, 3.0, 30.0]))
        for size in range(1, n + 1):
            for joints in itertools.combinations(range(n), size):
                ends = []
                for native in (True, False):
                    monkeypatch.setattr(least_change, "_NATIVE", native)
                    d = least_change.soften_set(joints, base, w, h=h, b=b, lo=lo)
                    ends.append(None if d is None else bits(d.tolist()))
                assert ends[0] == ends[1], (k, joints)
                if ends[0] is None:
                    outcomes["none"] += 1
                elif ends[0] == bits(base.tolist()):
                    outcomes["base"] += 1
                else:
                    outcomes["softened"] += 1
    assert all(v >= 50 for v in outcomes.values()), outcomes
