"""Plans where a solver's quantity is rounding alone: subnormal couplings and NaN never pass.

band_rest:74892 of bench/bench_plan_cpu.py (a hand force with a subnormal component, 2.2e-308
N) answered ``infeasible`` with NaN pressures at two joints: the coupling H had entries of
~1e-309 between the joints that do not act along the band and the rest, so the least-pressure
active set's denominator for those joints was rounding (~1e-310) instead of 0, its t overflowed
and D came out NaN. Every check after it compared with NaN (False) and passed, and LAPACK's
Cholesky factor passed a NaN pivot, so that NaN plan was "stable" and "converged".
"""

from __future__ import annotations

import json
import math

import numpy as np

from exoserve.api.schemas import PlanRequest
from exoserve.api.service import Service
from exoserve.api.settings import ServiceSettings
from exoserve.planning import least_pressure_coupled
from exoserve.stiffness.joint_space import is_stable
from tests.valid_requests import Space, check_plan

_BODY = {
    "arm": "right",
    "frame": "robot",
    "q": [0.0, 0.045636, 0.0, -0.08406571744602798],
    "target": {
        "kind": "band",
        "anchor": [0.0, -2.2941279005521342, -0.652594424887334],
        "stiffness": 3.182005,
        "rest_length": 0.528180905603815,
    },
    "objective": "smooth",
    "stiffness_model": "full",
    "hand_force": [2.2250738585072014e-308, 22.12397138139974, -14.096551336083795],
    "previous": {
        "pressure_a": [474.1249740944971, 393.5445172698508, 124.53070118841293, 170.01856548794098]
    },
    "pressure_weight": 0.0017265517121051494,
}

# The least-pressure problem that plan met (its fallback's): w has exact zeros at joints 0 and 2,
# and H couples them to joints 1 and 3 by subnormal entries only.
_H = [
    [-5.349302614481166, -1.35512701785876e-309, -4.412441590072431, 1.064813486392933e-309],
    [-1.35512701785876e-309, -4.2935620080578385, 0.0, 3.5613198624785345],
    [-4.412441590072431, 0.0, -4.116276973114304, 6.9127910350648e-310],
    [1.064813486392933e-309, 3.5613198624785345, 6.9127910350648e-310, -3.5613198624785345],
]
_PROBLEM = {
    "beta": [30.60181983093164, 28.95973121197582, 21.60551681484485, 18.132655776976723],
    "w": [0.0, 0.652594424887334, 0.0, -0.3668921913664036],
    "h": _H,
    "b": 0.3142672623078845,
    "lo": [7.418565962375945, 19.57295953412355, 5.792501554841239, 6.983804181009583],
    "hi": [22.217539014692093, 19.57295953412355, 34.15455363119481, 51.478872087691954],
}


def test_the_subnormal_coupling_plan_has_finite_pressures_and_a_true_status():
    """The bench body that answered NaN pressures now plans (check_plan: every number finite,
    the status's promise kept), and the same again to the bit."""
    service = Service(ServiceSettings(plan_deadline_ms=60_000))
    req = PlanRequest.model_validate(json.loads(json.dumps(_BODY)))
    answer, _ = service.plan(req)
    check_plan(Space(service), req, answer)
    pressures = list(answer["pressure_a"]) + list(answer["pressure_b"])
    assert all(map(math.isfinite, pressures)), pressures
    assert all(map(math.isfinite, answer["joint_stiffness"]))
    again, _ = service.plan(req)
    assert list(again["pressure_a"]) == list(answer["pressure_a"])
    assert list(again["pressure_b"]) == list(answer["pressure_b"])


def test_least_pressure_never_converges_on_a_nan_plan():
    """On that problem the active set's candidate whose denominator is rounding is no candidate:
    the answer is finite and, where it says converged, a stable plan in the box on phi = b."""
    p = {k: np.array(v, float) if k != "b" else v for k, v in _PROBLEM.items()}
    for margin in (0.0, 0.2):
        sol = least_pressure_coupled.least_pressure(
            p["beta"], p["w"], p["h"], p["b"], lo=p["lo"], hi=p["hi"], margin=margin
        )
        assert np.all(np.isfinite(sol.d)), sol
        if sol.converged:
            assert np.all(sol.d >= p["lo"] * (1 - 1e-9)) and np.all(sol.d <= p["hi"] * (1 + 1e-9))
            assert is_stable(sol.d, p["h"], margin)


def test_a_nan_joint_stiffness_is_never_stable():
    """LAPACK's dpotrf factors a matrix with a NaN pivot without an error: is_stable says no."""
    h = np.array(_H)
    assert is_stable(np.array([20.0, 19.57, 20.0, 6.98]), h, 0.2)
    for d in ([math.nan, 19.57, 20.0, 6.98], [20.0, 19.57, math.nan, 6.98], [math.nan] * 4):
        assert not is_stable(np.array(d), h)
        assert not is_stable(np.array(d), h, 0.2)
    assert not is_stable(np.array([math.inf, 19.57, 20.0, 6.98]), h)
