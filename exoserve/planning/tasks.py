"""The planner's table of tasks: one per target kind, each stating its own piece of the problem.

A task (:class:`Task`) checks its target's stiffness range, solves its problem in the joint
stiffnesses for an objective (:mod:`exoserve.planning.objectives`) and names the directions
its plan is measured along. :func:`task_for` looks a target's task up by its type.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from exoserve.errors import InputError
from exoserve.planning.context import PlanContext
from exoserve.planning.direction import DirectionTask
from exoserve.planning.matrix import MatrixTask
from exoserve.planning.min_stiffness import MinStiffnessTask
from exoserve.planning.objectives import PlanObjective
from exoserve.planning.problem import Point, Solution
from exoserve.planning.targets import BandTarget, DirectionTarget, MatrixTarget, MinStiffnessTarget, Target


class Task(Protocol):
    """One target kind's piece of the planning problem."""

    #: whether a plan stopped at its deadline must keep the stability margin
    keeps_margin_when_stopped: bool

    def check(self, ctx: PlanContext, target: Any) -> None:
        """Raise InvalidTarget where the target's stiffness [N/m] is out of the configured range."""

    def directions(self, p: Point, target: Any) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The unit directions a plan is measured along and their target stiffnesses [N/m]."""

    def solve(self, ctx: PlanContext, p: Point, target: Any, objective: PlanObjective) -> Solution:
        """The joint compliances [rad/(N m)] that meet the target, with a status."""


TASKS: dict[type, Task] = {
    DirectionTarget: DirectionTask(),
    BandTarget: DirectionTask(),
    MinStiffnessTarget: MinStiffnessTask(),
    MatrixTarget: MatrixTask(),
}


def task_for(target: Target) -> Task:
    """The task of ``target``'s kind.

    Raises:
        InputError: not a target of :mod:`exoserve.planning.targets`."""
    task = TASKS.get(type(target))
    if task is None:
        for kind in type(target).__mro__[1:]:  # a subclass of a target kind
            if kind in TASKS:
                return TASKS[kind]
        raise InputError(f"unknown target type {type(target).__name__}")
    return task


def check_target(ctx: PlanContext, target: Target) -> None:
    """Target stiffness within the configured range [N/m]."""
    task_for(target).check(ctx, target)
