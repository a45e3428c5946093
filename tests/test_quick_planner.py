"""The quick planner (what the server runs on its event loop) against the ordinary planner:
the same plans where it answers, and NotQuick, before any slow solve, everywhere else."""

from __future__ import annotations

import numpy as np
import pytest

from exoserve.errors import InputError
from exoserve.planner import NotQuick, Planner, Previous
from exoserve.targets import BandTarget, DirectionTarget, MatrixTarget, MinStiffnessTarget
from tests.conftest import random_q
from tests.oracles import unit


@pytest.mark.parametrize("model", ["full", "joints"])
def test_quick_plans_are_the_ordinary_plans_or_refused(right, model):
    quick = Planner(right, stiffness_model=model, quick=True)
    ordinary = Planner(right, stiffness_model=model)
    rng = np.random.default_rng(120)
    answered = refused = 0
    for i in range(1500):
        q = random_q(right, rng)
        k = float(np.exp(rng.uniform(np.log(1.0), np.log(2000.0))))
        if i % 2:
            target = DirectionTarget(unit(rng.normal(size=3)), k)
        else:
            anchor = right.kinematics(q).position + rng.normal(scale=0.5, size=3)
            target = BandTarget(anchor, k, rest_length=0.05 if i % 4 == 0 else None)
        force = rng.normal(scale=10.0, size=3) if i % 3 == 0 else None
        try:
            want = ordinary.plan(q, target, force)
        except InputError as exc:  # the same input error from both
            with pytest.raises(type(exc), match="."):
                quick.plan(q, target, force)
            continue
        try:
            got = quick.plan(q, target, force)
        except NotQuick:
            refused += 1
            assert model == "full"  # the joints model's closed form is always quick
            continue
        answered += 1
        assert (got.status, got.message, got.iterations) == (want.status, want.message, want.iterations)
        np.testing.assert_array_equal(got.pressure_a, want.pressure_a)
        np.testing.assert_array_equal(got.pressure_b, want.pressure_b)
    assert answered > 0.85 * (answered + refused)
    if model == "full":
        assert refused > 0  # the points whose active set does not settle (slow methods follow)


def test_the_quick_planner_refuses_every_other_kind(right):
    quick = Planner(right, quick=True)
    q = np.radians([40.0, 15.0, 45.0, 10.0])
    band = BandTarget([0.35, -0.25, -0.75], 60.0)
    previous = Previous(np.full(4, 200.0), np.full(4, 200.0))
    for call in (
        lambda: quick.plan(q, band, objective="smooth", previous=previous),
        lambda: quick.plan(q, BandTarget([0.35, -0.25, -0.75], 60.0, along="motion")),
        lambda: quick.plan(q, MatrixTarget(np.diag([60.0, 80.0, 100.0]))),
        lambda: quick.plan(q, MinStiffnessTarget(np.eye(3), [50.0, 50.0, 50.0])),
    ):
        with pytest.raises(NotQuick):
            call()
    assert quick.plan(q, band).status  # a min_pressure band target is quick
