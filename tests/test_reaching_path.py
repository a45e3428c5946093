"""The reaching barrier's path (:func:`exoserve.planning.stability_margin.least_pressure_reaching`,
issue 28's CPU tail): t grows tenfold a centring (it grew fiftyfold), each centring starts from
a predictor along the central path, and the KKT finish is first tried at a gap bound of 1e-3
(it was 1e-2).

* The old path is the same code with the old constants (t x50, no predictor, the centring's old
  tolerance, the finish from 1e-2): against it the new path lands on the same plan or a cheaper
  one, never a costlier one.
* Two recorded bench bodies: direction:16205 (the old path's centrings ran into their 60-step
  cap) and band_rest:55348 (the old path's fiftyfold jump in t left the central path for a local
  optimum 6.7 kPa costlier)."""

from __future__ import annotations

import numpy as np
import pytest

from exoserve.planning import stability_margin as sm
from exoserve.planning.planner import Planner
from exoserve.stiffness.exoskeleton import Exoskeleton
from exoserve.stiffness.joint_space import compliance_only, is_stable
from tests.test_solver_starts import _assert_on_the_margin, _margin_problems

# (and no budget of Newton steps: the old path had none)
_OLD_PATH = {"_T_FACTOR": 50.0, "_PREDICT": False, "_CENTRED": 1e-14, "_FINISH_GAP": 1e-2, "_BUDGET": 10**9}


@pytest.fixture(scope="module")
def full():
    return Planner(Exoskeleton.default().arm("right"))


def test_the_new_path_lands_where_the_old_one_did_or_cheaper_in_far_fewer_steps(full, monkeypatch):
    """Random band plans where the margin binds: the same plan as the old path's (t x50, no
    predictor, the finish from 1e-2) or a cheaper one, never a costlier one; converged, on
    phi = b, with the margin, in the box; and about the old path's Newton steps in all (974 and
    953 here: these plans crawl little, ~32 steps each; over the 969 plans of the bench where
    the margin binds: 63,584 -> 53,275, and 10,571 -> 7,366 on the 75 that took over 100)."""
    problems = _margin_problems(full, 30, 41)
    assert len(problems) >= 20, len(problems)
    same = steps_old = steps_new = 0
    for beta, w, h, b, lo, hi, margin, soft, cheap in problems:
        kw = {"lo": lo, "hi": hi, "margin": margin, "soft": soft, "cheap": cheap}
        with monkeypatch.context() as m:
            for name, value in _OLD_PATH.items():
                m.setattr(sm, name, value)
            old = sm.least_pressure_reaching(beta, w, h, b, **kw)
        new = sm.least_pressure_reaching(beta, w, h, b, **kw)
        assert new.converged and old.converged
        assert float(beta @ new.d) <= float(beta @ old.d) * (1.0 + 1e-9)
        _assert_on_the_margin(new.d, h, w, b, lo, hi, margin)
        same += float(beta @ new.d) >= float(beta @ old.d) * (1.0 - 1e-9)
        steps_old += old.iterations
        steps_new += new.iterations
    assert same >= 0.9 * len(problems), (same, len(problems))
    assert steps_new < 1.1 * steps_old, (steps_new, steps_old)


# direction:16205 and band_rest:55348 of bench/bench_plan_cpu.py: the target planned on the margin
_CRAWL = {
    "beta": [30.60181983093164, 26.887458697058126, 16.56419227299704, 19.1152269218843],
    "w": [-0.23831999182780159, -0.12032565369314822, 0.3527050145250785, 0.09181058943827372],
    "h": [
        [7.9737606861456225, 2.832654930689033, -10.170339255676287, -3.928846206539312],
        [2.832654930689033, -10.254889688748062, 6.188338836672844, 5.582743521866827],
        [-10.170339255676287, 6.188338836672844, -5.293903519734012, -1.1463876227555392],
        [-3.928846206539312, 5.582743521866827, -1.1463876227555392, -2.925182851698046],
    ],
    "b": 0.3831422028454439,
    "lo": [3.5168400311089347, 19.059853698601884, 10.976278427264445, 12.222242155568292],
    "hi": [25.017684238875475, 44.360176492172826, 52.2817385451231, 52.45786385359092],
    "soft": [25.017684238875475, 33.3566478001437, 11.733442443050215, 25.282518336385227],
    "cheap": [5.46906854025372, 23.041255731329027, 28.43340918465253, 15.784536281927643],
}
_JUMPED = {
    "beta": [17.3622590575343, 17.67483065262471, 19.623243049369208, 17.415798356454488],
    "w": [-0.21804313673444178, -0.2983840607783995, 0.16717976447319685, 0.33005217567607337],
    "h": [
        [5.12418698704364, 2.7133674600869075, 1.9638987054711603, -4.97105071884604],
        [2.7133674600869075, -7.4203382778611005, -1.4081027014800127, 8.900587332669769],
        [1.9638987054711603, -1.4081027014800127, 4.265842005466538, 6.910560239730651e-16],
        [-4.97105071884604, 8.900587332669769, 6.910560239730651e-16, 4.265842005466538],
    ],
    "b": 0.7284902331314443,
    "lo": [6.535780351201227, 5.993963806812439, 8.47145679508854, 5.752170247401206],
    "hi": [64.61250823225625, 56.24412091186709, 46.914747685533094, 49.100551553573254],
    "soft": [64.61250823225625, 16.518529917683008, 46.914747685533094, 5.752170247444554],
    "cheap": [6.535780351201262, 18.683626586201843, 8.471456795088557, 8.433958631262215],
}


def _solve(case: dict, monkeypatch=None):
    beta, w, h, lo, hi, soft, cheap = (
        np.array(case[k]) for k in ("beta", "w", "h", "lo", "hi", "soft", "cheap")
    )
    kw = {"lo": lo, "hi": hi, "margin": 0.2, "soft": soft, "cheap": cheap}
    if monkeypatch is None:
        return sm.least_pressure_reaching(beta, w, h, case["b"], **kw)
    with monkeypatch.context() as m:
        for name, value in _OLD_PATH.items():
            m.setattr(sm, name, value)
        return sm.least_pressure_reaching(beta, w, h, case["b"], **kw)


def test_direction_16205_the_old_paths_capped_centrings_are_gone(monkeypatch):
    """The old path took 176 Newton steps, two of its centrings at the 60-step cap (full steps
    crawling along the margin's curved boundary); the new one lands on the same plan in 143."""
    old, new = _solve(_CRAWL, monkeypatch), _solve(_CRAWL)
    assert old.iterations >= 170  # (the old path's crawl is what is measured)
    assert new.converged and new.iterations < 0.85 * old.iterations, (new.iterations, old.iterations)
    np.testing.assert_allclose(new.d, old.d, rtol=1e-7)


def test_band_rest_55348_the_path_followed_closely_gives_the_cheaper_local_optimum(monkeypatch):
    """The old path's fiftyfold jump in t left the central path for a local optimum at beta.D
    1053.2 (287 Newton steps); the new one, in 121, lands at 1046.5: on phi = b with the
    margin, and SLSQP started at it finds nothing cheaper nearby (a local optimum)."""
    from scipy.optimize import minimize

    old, new = _solve(_JUMPED, monkeypatch), _solve(_JUMPED)
    beta, w, h, lo, hi = (np.array(_JUMPED[k]) for k in ("beta", "w", "h", "lo", "hi"))
    b = _JUMPED["b"]
    assert float(beta @ new.d) < float(beta @ old.d) - 5.0
    assert new.converged and new.iterations < old.iterations / 2
    assert is_stable(new.d, h, 0.2)
    assert compliance_only(new.d, h, w) == pytest.approx(b, rel=1e-9)
    cons = [
        {"type": "ineq", "fun": lambda d: w @ np.linalg.solve(h + np.diag(d), w) - b},
        {"type": "ineq", "fun": lambda d: np.linalg.eigvalsh(h + np.diag(d))[0] - 0.2},
    ]
    res = minimize(
        lambda d: beta @ d,
        new.d,
        jac=lambda d: beta,
        constraints=cons,
        bounds=list(zip(lo, hi, strict=True)),
        method="SLSQP",
        options={"ftol": 1e-14, "maxiter": 500},
    )
    assert res.success
    assert float(beta @ new.d) <= float(res.fun) * (1.0 + 1e-9)
