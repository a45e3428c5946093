"""The full stiffness model (muscles + gravity + load) against the joints-only model, in-process.

Run: python bench/bench_full_model.py

Prints, in one process (so the ratios compare like with like):
* one band point, ``min_pressure``: full vs joints (median, p99, ratio);
* the band with its pull: poses where the stability margin binds (the softest plan with the
  margin is searched for) against the others;
* 1000-point trajectories along the gymnastics path: ``min_pressure`` (full, joints) and
  ``smooth`` (full, with and without the total-pressure weight rho);
* the drift of chained ``smooth`` plans: mean total pressure and peak pressure rate against
  ``min_pressure`` along the same path.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from timing import row, sample, summary  # noqa: E402

from exoserve.experiments.gymnastics import load_scene  # noqa: E402
from exoserve.planning.planner import Planner, TrajectoryPoint  # noqa: E402
from exoserve.planning.targets import BandTarget  # noqa: E402
from exoserve.stiffness.exoskeleton import Exoskeleton  # noqa: E402


def gymnastics_path(n: int) -> tuple[np.ndarray, BandTarget]:
    """n joint configurations [rad] interpolating the gymnastics scene's four points, and its band."""
    scene = load_scene()
    return scene.path(n), BandTarget(np.array(scene.anchor), scene.band_stiffness)


def timed(fn, repeats: int = 5) -> float:
    """Median wall time of ``fn`` [ms] over ``repeats`` runs."""
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(out))


def main() -> None:
    arm = Exoskeleton.default().arm("right")
    full = Planner(arm)
    joints = Planner(arm, stiffness_model="joints")
    q_path, band = gymnastics_path(1000)

    print("One band point (min_pressure), 1000 poses of the gymnastics path, cycled:")
    it = iter(range(10**9))
    s_full = sample(lambda: full.plan(q_path[next(it) % 1000], band), 20_000)
    it = iter(range(10**9))
    s_joints = sample(lambda: joints.plan(q_path[next(it) % 1000], band), 20_000)
    print("  " + row("full model", s_full))
    print("  " + row("joints model (the paper's)", s_joints))
    ratio = summary(s_full)["median_us"] / summary(s_joints)["median_us"]
    print(f"  full / joints median ratio: {ratio:.2f}")

    print("\nThe band with its pull (rest length), 40 poses of the gymnastics path, cycled:")
    scene = load_scene()
    pulled = BandTarget(np.array(scene.anchor), scene.band_stiffness, scene.rest_length)
    q40 = scene.path(40)
    kinds: dict[str, list[np.ndarray]] = {}
    for q in q40:
        res = full.plan(q, pulled)
        margin_bound = res.status == "saturated_low" and "stability margin" in res.message
        kinds.setdefault("where the stability margin binds" if margin_bound else "elsewhere", []).append(q)
    for name, qs in sorted(kinds.items()):
        it = iter(range(10**9))
        s = sample(lambda qs=qs, it=it: full.plan(qs[next(it) % len(qs)], pulled), 400, warmup=20)
        print(f"  {row(f'{name} ({len(qs)} poses)', s)}")
        ratio = summary(s)["median_us"] / summary(s_full)["median_us"]
        print(f"    / one band point (above) median ratio: {ratio:.1f}")

    pts = [TrajectoryPoint(q, band) for q in q_path]
    print("\n1000-point trajectory along the gymnastics path (median of 5 runs):")
    print(f"  min_pressure, full      {timed(lambda: full.plan_trajectory(pts)):8.1f} ms")
    print(f"  min_pressure, joints    {timed(lambda: joints.plan_trajectory(pts)):8.1f} ms")
    for rho in (0.0, full.planning.smooth_pressure_weight):
        ms = timed(lambda rho=rho: full.plan_trajectory(pts, "smooth", pressure_weight=rho), 3)
        print(f"  smooth rho={rho:4g} kPa, full {ms:8.1f} ms")

    print("\nDrift along the path (full model; dt = one step):")
    base = full.plan_trajectory(pts)
    for name, plans in (
        ("min_pressure", base),
        ("smooth rho=0", full.plan_trajectory(pts, "smooth", pressure_weight=0.0)),
        (
            f"smooth rho={full.planning.smooth_pressure_weight:g}",
            full.plan_trajectory(pts, "smooth"),
        ),
    ):
        p = np.array([np.concatenate([r.pressure_a, r.pressure_b]) for r in plans])
        total = p.sum(axis=1)
        rate = np.abs(np.diff(p, axis=0)).max(axis=1)
        ok = sum(r.status == "ok" for r in plans)
        print(
            f"  {name:<14} mean total {total.mean():7.1f} kPa   peak rate {rate.max():6.1f} kPa/step   "
            f"p99 rate {np.percentile(rate, 99):6.1f} kPa/step   ok {ok}/{len(plans)}"
        )


if __name__ == "__main__":
    main()
