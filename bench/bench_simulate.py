"""The closed-loop simulation (exoserve.simulation), in-process: simulated seconds per second.

Run: python bench/bench_simulate.py [--repeats N]

Prints, in one process (so the ratios compare like with like), for 10 s of simulated time at
1 kHz on the packaged default scene (plans at 90 Hz where a controller plans):
* ``held`` (no plans: the dynamics, valves and user alone), by the loop's scalar RK4
  (exoserve.simulation.stepper, the runs' own) and by the plain NumPy ``rk4_step`` it replaced
  (``plain=True``, the reference it is tested against);
* ``replan``, ``predict`` and ``render`` (the loop with its plans);
each as wall and CPU time per 10 s simulated (median and p99 of the repeats) and as simulated
seconds per wall second (median; the aim: at least 10, i.e. 10 s simulated in at most 1 s),
with the load average (the machine is shared: judge the CPU time too);
* the per-step pieces: ABA, the hand's kinematics, the muscle torque, the valves, one plan.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from timing import row, sample  # noqa: E402

from exoserve.simulation.run import Simulator  # noqa: E402
from exoserve.simulation.scenario import load_scene_file, scenarios, with_changes  # noqa: E402

SIMULATED = 10.0  # s


def ten_seconds(sim: Simulator):
    """The packaged scene at the speed whose run lasts about 10 s (stretch 0.2 m, out and back)."""
    scene = load_scene_file()
    leg = 0.5 * (SIMULATED - 2.0 * scene.pause)
    speed = scene.stretch / leg  # the ramps are short at this speed
    return scenarios(with_changes(scene, speeds=[speed]), sim.arm, sim.config, sim.user.stiffness)[0]


def runs(sim: Simulator, sc, name: str, repeats: int, plain: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(wall, CPU) time [s] per 10 s simulated, one of each per repeat."""
    wall, cpu = [], []
    for _ in range(repeats):
        ctl = sim.controller(name, sc)
        t0, c0 = time.perf_counter(), time.process_time()
        trace = sim.run(sc, ctl, plain=plain)
        scale = SIMULATED / trace.t[-1]
        wall.append((time.perf_counter() - t0) * scale)
        cpu.append((time.process_time() - c0) * scale)
    return np.array(wall), np.array(cpu)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="runs per row (default 5)")
    repeats = parser.parse_args().repeats
    sim = Simulator()
    sc = ten_seconds(sim)
    print(
        f"{sc.path.duration:.2f} s simulated at {1 / sim.dt:.0f} Hz, plans at {sim.frame_rate:g} Hz "
        f"(stretch {sc.path.stretch} m at {sc.path.speed:.4f} m/s), {repeats} repeats, "
        f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; per {SIMULATED:g} s simulated:"
    )
    for name, plain in (
        ("held", True),
        ("held", False),
        ("replan", False),
        ("predict", False),
        ("render", False),
    ):
        wall, cpu = runs(sim, sc, name, repeats, plain)
        label = name + (" (plain NumPy rk4_step)" if plain else "")
        print(
            f"  {label:<29} wall median {np.median(wall):6.3f} s p99 {np.percentile(wall, 99):6.3f} s   "
            f"CPU median {np.median(cpu):6.3f} s p99 {np.percentile(cpu, 99):6.3f} s   "
            f"{SIMULATED / np.median(wall):5.1f} simulated s per wall s "
            f"({SIMULATED / np.median(cpu):5.1f} per CPU s)"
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
