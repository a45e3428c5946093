"""The full model's matrix match where Gauss-Newton crawls along the stability boundary (issue 28,
item 5): the geodesic acceleration and the rule that keeps an answer out of a singular Bc.

* :func:`~exoserve.planning.matrix._curvature` (the second derivative of Bc along a line of joint
  compliances) against central finite differences of Bc itself;
* replayed bench bodies (bench/bench_plan_cpu.py) whose match ran all 60 steps: closer matches
  than the round's start answered (its residuals are quoted), with the same status; matrix:10492,
  whose closer path runs into a Bc the answer would refuse as singular, is still answered;
* matrix:1606, whose path ended on such a Bc (refused after the plan), now answers the last
  regular iterate.
"""

from __future__ import annotations

import numpy as np
import pytest

from exoserve.api.schemas import PlanRequest
from exoserve.api.service import Service
from exoserve.api.settings import ServiceSettings
from exoserve.planning.matrix import _TRIU, _curvature, _curvature4, _curvature_loop
from exoserve.stiffness.compliance import cartesian_stiffness
from tests.bits import bits


def _bc(jac: np.ndarray, h: np.ndarray, s: np.ndarray) -> np.ndarray:
    return jac @ np.linalg.inv(h + np.diag(1.0 / s)) @ jac.T


def test_the_curvature_of_the_compliance_is_its_second_finite_difference():
    """Random couplings H (indefinite, as under load), joint stiffnesses D with H + D positive
    definite, Jacobians and directions: B_c'' along s + t v from the closed form equals the
    central second difference of B_c (steps of 1e-3 of |s| and half that, Richardson
    extrapolated), to 1e-6 of |B_c''| beside the differences' rounding."""
    rng = np.random.default_rng(28)
    for _ in range(200):
        jac = rng.normal(scale=0.3, size=(3, 4))
        a = rng.normal(size=(4, 4))
        h = 0.5 * (a + a.T) * rng.uniform(0.1, 20.0)
        d = rng.uniform(5.0, 80.0, size=4)
        lowest = float(np.linalg.eigvalsh(h + np.diag(d))[0])
        if lowest <= 0.0:
            d += 1.05 * (1e-3 - lowest) + rng.uniform(0.0, 5.0)  # near the boundary, some of them
        s = 1.0 / d
        v = rng.normal(size=4) * s
        w = np.linalg.inv(h + np.diag(d))
        got = np.array(_curvature((jac @ w).tolist(), w.tolist(), d.tolist(), v.tolist()))
        bc0 = _bc(jac, h, s)

        def second(e):
            return (_bc(jac, h, s + e * v) - 2.0 * bc0 + _bc(jac, h, s - e * v)) / (e * e)

        fd = (4.0 * second(5e-4) - second(1e-3)) / 3.0
        want = np.array([fd[i, j] for i, j in _TRIU])
        assert np.abs(got - want).max() <= 1e-6 * np.abs(want).max() + 1e-8 * np.abs(bc0).max()


def test_the_written_out_curvature_is_the_loops_to_the_bit():
    """_curvature4 (4 joints, what the fit calls) gives _curvature_loop's floats bit for bit, over
    twelve decades of stiffness and directions with zero and negative-zero components; and the
    loop at 3 and 5 joints is the second difference of Bc too (the same formula)."""
    rng = np.random.default_rng(2814)
    for _ in range(2000):
        g = (rng.normal(size=(3, 4)) * 10 ** rng.uniform(-6, 0, size=(3, 4))).tolist()
        a = rng.normal(size=(4, 4))
        w = (0.5 * (a + a.T) * 10 ** rng.uniform(-4, 2)).tolist()
        d = (10 ** rng.uniform(-1, 5, size=4)).tolist()
        v = rng.normal(size=4) * 10 ** rng.uniform(-8, -2)
        v[rng.random(4) < 0.2] = 0.0
        v[rng.random(4) < 0.1] = -0.0
        assert bits(_curvature4(g, w, d, v.tolist())) == bits(_curvature_loop(g, w, d, v.tolist()))
    for n in (3, 5):
        jac = rng.normal(scale=0.3, size=(3, n))
        a = rng.normal(size=(n, n))
        h = 0.5 * (a + a.T) * 5.0
        d = rng.uniform(5.0, 80.0, size=n)
        d += max(0.0, 1.0 - float(np.linalg.eigvalsh(h + np.diag(d))[0]))
        s, v = 1.0 / d, rng.normal(size=n) / d
        wi = np.linalg.inv(h + np.diag(d))
        got = np.array(_curvature((jac @ wi).tolist(), wi.tolist(), d.tolist(), v.tolist()))

        def second(e):
            return (_bc(jac, h, s + e * v) - 2.0 * _bc(jac, h, s) + _bc(jac, h, s - e * v)) / (e * e)

        fd = (4.0 * second(5e-4) - second(1e-3)) / 3.0
        want = np.array([fd[i, j] for i, j in _TRIU])
        assert np.abs(got - want).max() <= 1e-6 * np.abs(want).max() + 1e-8 * np.abs(_bc(jac, h, s)).max()


# bench/bench_plan_cpu.py's bodies (--replay matrix:N) and the residual the round's start
# (main 005ec79) answered them with, all 60 Gauss-Newton steps
_CRAWLED = {
    9846: (
        {
            "arm": "right",
            "frame": "unity",
            "q": [1.2173578252817316, 0.0, 1.2135658368466742, 0.7545218171741515],
            "target": {
                "kind": "matrix",
                "stiffness": [
                    [98245.39087473754, 424228.31351329957, -493055.1136079291],
                    [424228.31351329957, 1832898.8458132138, -2129853.76683371],
                    [-493055.1136079291, -2129853.76683371, 2475081.449282508],
                ],
            },
            "objective": "smooth",
            "stiffness_model": "full",
            "hand_force": [47.892559, -0.0, 1.998539],
            "previous": {
                "pressure_a": [288.7634831060689, 0.0, 0.0, 206.90546952758802],
                "pressure_b": [425.91644757940475, 366.89037883771726, 423.84144496997726, 600.0],
            },
        },
        0.967,
    ),
    10492: (
        {
            "arm": "right",
            "frame": "unity",
            "q": [0.0, 0.693801, 0.0, -0.04043553597752475],
            "target": {
                "kind": "matrix",
                "stiffness": [
                    [5235.139172, 2190.459405, -1599.930277],
                    [2190.459405, 937.849435, -660.524154],
                    [-1599.930277, -660.524154, 492.688023],
                ],
            },
            "objective": "smooth",
            "stiffness_model": "full",
            "hand_force": [-1.690631565105835, -9.512912470461568, 47.762489716890414],
            "previous": {
                "pressure_a": [254.50533586446522, 0.0, 36.67516618783995, 0.0],
                "pressure_b": [569.7692384976247, 600.0, 296.4919285145321, 0.0],
            },
        },
        0.941,
    ),
}


@pytest.mark.parametrize("index", sorted(_CRAWLED))
def test_a_match_that_crawled_along_the_stability_boundary_is_closer(index):
    """The replayed body is answered ``approximate`` as before, with a lower relative compliance
    error than the 60 plain Gauss-Newton steps reached, and a Cartesian stiffness."""
    body, before = _CRAWLED[index]
    service = Service(ServiceSettings(plan_deadline_ms=60_000))
    answer, _ = service.plan(PlanRequest.model_validate(body))
    assert answer["status"] == "approximate"
    assert answer["residual"] < before - 0.01
    assert answer["cartesian_stiffness"] is not None


# The joint stiffnesses [N m/rad] and residual the crawled bodies were answered with by the NumPy
# loop (before main 7bc615a), as float.hex. The plain-float loop took that path to the bit while
# its A^T A and A^T r were NumPy's BLAS products; since they are plain sums in order (the compiled
# fit's, issue 28), the answers may move by rounding: 10492 by 1e-11 of itself.
_BEFORE_THE_FLOATS = {
    9846: (
        ["0x1.971f11cdd104ep+5", "0x1.bff8487809592p+3", "0x1.95bb8464404f4p+2", "0x1.125fa745ca4dap+6"],
        "0x1.e32522c489258p-1",
    ),
    10492: (
        ["0x1.1dc957fb60106p+4", "0x1.97ab823a801fep+5", "0x1.9f96584403e09p+4", "0x1.756d963ebd5f4p+4"],
        "0x1.cbaede8a8c0d5p-1",
    ),
}


@pytest.mark.parametrize("index", sorted(_BEFORE_THE_FLOATS))
def test_the_plain_float_fit_stays_on_the_numpy_fits_path(index, monkeypatch):
    """A body that runs all 60 Gauss-Newton steps on the stability boundary, where a change at
    rounding level moves the answer: the fit in plain floats, compiled and in Python (the same
    bits), answers within 1e-9 (relative) of the very floats the NumPy loop answered."""
    from exoserve.planning import matrix

    joints, residual = _BEFORE_THE_FLOATS[index]
    service = Service(ServiceSettings(plan_deadline_ms=60_000))
    ends = []
    for native in (True, False):
        monkeypatch.setattr(matrix, "_NATIVE", native)
        answer, _ = service.plan(PlanRequest.model_validate(_CRAWLED[index][0]))
        ends.append(([x.hex() for x in answer["joint_stiffness"]], answer["residual"].hex()))
        np.testing.assert_allclose(answer["joint_stiffness"], [float.fromhex(x) for x in joints], rtol=1e-9)
        assert answer["residual"] == pytest.approx(float.fromhex(residual), rel=1e-9)
    assert ends[0] == ends[1]


def test_a_path_that_ends_on_a_singular_compliance_answers_its_last_regular_iterate():
    """matrix:1606 (the elbow at 1e-30 rad, not provably singular): its Gauss-Newton path ended
    where Bc fails cartesian_stiffness's singular test, and the plan was refused after it. Now the
    last iterate whose Bc passes is answered: ``approximate``, its Cartesian stiffness that of
    the returned compliance."""
    body = {
        "arm": "right",
        "frame": "robot",
        "q": [0.506946, 1.2765859072866659, 1e-30, 0.029507868433273132],
        "target": {"kind": "matrix", "stiffness": [[0.001, 0.0, 0.0], [0.0, 0.001, 0.0], [0.0, 0.0, 100.0]]},
        "objective": "smooth",
        "stiffness_model": "full",
        "hand_force": [-9.979316072975474, -10.340287984634069, -2.0330696587167343],
        "previous": {"pressure_a": [0.0] * 4, "pressure_b": [0.0] * 4},
    }
    service = Service(ServiceSettings(plan_deadline_ms=60_000))
    answer, _ = service.plan(PlanRequest.model_validate(body))
    assert answer["status"] == "approximate"
    kc = np.array(answer["cartesian_stiffness"])
    bc = np.array(answer["cartesian_compliance"])
    assert np.allclose(kc, cartesian_stiffness(bc), rtol=1e-9, atol=0.0)
