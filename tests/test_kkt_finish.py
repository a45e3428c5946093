"""The KKT finish of the barrier methods (:mod:`exoserve.planning.kkt_polish`, issue 28's CPU
tail): its damped retry's step cap, and its Newton method's kernels written out at 4 joints.

* ``_state4`` and ``_jacobian4`` (the KKT residual and its Jacobian at 4 joints, the margin
  binding, at most one bound: every finish the planner makes) give the loops' floats bit for
  bit: every linear system Newton's method solves is the same, so are its steps and answers.

* band_rest:80697 of bench/bench_plan_cpu.py (the slowest band_rest body of the 100k runs): its
  reaching barrier's second finish diverges with whole steps, and the damped retry crept for 40
  steps (0.34 -> 0.22 in its residual) before giving up, then the barrier went on to its end.
  With the retry capped at 16 steps the barrier's answer is the same, to the bit."""

from __future__ import annotations

import numpy as np
import pytest

from exoserve.planning import barrier, kkt_polish
from exoserve.planning import stability_margin as sm
from exoserve.planning.planner import Planner
from exoserve.stiffness.exoskeleton import Exoskeleton
from tests.bits import bits
from tests.test_solver_starts import _assert_on_the_margin, _margin_problems

# band_rest:80697 of bench/bench_plan_cpu.py: the target planned on the margin (a local optimum
# with the third joint on its lower bound)
_CREEP = {
    "beta": [21.99557599351824, 18.349203874034874, 15.948260267162604, 19.933004414533844],
    "w": [-0.1460524287858438, 0.30092263430505306, -0.23492498656230426, -0.1947906102030514],
    "h": [
        [-3.427388991145928, -2.3327509989886144, -2.450216513986127, 0.14463038812076406],
        [-2.3327509989886144, -5.46170775261065, -0.047729312408631805, 3.433263643632873],
        [-2.450216513986127, -0.047729312408631805, -3.1340202146609637, -0.37909216006360635],
        [0.14463038812076406, 3.433263643632873, -0.37909216006360635, -3.1530116651579574],
    ],
    "lo": [6.567859465733981, 4.210663565311916, 4.490570150243445, 4.065444116253697],
    "hi": [34.00926341148346, 50.270629093465836, 67.98843250250482, 39.21698611942527],
    "soft": [34.00926341148346, 9.442548835323135, 4.490570150306943, 6.6689157056453],
    "cheap": [7.982087855307782, 11.838610868103554, 5.838904043001901, 6.459894571819203],
}
_CREEP_B, _CREEP_MARGIN = 0.5568437206960992, 0.2


def _reach_counting(monkeypatch) -> tuple[sm.DirectionSolution, list[int | None]]:
    """band_rest:80697's reaching solve, and the Newton steps of each damped run of its
    finish (None: the run gave up)."""
    runs: list[int | None] = []
    steps = [0]
    newton, solve = kkt_polish._newton, kkt_polish.gauss_solve

    def counting_solve(a, rhs):
        steps[0] += 1
        return solve(a, rhs)

    def recording(*args, **kw):
        steps[0] = 0
        got = newton(*args, **kw)
        if kw.get("damped"):
            runs.append(steps[0] if got is None else got[3])
        return got

    monkeypatch.setattr(kkt_polish, "_newton", recording)
    monkeypatch.setattr(kkt_polish, "gauss_solve", counting_solve)
    # (the Python loop, whose gauss_solve calls count the steps of a run that gives up; the
    # compiled loop takes the same steps: tests/test_kkt_newton_native.py)
    monkeypatch.setattr(kkt_polish, "_NATIVE", False)
    beta, w, h, lo, hi, soft, cheap = (
        np.array(_CREEP[k]) for k in ("beta", "w", "h", "lo", "hi", "soft", "cheap")
    )
    got = sm.least_pressure_reaching(
        beta, w, h, _CREEP_B, lo=lo, hi=hi, margin=_CREEP_MARGIN, soft=soft, cheap=cheap
    )
    return got, runs


def test_band_rest_80697_the_damped_retry_gives_up_at_its_cap_and_the_answer_is_the_same(monkeypatch):
    """The damped retry stops after 16 Newton steps (it crept for all 40 before), fails as it
    did, and the barrier's answer is the one it gave with 40, bit for bit: converged, on
    phi = b, with the margin, in the box."""
    monkeypatch.setattr(sm, "_BUDGET", 10**9)  # (its 468 steps: the reaching solve's budget lifted)
    with monkeypatch.context() as m:
        m.setattr(kkt_polish, "_MAX_DAMPED_STEPS", 40)
        before, runs_before = _reach_counting(m)
    now, runs_now = _reach_counting(monkeypatch)
    assert runs_before == [40] and runs_now == [kkt_polish._MAX_DAMPED_STEPS] == [16]
    assert before.converged and now.converged
    assert [x.hex() for x in now.d.tolist()] == [x.hex() for x in before.d.tolist()]
    assert now.iterations == before.iterations  # (a failed finish adds no steps to the count)
    h, w, lo, hi = (np.array(_CREEP[k]) for k in ("h", "w", "lo", "hi"))
    _assert_on_the_margin(now.d, h, w, _CREEP_B, lo, hi, _CREEP_MARGIN)


def test_band_rest_80697_stops_at_the_reaching_solves_budget_on_the_margin_and_says_so(monkeypatch):
    """Its reaching solve takes 468 Newton steps to converge; with the budget (200) it stops
    there, not converged and ``cut``, with its last iterate moved onto phi = b: still on the
    margin, in the box, at most 1 % more total pressure than the converged optimum. The
    planner answers it ``approximate``, its message naming the budget (bench/bench_plan_cpu.py
    --replay band_rest:80697)."""
    cut, _ = _reach_counting(monkeypatch)
    with monkeypatch.context() as m:
        m.setattr(sm, "_BUDGET", 10**9)
        full, _ = _reach_counting(m)
    assert full.converged and not full.cut and full.iterations > sm._BUDGET
    assert not cut.converged and cut.cut and cut.iterations == sm._BUDGET
    h, w, lo, hi = (np.array(_CREEP[k]) for k in ("h", "w", "lo", "hi"))
    _assert_on_the_margin(cut.d, h, w, _CREEP_B, lo, hi, _CREEP_MARGIN)
    beta = np.array(_CREEP["beta"])
    assert float(beta @ full.d) <= float(beta @ cut.d) <= 1.01 * float(beta @ full.d)


def test_a_cut_reaching_solve_is_answered_approximate_with_the_budget_in_its_message():
    """bench/bench_plan_cpu.py's direction:82152 (min_pressure): its reaching solve runs past
    the budget; the answer is `approximate`, and its message says the solver stopped at its
    budget, not that it had no start."""
    from exoserve.api.schemas import PlanRequest
    from exoserve.api.service import Service
    from exoserve.api.settings import ServiceSettings

    body = {
        "arm": "right",
        "frame": "robot",
        "q": [1.9198621771937625, 1.3618630142393335, 0.9507118956595804, 1.1388076682703239],
        "target": {
            "kind": "direction",
            "direction": [1e-300, 0.41994992469110665, 6.6e-175],
            "stiffness": 1.0,
        },
        "objective": "min_pressure",
        "stiffness_model": "full",
        "hand_force": [6.138869981731227, -7.007290286168118, 3.3011240421536217],
    }
    service = Service(ServiceSettings(plan_deadline_ms=60_000))
    answer, _ = service.plan(PlanRequest.model_validate(body))
    assert answer["status"] == "approximate", answer["message"]
    assert f"stopped at its budget of {sm._BUDGET} Newton steps" in answer["message"]
    assert answer["stable"] is True


def _systems(monkeypatch, written_out: bool, run) -> tuple[list, object]:
    """Every linear system (Jacobian, right-hand side) the finish's Newton method solves while
    ``run()`` runs, as bits, and run()'s value; with the written-out kernels or the loops."""
    seen: list = []
    solve = kkt_polish.gauss_solve

    def recording(a, rhs):
        seen.append(bits([list(row) for row in a] + [list(rhs)]))
        return solve(a, rhs)

    with monkeypatch.context() as m:
        m.setattr(kkt_polish, "_WRITTEN_OUT", written_out)
        m.setattr(kkt_polish, "gauss_solve", recording)
        # (the Python loop, whose kernels are compared: the compiled loop is held to it in
        # tests/test_kkt_newton_native.py)
        m.setattr(kkt_polish, "_NATIVE", False)
        got = run()
    return seen, got


def _newton_bits(got) -> object:
    return (
        None if got is None else bits([np.asarray(a).tolist() for a in got[:3]] + [got[3], got[4].tolist()])
    )


def test_the_written_out_residual_and_jacobian_give_the_loops_systems_and_steps(monkeypatch):
    """Newton's method on random KKT systems at 4 joints (0-4 free joints, with and without the
    bound, whole and damped steps, multipliers and null vectors of any scale and sign): the same
    linear systems, to the bit, and the same answer (or none) as with the loops."""
    rng = np.random.default_rng(2812)
    shapes = set()
    solved = systems = 0
    for _ in range(400):
        a = rng.normal(size=(4, 4))
        h = a + a.T
        w = rng.normal(size=4) * 10.0 ** rng.uniform(-2.0, 0.0)
        margin = float(rng.uniform(0.05, 1.0))
        x0 = np.abs(rng.normal(size=4)) * 3.0 + float(np.max(np.abs(np.linalg.eigvalsh(h)))) + margin
        x0[int(rng.integers(4))] = 0.0 if rng.random() < 0.1 else x0[0]  # (a zero entry, now and then)
        dh = h + np.diag(x0)
        b = float(w @ np.linalg.solve(dh, w)) * float(rng.uniform(0.9, 1.1))
        g = np.abs(rng.normal(size=4)) + 0.1
        v = np.linalg.eigh(dh - margin * np.eye(4))[1][:, 0] * (1.0 if rng.random() < 0.5 else -1.0)
        f_idx = np.sort(rng.permutation(4)[: int(rng.integers(5))])
        a_idx = np.arange(1) if rng.random() < 0.6 else np.arange(0)
        bounds = ([w], [b], [-1.0]) if a_idx.size or rng.random() < 0.5 else ([], [], [])  # (or none at all)
        problem = kkt_polish._Problem(g, *bounds, h=h, margin=margin)
        damped = bool(rng.random() < 0.4)
        shapes.add((f_idx.size, a_idx.size, damped))
        kw = {"f_idx": f_idx, "a_idx": a_idx, "margin_binds": True, "scale_d": float(np.max(np.diag(dh)))}

        def run(problem=problem, x0=x0, v=v, kw=kw, damped=damped):
            return kkt_polish._newton(problem, x0, v, damped=damped, **kw)

        loops, got_loops = _systems(monkeypatch, False, run)
        written, got_written = _systems(monkeypatch, True, run)
        assert written == loops
        assert _newton_bits(got_written) == _newton_bits(got_loops)
        systems += len(loops)
        solved += got_loops is not None
    assert len(shapes) == 5 * 2 * 2  # (every count of free joints, with and without the bound, both ways)
    assert systems > 1000 and solved > 20, (systems, solved)


@pytest.fixture(scope="module")
def full():
    return Planner(Exoskeleton.default().arm("right"))


def test_the_written_out_kernels_give_the_barriers_answers_bit_for_bit(full, monkeypatch):
    """Random band plans where the margin binds: the least-pressure plan with the margin
    (barrier.solve_along, its finish without a binding bound) and the target planned on the
    margin (least_pressure_reaching, its finish with the bound) take the same linear systems and
    give the same plans, bit for bit, with the written-out kernels as with the loops; and
    band_rest:80697's damped run too."""
    problems = _margin_problems(full, 12, 2813)
    assert len(problems) >= 8, len(problems)
    runs = []
    for beta, w, h, b, lo, hi, margin, soft, cheap in problems:
        kw = {"lo": lo, "hi": hi, "margin": margin}
        runs.append(lambda a=(beta, w, h), kw=kw, b=b: barrier.solve_along(*a, b=b, start=kw["hi"], **kw))
        kw = {**kw, "soft": soft, "cheap": cheap}
        runs.append(lambda a=(beta, w, h, b), kw=kw: sm.least_pressure_reaching(*a, **kw))
    creep = {k: np.array(v) for k, v in _CREEP.items()}
    a = (creep.pop("beta"), creep.pop("w"), creep.pop("h"), _CREEP_B)
    runs.append(lambda: sm.least_pressure_reaching(*a, margin=_CREEP_MARGIN, **creep))
    systems = 0
    for run in runs:
        loops, got_loops = _systems(monkeypatch, False, run)
        written, got_written = _systems(monkeypatch, True, run)
        assert written == loops
        assert bits(got_written.d.tolist()) == bits(got_loops.d.tolist())
        assert (got_written.converged, got_written.iterations) == (got_loops.converged, got_loops.iterations)
        systems += len(loops)
    assert systems > 100, systems
