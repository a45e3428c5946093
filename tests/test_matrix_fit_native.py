"""The compiled matrix match (exoserve/planning/_matrix_fit.c) against its reference, the Python
Gauss-Newton loop of :func:`exoserve.planning.matrix.solve_full`: the same answers, bit for bit
(D, status, message, steps, residual), on random matrix targets at random poses with and without
hand loads (isotropic, anisotropic, nearly singular, some far out of reach: the slow matches that
crawl to the stability boundary and take the geodesic acceleration among them); the same cuts
under a work-budget deadline; its box QP against :func:`~exoserve.planning.matrix.box_qp_floats`
from every kind of start face, the cycling step of bench body matrix:50010 included.

Not reached here: the box QP's last fallback, the enumeration of every face, which the compiled
QP calls back into NumPy for (no step of 3,000 bench bodies and no one of 20,000 random
degenerate box QPs needed it).
"""

from __future__ import annotations

import numpy as np
import pytest

from exoserve import deadline
from exoserve.deadline import Deadline, TimedOut, within
from exoserve.errors import SingularConfiguration
from exoserve.planning import matrix
from exoserve.planning.objectives import LeastPressure, in_scaled_compliances
from exoserve.planning.planner import Planner
from exoserve.planning.targets import MatrixTarget
from exoserve.stiffness.exoskeleton import Exoskeleton
from tests.bits import bits
from tests.conftest import random_q
from tests.test_solver_starts import _STEP_50010, _ill_conditioned_box_qp


@pytest.fixture(scope="module")
def full():
    return Planner(Exoskeleton.default().arm("right"), stiffness_model="full")


def _target(rng: np.random.Generator) -> MatrixTarget:
    """A random SPD stiffness [N/m]: eigenvalues over one to four decades (some nearly
    singular), a random orientation."""
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    k = 10.0 ** rng.uniform(1.0, 3.5) * 10.0 ** -rng.uniform(0.0, rng.choice([1.0, 2.0, 4.0]), 3)
    return MatrixTarget(q @ np.diag(k) @ q.T)


@pytest.fixture(scope="module")
def problems(full):
    """(point, target, the joints model's optimum d0) of random matrix plans the full model fits."""
    rng = np.random.default_rng(2990)
    out = []
    while len(out) < 100:
        q = random_q(full.arm, rng)
        force = rng.normal(scale=10.0, size=3) if rng.random() < 0.6 else None
        target = _target(rng)
        try:
            p = full.prepare(q, force, target, "full")
            if len(out) % 2:  # a target some plan meets: the Kc of a random stable D in the box
                d = p.d_lo + (p.d_hi - p.d_lo) * rng.uniform(0.3, 1.0, 4)
                if float(np.linalg.eigvalsh(p.coupling + np.diag(d))[0]) <= 0.0:
                    continue
                bc = p.jacobian @ np.linalg.solve(p.coupling + np.diag(d), p.jacobian.T)
                target = MatrixTarget(np.linalg.inv(0.5 * (bc + bc.T)))
                p = full.prepare(q, force, target, "full")
            matrix.refuse_singular(p)
            sol = matrix.solve_joints(full, p, target, in_scaled_compliances(p, LeastPressure()))
        except SingularConfiguration:
            continue
        out.append((p, target, 1.0 / np.array(sol.s)))
    return out


def _end(sol) -> tuple:
    return (bits(list(sol.s)), sol.status, sol.message, sol.iterations, bits(sol.residual))


def test_the_compiled_fit_is_built_and_used():
    from exoserve.planning import _matrix_fit

    assert matrix._native is _matrix_fit and matrix._NATIVE


def test_the_fits_answer_as_the_python_loop_does(full, problems, monkeypatch):
    """Every problem's answer is the same to the bit compiled and in Python; long fits (past the
    geodesic acceleration's start) and unmatched targets are among them (the test can tell)."""
    long = approximate = ok = 0
    for p, target, d0 in problems:
        ends = []
        for native in (True, False):
            monkeypatch.setattr(matrix, "_NATIVE", native)
            ends.append(_end(matrix.solve_full(full, p, target, d0)))
        assert ends[0] == ends[1]
        long += ends[0][3] > matrix._GEODESIC_AFTER
        approximate += ends[0][1] == "approximate"
        ok += ends[0][1] == "ok"
    assert long >= 2 and approximate >= 10 and ok >= 10, (long, approximate, ok)


def test_the_planner_s_matrix_plans_answer_alike(monkeypatch):
    """800 of the fuzzing draws' matrix plans (tests/valid_requests.py: either model and arm,
    hand loads, targets in and out of reach) through the service: the same answers to the bit
    (status, message, every pressure); among the fits, long ones that crawl to the stability
    boundary (the slow class of issue 28)."""
    from exoserve.api.schemas import PlanRequest
    from exoserve.api.service import Service
    from exoserve.api.settings import ServiceSettings
    from exoserve.errors import InputError
    from tests.valid_requests import Space, make_body

    service = Service(ServiceSettings(plan_deadline_ms=60_000))
    space = Space(service)
    steps: list[int] = []
    fit = matrix.solve_full

    def counting(*args, **kw):
        sol = fit(*args, **kw)
        steps.append(sol.iterations)
        return sol

    monkeypatch.setattr(matrix, "solve_full", counting)
    for i in range(800):
        body = make_body(space, "matrix", i)
        body.pop("deadline_ms", None)  # (a short one cuts where the machine's speed says: not the fit's)
        req = PlanRequest.model_validate(body)
        ends = []
        for native in (True, False):
            monkeypatch.setattr(matrix, "_NATIVE", native)
            try:
                answer, _ = service.plan(req)
            except InputError as exc:
                ends.append(("refused", str(exc)))
                continue
            ends.append(
                (answer["status"], answer["message"], bits([*answer["pressure_a"], *answer["pressure_b"]]))
            )
        assert ends[0] == ends[1], i
    assert sum(k > matrix._GEODESIC_AFTER for k in steps) >= 12, sorted(steps)[-30:]


def test_a_work_budget_cuts_both_fits_at_the_same_iterate(full, problems, monkeypatch):
    """A deadline of k checks stops the compiled and the Python loop at the same step: TimedOut
    carries the same stable iterate, or both answer alike."""
    cuts = 0
    slow = sorted(problems, key=lambda pr: -matrix.solve_full(full, *pr).iterations)[:3]
    for p, target, d0 in slow:
        for k in (0, 1, 2, 5, 11, 17, 40):
            outcomes = []
            for native in (True, False):
                monkeypatch.setattr(matrix, "_NATIVE", native)
                try:
                    with within(Deadline.after_checks(k)):
                        outcomes.append(("ended", _end(matrix.solve_full(full, p, target, d0))))
                except TimedOut as stop:
                    outcomes.append(("cut", bits(stop.best.tolist())))
            assert outcomes[0] == outcomes[1], k
            cuts += outcomes[0][0] == "cut"
    assert cuts >= 10, cuts


def test_an_error_in_the_deadline_check_propagates(full, problems, monkeypatch):
    def broken(best=None):
        raise RuntimeError("the check itself failed")

    monkeypatch.setattr(deadline, "check", broken)
    with pytest.raises(RuntimeError, match="the check itself failed"):
        matrix.solve_full(full, *problems[0])


def _qp_end(x, face) -> tuple:
    return bits(list(x)), list(face)


def test_the_box_qp_answers_as_box_qp_floats_does():
    """Random and ill-conditioned box QPs (columns over six decades, bounds at 0) and the cycling
    step of matrix:50010, from the faces all free, all at hi, all at lo and random: the same
    minimiser to the bit and the same face handed back."""
    native = matrix._native
    rng = np.random.default_rng(2991)
    cases = [tuple(np.array(v) for v in _STEP_50010)]
    for k in range(300):
        if k % 2:
            cases.append(_ill_conditioned_box_qp(rng))
        else:
            a = rng.normal(size=(6, 4)) * 10 ** rng.uniform(-2, 2, 4)
            cases.append(
                (
                    a.T @ a,
                    a.T @ rng.normal(size=6),
                    -(10 ** rng.uniform(-3, 0, 4)),
                    10 ** rng.uniform(-3, 0, 4),
                )
            )
    for hess, g, lo, hi in cases:
        for start in ([0] * 4, [1] * 4, [-1] * 4, rng.integers(-1, 2, 4).tolist()):
            face = list(start)
            want = _qp_end(
                matrix.box_qp_floats(hess.tolist(), g.tolist(), lo.tolist(), hi.tolist(), face), face
            )
            got = native.box_qp(
                hess=hess.tolist(), g=g.tolist(), lo=lo.tolist(), hi=hi.tolist(), face=start,
                every_face=matrix._every_face_floats, lin_alg_error=np.linalg.LinAlgError,
            )  # fmt: skip
            assert _qp_end(*got) == want


def test_the_compiled_fit_refuses_what_it_cannot_fit(full, problems):
    """More than 4 joints, a start that is not stable, a face entry that is not -1, 0 or 1: a
    ValueError."""
    native = matrix._native
    p = problems[0][0]
    base = {
        "h": p.coupling.tolist(), "jac": p.jacobian.tolist(), "wn": [1.0] * 6, "tn": [0.1] * 6,
        "lo": p.d_lo.tolist(), "hi": p.d_hi.tolist(), "s_lo": (1.0 / p.d_hi).tolist(),
        "s_hi": (1.0 / p.d_lo).tolist(), "d": p.d_hi.tolist(), "max_iterations": 60,
        "every_face": matrix._every_face_floats, "lin_alg_error": np.linalg.LinAlgError,
        "check": deadline.check, "timed_out": TimedOut, "stall": matrix._STALL,
        "geodesic": matrix._GEODESIC, "geodesic_after": matrix._GEODESIC_AFTER,
    }  # fmt: skip
    code, iters, path = native.fit(**base)
    assert code == 0 and 1 <= len(path) <= iters + 1
    with pytest.raises(ValueError, match="1-4 joints"):
        native.fit(**{**base, "lo": [1.0] * 5})
    with pytest.raises(ValueError, match="not stable"):
        native.fit(**{**base, "d": (-10.0 * np.abs(p.d_hi) - 1e6).tolist()})
    with pytest.raises(ValueError, match="face"):
        native.box_qp(
            hess=np.eye(4).tolist(), g=[1.0] * 4, lo=[-1.0] * 4, hi=[1.0] * 4, face=[2, 0, 0, 0],
            every_face=matrix._every_face_floats, lin_alg_error=np.linalg.LinAlgError,
        )  # fmt: skip
