"""What a trajectory point of each kind costs to plan, against the work units of the budget.

Run: python bench/bench_costs.py [--points N]

For every target kind (direction, band, band along motion, matrix, min_stiffness with 3 and
16 directions), both objectives and both stiffness models, plans N points (default 60) as one
trajectory in this process, as the bulk process does (the planner's ``plan_trajectory``), on
random poses of the actuation range and on the gymnastics path. Prints the median time per
point [ms], the units the budget charges for that point (exoserve.api.service.point_cost) and
the time per unit [ms]: the budget (EXOSERVE_MAX_REQUEST_COST units) is meant to bound a
request's planning to about budget x 0.1 ms of one core, so every row should stay near or
below 0.1 ms per unit. The exception, printed apart: ``smooth`` on random poses, where each
point is far from the one before (a non-convex problem solved from every start of a fixed
list); the request's time limit stops those.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from exoserve.api import schemas  # noqa: E402
from exoserve.api.service import point_cost  # noqa: E402
from exoserve.experiments.gymnastics import load_scene  # noqa: E402
from exoserve.planning.planner import Planner, TrajectoryPoint  # noqa: E402
from exoserve.planning.targets import BandTarget, DirectionTarget, MatrixTarget, MinStiffnessTarget  # noqa: E402
from exoserve.stiffness.exoskeleton import Exoskeleton  # noqa: E402


def poses(arm, n: int, kind: str) -> np.ndarray:
    """n joint configurations [rad]: random in the actuation range, or the gymnastics path."""
    if kind == "random":
        rng = np.random.default_rng(7)
        js = arm.joints.stacked()
        q = js.qmin + 0.02 + (js.qmax - js.qmin - 0.04) * rng.random((n, 4))
        q[:, 2] = np.maximum(q[:, 2], np.radians(8.0))
        return q
    return load_scene().path(n)


def cases(anchor: np.ndarray):
    """(name, library target, the same target as the API's schema) per kind."""
    rng = np.random.default_rng(3)
    dirs16 = rng.normal(size=(16, 3))
    yield (
        "direction",
        DirectionTarget([0.3, -0.2, -0.9], 80.0),
        schemas.DirectionTarget(kind="direction", direction=[0.3, -0.2, -0.9], stiffness=80.0),
    )
    yield (
        "band",
        BandTarget(anchor, 80.0),
        schemas.BandTarget(kind="band", anchor=anchor.tolist(), stiffness=80.0),
    )
    yield (
        "band, along motion",
        BandTarget(anchor, 80.0, along="motion"),
        schemas.BandTarget(kind="band", anchor=anchor.tolist(), stiffness=80.0, along="motion"),
    )
    k = [[80.0, 5.0, 0.0], [5.0, 60.0, 0.0], [0.0, 0.0, 100.0]]
    yield "matrix", MatrixTarget(np.array(k)), schemas.MatrixTarget(kind="matrix", stiffness=k)
    for d in (np.eye(3), dirs16):
        yield (
            f"min_stiffness, {len(d)} directions",
            MinStiffnessTarget(d, [50.0] * len(d)),
            schemas.MinStiffnessTarget(
                kind="min_stiffness", directions=d.tolist(), stiffness=[50.0] * len(d)
            ),
        )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=60)
    args = ap.parse_args()
    arm = Exoskeleton.default().arm("right")
    anchor = np.array(load_scene().anchor)
    head = ("target", "objective", "model", "poses", "ms/point", "units", "ms/unit")
    print("{:34s} {:13s} {:7s} {:11s} {:>9s} {:>7s} {:>8s}".format(*head))
    worst = jumps = 0.0
    for name, target, schema in cases(anchor):
        for objective in ("min_pressure", "smooth"):
            if objective == "smooth" and getattr(target, "along", "force") == "motion":
                continue  # planned with min_pressure only
            units = point_cost(schema, objective)
            for model in ("full", "joints"):
                if objective == "smooth" and model == "joints" and name != "band":
                    continue  # as the others: the joints model's smooth costs less than the full one's
                planner = Planner(arm, stiffness_model=model)
                for pose_kind in ("random", "gymnastics"):
                    pts = [TrajectoryPoint(q, target) for q in poses(arm, args.points, pose_kind)]
                    planner.plan_trajectory(pts[:3], objective)  # warm
                    times = []
                    for _ in range(3):
                        t0 = time.perf_counter()
                        planner.plan_trajectory(pts, objective)
                        times.append((time.perf_counter() - t0) / len(pts) * 1e3)
                    ms = float(np.median(times))
                    if objective == "smooth" and pose_kind == "random":
                        jumps = max(jumps, ms / units)
                    else:
                        worst = max(worst, ms / units)
                    print(
                        f"{name:34s} {objective:13s} {model:7s} {pose_kind:11s} "
                        f"{ms:9.3f} {units:7g} {ms / units:8.4f}"
                    )
    print(f"\nworst ms per unit: {worst:.4f} (the budget assumes about 0.1)")
    print(
        f"smooth on random poses (every point a jump from the one before): up to {jumps:.2f} ms "
        "per unit; the request's time limit (EXOSERVE_MAX_REQUEST_SECONDS) stops those"
    )


if __name__ == "__main__":
    main()
