"""Per-point cost of the natural-stiffness planner for a band target, against SLSQP.

Run: python bench/bench_planner.py  (one process: the planner and the SciPy SLSQP
pressure-space baseline on the same points; medians, p99, ratio, accuracy; and a 1000-point
trajectory with each objective).
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))
from timing import row, sample, summary  # noqa: E402

from exoserve.planning.planner import Planner, TrajectoryPoint  # noqa: E402
from exoserve.planning.targets import BandTarget  # noqa: E402
from exoserve.stiffness.exoskeleton import Exoskeleton  # noqa: E402
from tests.oracles import reachable_range, slsqp_pressure_space, unit  # noqa: E402

ANCHOR = np.array([0.35, -0.25, -0.75])


def scene(arm, rng, n):
    """n reachable band targets on random poses (stiffness at the geometric mean of the range)."""
    out = []
    while len(out) < n:
        q = rng.uniform(arm.joints.qmin + 0.05, arm.joints.qmax - 0.05)
        q[2] = max(q[2], 0.2)
        x = arm.kinematics(q).position
        c = unit(ANCHOR - x)
        k_min, k_max, tau = reachable_range(arm, q, c)
        if all(iv.feasible for iv in arm.joints.intervals(q, tau)) and k_max > 1.01 * k_min:
            out.append((q, c, math.sqrt(k_min * k_max)))
    return out


def main() -> None:
    arm = Exoskeleton.default().arm("right")
    # the SLSQP baseline plans the joints model (the paper's): compare like with like (the
    # full model's single points and trajectories: bench/bench_full_model.py)
    planner = Planner(arm, stiffness_model="joints")
    rng = np.random.default_rng(1)
    points = scene(arm, rng, 64)
    targets = [BandTarget(ANCHOR, k) for _, _, k in points]
    it = iter(range(10**9))

    def plan_one():
        i = next(it) & 63
        planner.plan(points[i][0], targets[i])

    ours = sample(plan_one, 20_000)

    total = lambda pa, pb: float(np.sum(pa) + np.sum(pb))  # noqa: E731
    errs_ours, errs_ref, worse = [], [], 0
    ref_times = []
    for (q, c, k), t in zip(points[:40], targets[:40], strict=True):
        t0 = time.perf_counter_ns()
        pa, pb, k_ref, f_ref = slsqp_pressure_space(arm, q, c, k, total, starts=(300.0,))
        ref_times.append((time.perf_counter_ns() - t0) / 1e3)
        res = planner.plan(q, t)
        st = arm.stiffness(q, res.pressure_a, res.pressure_b, stiffness_model="joints")
        errs_ours.append(abs(1.0 / (c @ st.cartesian_compliance @ c) - k) / k)
        errs_ref.append(abs(k_ref - k) / k)
        worse += total(res.pressure_a, res.pressure_b) > f_ref * (1 + 1e-9)
    ref = np.array(ref_times)

    print("exoserve planner benchmark: band target, min_pressure, right arm, joints model, one process")
    print(row("planner (closed form + forward model)", ours))
    print(row("baseline: SciPy SLSQP in pressure space", ref))
    print(f"speed-up (median): {summary(ref)['median_us'] / summary(ours)['median_us']:.0f}x")
    print(
        f"stiffness error along the band: planner max {max(errs_ours):.1e}, "
        f"SLSQP max {max(errs_ref):.1e} (relative)"
    )
    print(f"points where the planner used more total pressure than SLSQP: {worse} / {len(ref)}")

    # A continuous 1000-point path out along the paper's four gymnastics poses and back.
    poses = np.radians([(15, 10, 20, 0), (40, 15, 45, 10), (65, 20, 65, 20), (90, 25, 80, 30)])
    u = 3.0 * (0.5 - 0.5 * np.cos(2 * np.pi * np.linspace(0, 1, 1000)))
    seg = np.minimum(u.astype(int), 2)
    path = poses[seg] + (u - seg)[:, None] * (poses[seg + 1] - poses[seg])
    traj = [TrajectoryPoint(q, BandTarget(ANCHOR, 100.0)) for q in path]  # a target per point
    planner = Planner(arm)  # the default, full model
    for objective in ("min_pressure", "smooth"):
        times = []
        for _ in range(5):
            t0 = time.perf_counter()
            planner.plan_trajectory(traj, objective)
            times.append(time.perf_counter() - t0)
        print(
            f"1000-point trajectory (full model), {objective:<12}: median {np.median(times) * 1e3:7.1f} ms "
            f"(best {min(times) * 1e3:.1f} ms of 5)"
        )


if __name__ == "__main__":
    main()
