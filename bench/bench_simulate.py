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
* the per-step pieces: the loop's whole scalar RK4 step (exoserve.simulation.stepper: begin +
  finish, four stages) and its valves' step on floats, then the NumPy pieces (ABA, the hand's
  kinematics, the muscle torque, the valves); per frame: one plan, and one step of the render
  controller's session (exoserve.planning.render: the reference posture, the feedforward, the
  plan and the valve lead; its state copied each call, as a frame sees it mid-run).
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

from exoserve.planning.render import copy_state  # noqa: E402
from exoserve.simulation.run import Simulator  # noqa: E402
from exoserve.simulation.scenario import load_scene_file, scenarios, with_changes  # noqa: E402
from exoserve.simulation.stepper import ScalarRk4, valve_stepper  # noqa: E402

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
    rk4 = ScalarRk4(dyn, sim.dt, sim.user.stiffness, sim.user.damping)
    ql, vl, pl = q.tolist(), [0.1] * h, p.tolist()
    xl, zero = dyn.hand(q)[0].tolist(), [0.0] * 3

    def scalar_step():
        rk4.begin(ql, vl, (xl, xl, zero, zero), False)
        return rk4.finish(pl)

    valve_step, pl_cmd = valve_stepper(sim.valves, sim.dt), (p + 10.0).tolist()
    print("  " + row("scalar RK4 step (begin + finish)", sample(scalar_step, 20_000)))
    print("  " + row("valves on floats", sample(lambda: valve_step(pl, pl_cmd), 20_000)))
    print("  " + row("ABA", sample(lambda: dyn.acceleration(q, v, tau), 20_000)))
    print("  " + row("hand position and Jacobian", sample(lambda: dyn.hand(q), 20_000)))
    print("  " + row("muscle torque", sample(lambda: dyn.muscle_torque(q, pa, pb), 20_000)))
    print("  " + row("valves", sample(lambda: sim.valves.step(p, p + 10.0, sim.dt), 20_000)))
    target = sc.band.target()
    print("Per frame (us):")
    print("  " + row("one plan (band, its pull)", sample(lambda: sim.planner.plan(q, target), 2_000)))
    render = sim.controller("render", sc)
    trace = sim.run(sc, render)
    mid = trace.t.size // 2
    # the wearer's hand sensed with the pose, as the run gives a tracked intent
    frame = render.frame_input(trace.q[mid], float(trace.t[mid]), 0.0, wearer_hand=trace.x_user[mid])
    state = copy_state(render.state)
    state.t_last = frame.t - 1.0 / sim.frame_rate

    def render_step():
        return render.session.step(copy_state(state), target, frame, objective=render.objective)

    print("  " + row("render session step (its state copied)", sample(render_step, 2_000)))


if __name__ == "__main__":
    main()
