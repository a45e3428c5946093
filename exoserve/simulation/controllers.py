r"""Controllers in the loop: the service's planner at a frame rate on the sensed pose.

Each frame a controller gets the sensed joint angles q [rad] and velocities [rad/s] and returns
the bundles' commanded pressures (pa, pb) [kPa]:

* :class:`Held`: the start posture's plan, held (the paper's natural stiffness alone);
* :class:`Replan`: re-planned every frame at the reference posture of the sensed hand position;
* :class:`Predict`: re-planned every frame for where the hand will be when the air arrives:
  :math:`X + \dot X\,h` with the horizon h a fraction (``[controller] predict_lookahead``) of the
  valve time constant + sensor delay + half a frame.

The plans are :class:`exoserve.planning.planner.Planner`'s (the service's), band target with its
pull in the torque command. The reference posture (:mod:`exoserve.simulation.posture`) keeps the
redundant joint near the start posture; planning at the sensed q would let it drift.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from exoserve.planning.planner import Planner
from exoserve.planning.plans import PlanResult, Previous
from exoserve.planning.rate_limit import RateLimit
from exoserve.planning.targets import BandTarget
from exoserve.simulation.posture import ReferencePosture

CONTROLLERS = ("held", "replan", "predict")


class Controller(ABC):
    """The planner on a band from a start posture [rad]; ``objective`` as the planner's."""

    name = "controller"

    rate_limit: tuple[float, float] | None = None  # (frame [s], the valves' rate [kPa/s])

    def __init__(self, planner: Planner, target: BandTarget, start: np.ndarray, objective: str) -> None:
        self.planner = planner
        self.target = target
        self.start = np.asarray(start, float)
        self.objective = objective
        self.posture = ReferencePosture(planner.arm, self.start)
        self.first = self.planner.plan(self.start, self.target, objective=self.objective)
        self.reset()

    def reset(self) -> None:
        """Back to the start posture's plan (a run starts here: runs do not depend on earlier ones)."""
        self.q_ref = self.start.copy()
        self.statuses: dict[str, int] = {self.first.status: 1}
        self.last = self.first

    def _plan(self, q: np.ndarray) -> PlanResult:
        last = Previous(self.last.pressure_a, self.last.pressure_b)
        previous = last if self.objective == "smooth" else None
        limit = None if self.rate_limit is None else RateLimit(last, *self.rate_limit)
        res = self.planner.plan(q, self.target, objective=self.objective, previous=previous, rate_limit=limit)
        self.statuses[res.status] = self.statuses.get(res.status, 0) + 1
        self.last = res
        return res

    def initial(self) -> tuple[np.ndarray, np.ndarray]:
        """The start posture's plan (pa, pb) [kPa]: the valves' state at the start."""
        return self.first.pressure_a, self.first.pressure_b

    @abstractmethod
    def command(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(pa, pb) [kPa] from the sensed angles q [rad] and velocities v [rad/s]."""

    def _at(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The plan at the reference posture of hand position x [m]."""
        self.q_ref, _ = self.posture.solve(x, self.q_ref)
        res = self._plan(self.q_ref)
        return res.pressure_a, res.pressure_b


class Held(Controller):
    """The start posture's pressures, held."""

    name = "held"

    def command(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.initial()


class Replan(Controller):
    """Re-planned every frame at the sensed hand position's reference posture."""

    name = "replan"

    def command(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self._at(self.planner.arm.chain.position(q))


class Predict(Controller):
    """Re-planned every frame for the hand position ``horizon`` [s] ahead (X + J v horizon)."""

    name = "predict"
    horizon = 0.0

    def command(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        kin = self.planner.arm.chain.kinematics(q)
        return self._at(kin.position + kin.jacobian @ v * self.horizon)


def make_controller(
    name: str,
    planner: Planner,
    target: BandTarget,
    start: np.ndarray,
    horizon: float = 0.0,
    objective: str = "min_pressure",
    rate_limit: tuple[float, float] | None = None,
) -> Controller:
    """A controller by name (:data:`CONTROLLERS`); ``horizon`` [s] is ``predict``'s look-ahead;
    ``rate_limit`` (frame [s], the valves' rate [kPa/s]): each plan capped at what the valves can
    make by the next frame from the last command (status ``rate_limited`` where that binds)."""
    kinds: dict[str, type[Held] | type[Replan] | type[Predict]] = {
        "held": Held,
        "replan": Replan,
        "predict": Predict,
    }
    if name not in kinds:
        raise ValueError(f"controller must be one of {list(CONTROLLERS)}, got {name!r}")
    ctl = kinds[name](planner, target, start, objective)
    if isinstance(ctl, Predict):
        ctl.horizon = float(horizon)
    ctl.rate_limit = rate_limit
    return ctl
