"""Offline guidance of a long exercise in-process (issue 30: 1000 points <= 1 s is the aim).

Run: python bench/bench_guidance.py [--points N] [--repeats R] [--wearer PROFILE] [--cpu K] [--hand]

The gymnastics path (40, 15, 45, 10) deg <-> (65, 20, 65, 20) deg by minimum jerk, 2 s per leg,
repeated until N points at the controller's frame rate (90 Hz: 1000 points are 11.1 s), with
100 N/m along the path's chord; planned R times by exoserve.planning.guidance.Guide (the
feedforward and the valve lead on; every plan on its work budget). Prints the wall-clock and
the CPU time of the whole plan (median, p99, max over the repeats) and per point, the statuses
and the commands clipped at the supply range. ``--cpu K`` pins the process to core K. ``--hand``:
the path given as hand positions [m] instead, each plan then including their inverse
kinematics toward the path's first posture (exoserve.planning.hand_path).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.append(str(ROOT))

from exoserve.model.config import load_config  # noqa: E402
from exoserve.planning.guidance import Guide, GuidedPath, ValveModel, minimum_jerk  # noqa: E402
from exoserve.planning.hand_path import joints_of_hand_path  # noqa: E402
from exoserve.planning.planner import Planner  # noqa: E402
from exoserve.planning.posture import ReferencePosture  # noqa: E402
from exoserve.planning.targets import DirectionTarget  # noqa: E402
from exoserve.stiffness.exoskeleton import Exoskeleton  # noqa: E402
from exoserve.stiffness.inverse_dynamics import InverseDynamics  # noqa: E402


def path(n: int, rate: float, chord: np.ndarray) -> GuidedPath:
    a, b = np.radians([40.0, 15.0, 45.0, 10.0]), np.radians([65.0, 20.0, 65.0, 20.0])
    t = np.arange(n) / rate
    phase = np.mod(t, 4.0)  # out in 2 s, back in 2 s
    out, back = minimum_jerk(a, b, 2.0, phase), minimum_jerk(b, a, 2.0, phase - 2.0)
    first = (phase < 2.0)[:, None]
    q, qd, qdd = (np.where(first, o, r) for o, r in zip(out, back, strict=True))
    return GuidedPath(t, q, DirectionTarget(chord, 100.0), qd, qdd)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--wearer", default="male_75kg", help="a [wearer] profile, or none")
    ap.add_argument("--cpu", type=int, help="pin to this core")
    ap.add_argument("--hand", action="store_true", help="give the path as hand positions (IK included)")
    args = ap.parse_args()
    if args.cpu is not None:
        os.sched_setaffinity(0, {args.cpu})
    cfg = load_config()
    exo = Exoskeleton.with_wearer(cfg, args.wearer)
    arm = exo.arm("right")
    planner = Planner(arm, cfg.limits, cfg.planning, valves=cfg.valves, controller=cfg.controller)
    dyn = InverseDynamics(arm.dynamics, cfg.dynamics.joint_damping)
    valves = ValveModel(
        cfg.valves.time_constant, cfg.valves.max_rate, cfg.pressure.min_kpa, cfg.pressure.max_kpa
    )
    chord = arm.chain.position(np.radians([65.0, 20.0, 65.0, 20.0])) - arm.chain.position(
        np.radians([40.0, 15.0, 45.0, 10.0])
    )
    p = path(args.points, cfg.controller.frame_rate, chord / np.linalg.norm(chord))
    hands = np.array([arm.chain.position(q) for q in p.q])
    max_step = cfg.planning.guide_max_joint_step

    def plan_once():
        path_ = p
        if args.hand:
            q = joints_of_hand_path(ReferencePosture(arm, p.q[0]), hands, p.q[0], max_step)
            path_ = GuidedPath(p.t, q, p.targets[0])
        return Guide(planner, dyn, valves, path_).plan()

    plan_once()  # warm-up
    wall, cpu = [], []
    plan = None
    for _ in range(args.repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        plan = plan_once()
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    assert plan is not None
    for name, xs in (("wall", wall), ("cpu", cpu)):
        a = np.array(xs)
        print(
            f"{name}: {args.points} points median {np.median(a) * 1e3:.0f} ms, p99 "
            f"{np.percentile(a, 99) * 1e3:.0f} ms, max {a.max() * 1e3:.0f} ms "
            f"({np.median(a) / args.points * 1e6:.0f} us per point at the median)"
        )
    print(
        f"{'hand positions (IK included)' if args.hand else 'joint angles'}; wearer {args.wearer}; "
        f"statuses {plan.statuses}; commands clipped {plan.clipped}; "
        f"load {os.getloadavg()[0]:.1f}"
    )


if __name__ == "__main__":
    main()
