"""Shared fixtures: the real default exoskeleton, built once per test session."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from exoserve.exoskeleton import Exoskeleton
from exoserve.planner import Planner

ROOT = Path(__file__).resolve().parents[1]


def erd_robots_dir() -> Path:
    """example-robot-data's robots folder (its wheels ship files only, under cmeel.prefix)."""
    import site

    import cmeel  # noqa: F401  - present with every cmeel wheel

    for base in [*site.getsitepackages(), site.getusersitepackages()]:
        p = Path(base) / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
        if p.is_dir():
            return p
    raise FileNotFoundError("example-robot-data robots not found under cmeel.prefix")


@pytest.fixture(scope="session")
def exo() -> Exoskeleton:
    return Exoskeleton.default()


@pytest.fixture(scope="session", params=["right", "left"])
def arm(request, exo):
    return exo.arm(request.param)


@pytest.fixture(scope="session")
def right(exo):
    return exo.arm("right")


@pytest.fixture(scope="session")
def planner(right) -> Planner:
    return Planner(right)


def random_q(arm, rng: np.random.Generator, margin: float = 0.02) -> np.ndarray:
    """Random angles inside the actuation range [rad], ``margin`` from its ends, elbow bent."""
    lo = arm.joints.qmin + margin
    hi = arm.joints.qmax - margin
    q = rng.uniform(lo, hi)
    q[2] = max(q[2], math.radians(8.0))  # away from the stretched-arm singularity
    return q
