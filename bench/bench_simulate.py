"""The closed-loop simulation (exoserve.simulation), in-process.

Run: python bench/bench_simulate.py

Prints, in one process (so the ratios compare like with like):
* 10 s of simulated time at 1 kHz with the planner at 90 Hz (``replan``, ``predict``, and
  ``predict`` with plans capped at the valves' rate) against
  the same run with held pressures (the dynamics alone, the baseline): wall time per 10 s
  simulated (median and p99 of the repeats), the ratio to the baseline and the speed-up over
  real time (the aim: 10 s simulated in at most 1 s, 10x faster than real time);
* the per-step pieces: ABA, the hand's kinematics, the muscle torque, the valves, one plan.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from timing import row, sample  # noqa: E402

from exoserve.simulation.run import Simulator  # noqa: E402
from exoserve.simulation.scenario import load_scene_file, scenarios, with_changes  # noqa: E402

SIMULATED = 10.0  # s
REPEATS = 7


def ten_seconds(sim: Simulator):
    """The packaged scene at the speed whose run lasts about 10 s (stretch 0.2 m, out and back)."""
    scene = load_scene_file()
    leg = 0.5 * (SIMULATED - 2.0 * scene.pause)
    speed = scene.stretch / leg  # the ramps are short at this speed
    return scenarios(with_changes(scene, speeds=[speed]), sim.arm, sim.config, sim.user.stiffness)[0]


def runs(sim: Simulator, sc, name: str, rate_limited: bool = False) -> np.ndarray:
    """Wall time [s] per 10 s simulated, one per repeat."""
    out = []
    for _ in range(REPEATS):
        ctl = sim.controller(name, sc, rate_limited=rate_limited)
        t0 = time.perf_counter()
        trace = sim.run(sc, ctl)
        out.append((time.perf_counter() - t0) * SIMULATED / trace.t[-1])
    return np.array(out)


def main() -> None:
    sim = Simulator()
    sc = ten_seconds(sim)
    print(
        f"{sc.path.duration:.2f} s simulated at {1 / sim.dt:.0f} Hz, plans at {sim.frame_rate:g} Hz "
        f"(stretch {sc.path.stretch} m at {sc.path.speed:.4f} m/s); wall time per {SIMULATED:g} s simulated:"
    )
    base = runs(sim, sc, "held")
    for name, limited in (("held", False), ("replan", False), ("predict", False), ("predict", True)):
        t = base if name == "held" else runs(sim, sc, name, limited)
        name = name + (" (rate-limited plans)" if limited else "")
        print(
            f"  {name:<29} median {np.median(t):6.3f} s   p99 {np.percentile(t, 99):6.3f} s   "
            f"x{np.median(t) / np.median(base):5.2f} of held   {SIMULATED / np.median(t):5.1f}x real time"
        )
    dyn, h = sim.dynamics, sim.dynamics.h
    q, v = sc.start.copy(), np.zeros(h)
    pa, pb = sim.controller("held", sc).initial()
    tau = dyn.muscle_torque(q, pa, pb)
    p = np.concatenate([pa, pb])
    print("Per step (us):")
    print("  " + row("ABA", sample(lambda: dyn.acceleration(q, v, tau), 20_000)))
    print("  " + row("hand position and Jacobian", sample(lambda: dyn.hand(q), 20_000)))
    print("  " + row("muscle torque", sample(lambda: dyn.muscle_torque(q, pa, pb), 20_000)))
    print("  " + row("valves", sample(lambda: sim.valves.step(p, p + 10.0, sim.dt), 20_000)))
    target = sc.band.target()
    print("Per frame (us):")
    print("  " + row("one plan (band, its pull)", sample(lambda: sim.planner.plan(q, target), 2_000)))


if __name__ == "__main__":
    main()
