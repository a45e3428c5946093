"""The matrix target's early refusal at a rank-deficient Jacobian (issue 28, the CPU tail).

At q3 = q4 = 0 the Jacobian has rank 2, so every plan's Cartesian compliance Bc = J M^-1 J^T is
singular and the plan was refused (``SingularConfiguration``) only after its solve, 43 ms of
the joints model's SQP at its caps (bench body matrix:14378).
:func:`~exoserve.planning.matrix.refuse_singular` refuses it before the solve, with a proof over
every stiffness a plan can answer:

* the same error and message as the refusal after the plan (the solve and
  :func:`~exoserve.planning.forward.finish` run here without the early test);
* the proof's claim checked by sampling: joint compliances anywhere in the point's box, through
  the real forward model, are every one refused;
* a bent elbow is not refused, and the replayed bench body is.
"""

from __future__ import annotations

import numpy as np
import pytest

from exoserve.api.schemas import PlanRequest
from exoserve.api.service import Service
from exoserve.api.settings import ServiceSettings
from exoserve.errors import SingularConfiguration
from exoserve.planning.forward import finish
from exoserve.planning.matrix import refuse_singular, solve_full, solve_joints
from exoserve.planning.objectives import LeastPressure, in_scaled_compliances
from exoserve.planning.planner import Planner
from exoserve.planning.problem import Solution
from exoserve.planning.targets import MatrixTarget
from exoserve.stiffness.compliance import SINGULAR_COMPLIANCE

STRETCHED = [0.5976605261255482, 1.5689978207924777, 0.0, 0.0]  # q3 = q4 = 0: rank-2 Jacobian
TARGET = MatrixTarget(np.diag([793.67, 793.67, 793.67]))


@pytest.mark.parametrize("model", ["joints", "full"])
@pytest.mark.parametrize("force", [None, [1.0, -0.5, 1.5]])
def test_the_early_refusal_is_the_refusal_after_the_plan(right, model, force):
    """Planned without the early test (the real solve and finish), the answer is refused with
    the same error and message the early test raises."""
    ctx = Planner(right, stiffness_model=model)
    hand = None if force is None else np.array(force)
    p = ctx.prepare(np.array(STRETCHED), hand, TARGET, model)
    with pytest.raises(SingularConfiguration) as early:
        refuse_singular(p)
    sol = solve_joints(ctx, p, TARGET, in_scaled_compliances(p, LeastPressure()))
    if model == "full":
        sol = solve_full(ctx, p, TARGET, 1.0 / np.array(sol.s))
    with pytest.raises(SingularConfiguration) as late:
        finish(ctx, p, sol, TARGET)
    assert str(early.value) == str(late.value) == SINGULAR_COMPLIANCE
    with pytest.raises(SingularConfiguration, match="singular"):
        ctx.plan(np.array(STRETCHED), TARGET, hand_force=hand, stiffness_model=model)


def test_every_plan_in_the_box_is_refused_where_the_proof_holds(right):
    """The proof's claim, sampled: joint compliances anywhere in the prepared point's box (its
    corners included), through the real forward model (pressures, their joint stiffness, Bc of
    the full model): every one is stable and refused as singular."""
    ctx = Planner(right, stiffness_model="full")
    rng = np.random.default_rng(14378)
    for force in (None, np.array([1.0, -0.5, 1.5])):
        p = ctx.prepare(np.array(STRETCHED), force, TARGET, "full")
        with pytest.raises(SingularConfiguration):
            refuse_singular(p)
        lo, hi = np.array(p.s_lo), np.array(p.s_hi)
        for k in range(200):
            if k < 16:  # the box's corners
                s = np.where([(k >> i) & 1 for i in range(ctx.h)], hi, lo)
            else:
                s = rng.uniform(lo, hi)
            sol = Solution(s=s.tolist(), status="approximate", message="")
            with pytest.raises(SingularConfiguration):
                finish(ctx, p, sol, TARGET)


def test_nothing_is_decided_early_where_some_plans_in_the_box_are_unstable(right):
    """A hand force that makes the softest joints unstable at the rank-deficient pose: the
    bound needs every plan stable, so the early test leaves it to the plan, which is still
    refused after its solve (or answered ``unstable``)."""
    ctx = Planner(right, stiffness_model="full")
    force = np.array([10.0, -20.0, 5.0])
    p = ctx.prepare(np.array(STRETCHED), force, TARGET, "full")
    assert np.linalg.eigvalsh(p.coupling + np.diag(p.d_lo))[0] < 0.0
    assert refuse_singular(p) is None
    try:
        res = ctx.plan(np.array(STRETCHED), TARGET, hand_force=force, stiffness_model="full")
    except SingularConfiguration as exc:
        assert str(exc) == SINGULAR_COMPLIANCE
    else:
        assert res.status == "unstable"


@pytest.mark.parametrize("q3", [0.02, 0.3])
def test_a_bent_elbow_is_planned(right, q3):
    """Away from the rank-deficient pose nothing is refused early: the plan is answered."""
    ctx = Planner(right, stiffness_model="full")
    q = np.array([0.6, 1.2, q3, 0.4])
    p = ctx.prepare(q, None, TARGET, "full")
    assert refuse_singular(p) is None
    res = ctx.plan(q, TARGET, stiffness_model="full")
    assert res.status in ("ok", "approximate", "infeasible")
    assert res.cartesian_stiffness is not None


def test_the_replayed_bench_body_is_refused_before_its_plan():
    """bench/bench_plan_cpu.py's matrix:14378 (left arm, unity frame) through the service:
    refused with the message of a singular compliance."""
    body = {
        "arm": "left",
        "frame": "unity",
        "q": STRETCHED,
        "target": {"kind": "matrix", "stiffness": np.diag([793.6700516990296] * 3).tolist()},
        "objective": "min_pressure",
        "stiffness_model": "full",
    }
    service = Service(ServiceSettings(plan_deadline_ms=60_000))
    with pytest.raises(SingularConfiguration) as exc:
        service.plan(PlanRequest.model_validate(body))
    assert str(exc.value) == SINGULAR_COMPLIANCE
