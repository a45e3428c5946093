"""The compiled search along the curves of a double least eigenvalue
(exoserve/planning/_margin_curves.c) against its reference, the NumPy search of
:func:`exoserve.planning.stability_margin._corank2_candidates`: the same candidates, bit for bit
and in the same order, and the same number of deadline checks, on random band plans where the
stability margin binds and on random boxes and couplings (dense, indefinite, one joint pinned);
errors and cuts as Python's.
"""

from __future__ import annotations

import numpy as np
import pytest

from exoserve import deadline
from exoserve.deadline import Deadline, TimedOut, within
from exoserve.planning import stability_margin as sm
from exoserve.planning.planner import Planner
from exoserve.stiffness.exoskeleton import Exoskeleton
from tests.test_solver_starts import _margin_problems


def _random_problem(rng: np.random.Generator, k: int) -> tuple:
    """(w, h, lo, hi, margin): a random coupling (some indefinite), box (joint k % 4 pinned in
    one problem of five) and a margin between 0.3 and 0.95 of lambda_min at the stiffest plan."""
    a = rng.normal(size=(4, 4)) * 10.0 ** rng.uniform(-1.0, 1.0)
    h = 0.5 * (a + a.T)
    lo = np.abs(rng.normal(size=4)) * 10.0 ** rng.uniform(0.0, 1.5)
    hi = lo + np.abs(rng.normal(size=4)) * 10.0 ** rng.uniform(0.5, 2.0)
    if k % 5 == 0:
        lo[k % 4] = hi[k % 4]
    top = float(np.linalg.eigvalsh(h + np.diag(hi))[0])
    if top <= 0.0:
        hi = hi + (1.0 - top)
        top = float(np.linalg.eigvalsh(h + np.diag(hi))[0])
    return rng.normal(size=4), h, lo, hi, top * float(rng.uniform(0.3, 0.95))


@pytest.fixture(scope="module")
def problems():
    full = Planner(Exoskeleton.default().arm("right"))
    out = [(w, h, lo, hi, margin) for _, w, h, _, lo, hi, margin, _, _ in _margin_problems(full, 12, 2960)]
    rng = np.random.default_rng(2961)
    out += [_random_problem(rng, k) for k in range(60)]
    return out


def _search(monkeypatch, native: bool, problem) -> tuple:
    """The candidates' bits, shape and the deadline checks the search made."""
    calls = [0]
    check = deadline.check

    def counting(best=None):
        calls[0] += 1
        return check(best)

    with monkeypatch.context() as m:
        m.setattr(sm, "_NATIVE", native)
        m.setattr(deadline, "check", counting)
        d = sm._corank2_candidates(*problem)
    return d.shape, d.tobytes(), calls[0]


def test_the_compiled_search_is_built_and_used():
    from exoserve.planning import _margin_curves

    assert sm._curves is _margin_curves and sm._NATIVE


def test_the_candidates_are_the_numpy_search_s_to_the_bit(problems, monkeypatch):
    """Every problem's candidates (rows, order, bits) and deadline checks are the same compiled
    and in NumPy; many problems have several candidates, some none (the test can tell)."""
    several = none = 0
    for problem in problems:
        got, want = _search(monkeypatch, True, problem), _search(monkeypatch, False, problem)
        assert got == want
        several += got[0][0] >= 2
        none += got[0][0] == 0
    assert several >= 10 and none >= 1, (several, none)


def test_the_softest_plans_are_the_same(problems, monkeypatch):
    """softest_with_margin, which takes the candidates: the same plan to the bit either way."""
    for w, h, lo, hi, margin in problems:
        ends = []
        for native in (True, False):
            monkeypatch.setattr(sm, "_NATIVE", native)
            sol = sm._softest_with_margin(w, h, lo, hi, margin)
            ends.append((sol.d.tobytes(), sol.value, sol.iterations))
        assert ends[0] == ends[1]


def test_a_work_budget_cuts_both_searches_at_the_same_check(problems, monkeypatch):
    """A deadline of k checks: both searches raise TimedOut at the same one (after the scan, after
    a zoom step) or both finish."""
    w, h, lo, hi, margin = problems[0]
    cuts = 0
    for k in range(9):
        outcomes = []
        for native in (True, False):
            monkeypatch.setattr(sm, "_NATIVE", native)
            try:
                with within(Deadline.after_checks(k)):
                    outcomes.append(sm._corank2_candidates(w, h, lo, hi, margin).tobytes())
            except TimedOut as stop:
                outcomes.append(("cut", stop.best))
        assert outcomes[0] == outcomes[1], k
        cuts += isinstance(outcomes[0], tuple)
    assert cuts >= 5, cuts


def test_an_error_in_the_deadline_check_propagates(problems, monkeypatch):
    def broken(best=None):
        raise RuntimeError("the check itself failed")

    monkeypatch.setattr(deadline, "check", broken)
    with pytest.raises(RuntimeError, match="the check itself failed"):
        sm._corank2_candidates(*problems[0])


def test_the_compiled_search_refuses_what_it_cannot_search():
    """Pivots that are not 12 rows of the joints 0-3 each once (a joint twice, a fraction, NaN),
    scans too short or too long: a ValueError."""
    curves = sm._curves
    base = {
        "w": [1.0] * 4, "h": np.eye(4).tolist(), "lo": [1.0] * 4, "hi": [10.0] * 4, "margin": 0.5,
        "tolerance": 1e-9, "pivots": sm._PIVOTS_LIST, "scan": sm._SCAN_LIST, "zoom": sm._ZOOM_LIST,
        "zoom_steps": 6, "check": deadline.check,
    }  # fmt: skip
    assert isinstance(curves.candidates(**base), list)
    with pytest.raises(ValueError, match="12 rows"):
        curves.candidates(**{**base, "pivots": sm._PIVOTS_LIST[:11]})
    nan = float("nan")
    for row in ([0, 1, 2, 4], [0, 1, 0, 1], [0.0, 1.0, 2.5, 3.0], [0.0, 1.0, nan, 3.0], [0, 1, 2, -1]):
        with pytest.raises(ValueError, match="joints 0-3, each once"):
            curves.candidates(**{**base, "pivots": [row] * 12})
    with pytest.raises(ValueError, match="scan"):
        curves.candidates(**{**base, "scan": [0.0]})
    with pytest.raises(ValueError, match="scan"):
        curves.candidates(**{**base, "scan": [0.0] * 1000})


def test_a_search_run_inside_another_s_check_changes_neither(problems):
    """The search's work arrays are its call's own: another search run while the first waits in
    its deadline check (what another thread's plan does when the check lets the GIL go) leaves
    the first one's candidates as they are alone (with static arrays the first one's answer was
    the second's brackets: other candidates, or none)."""

    def search(problem, check):
        w, h, lo, hi, margin = problem
        return sm._curves.candidates(
            w=list(map(float, w)), h=np.asarray(h, dtype=float).tolist(), lo=list(map(float, lo)),
            hi=list(map(float, hi)), margin=float(margin), tolerance=1e-9, pivots=sm._PIVOTS_LIST,
            scan=sm._SCAN_LIST, zoom=sm._ZOOM_LIST, zoom_steps=6, check=check,
        )  # fmt: skip

    alone = [search(p, lambda: None) for p in problems]
    found = [k for k, c in enumerate(alone) if c]
    assert len(found) >= 4
    for a, b in zip(found, found[1:] + found[:1], strict=True):
        nested = []
        assert search(problems[a], lambda: nested.append(search(problems[b], lambda: None))) == alone[a]
        assert nested and all(n == alone[b] for n in nested)
