"""The closed-loop simulation on two trees, alternated run by run: CPU per 10 s simulated.

Run: python bench/bench_simulate_pair.py BEFORE_TREE AFTER_TREE [--runs N]

On a shared machine the load moves between one bench and the next, so before/after figures
from two runs of ``bench_simulate.py`` differ by more than a change's effect. This starts one
worker process per tree (each imports that tree's ``exoserve``) and asks them for one run at a
time, in turn (the order swapped every run), so both trees see the same load. Each run is the
packaged default scene for 10 s of simulated time (``bench_simulate.ten_seconds``); its figure
is the worker's thread CPU time [s] per 10 s simulated. Prints, per controller (``held`` also by
the plain NumPy ``rk4_step``, the reference row that no change to the loop moves: where it
disagrees between the trees, the host's speed moved), the median and the fastest of each tree
and their ratios (after / before).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

BENCH = Path(__file__).resolve().parent
ROWS = (("held", True), ("held", False), ("replan", False), ("predict", False), ("render", False))


def worker(tree: str) -> None:
    """Answer lines ``<controller> <plain 0/1>`` on standard input with the run's CPU [s] per
    10 s simulated, one line each; ``ready`` first (once ``exoserve`` is the tree's own)."""
    root = Path(tree).resolve()
    sys.path.insert(0, str(root))
    sys.path.insert(0, str(BENCH))
    from bench_simulate import SIMULATED, ten_seconds

    import exoserve
    from exoserve.simulation.run import Simulator

    if not Path(exoserve.__file__).resolve().is_relative_to(root):
        raise SystemExit(f"{tree}: exoserve imports from {exoserve.__file__} (an editable install?)")

    sim = Simulator()
    sc = ten_seconds(sim)
    print("ready", flush=True)
    for line in sys.stdin:
        name, plain = line.split()
        ctl = sim.controller(name, sc)
        c0 = time.thread_time()
        trace = sim.run(sc, ctl, plain=plain == "1")
        print((time.thread_time() - c0) * SIMULATED / trace.t[-1], flush=True)


def main() -> None:
    if sys.argv[1:2] == ["--worker"]:
        worker(sys.argv[2])
        return
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", help="the tree to compare against (its root folder)")
    parser.add_argument("after", help="the tree compared (its root folder)")
    parser.add_argument("--runs", type=int, default=5, help="runs per tree and row (default 5)")
    args = parser.parse_args()
    procs = [
        subprocess.Popen(
            [sys.executable, __file__, "--worker", tree],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        for tree in (args.before, args.after)
    ]
    for p in procs:
        assert p.stdin is not None and p.stdout is not None
        if p.stdout.readline().strip() != "ready":
            raise SystemExit("a worker did not start (see its error above)")
    print(
        f"CPU per 10 s simulated [s], {args.runs} runs per tree alternated, load average "
        f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores: median (fastest)"
    )
    for name, plain in ROWS:
        times: list[list[float]] = [[], []]
        for r in range(args.runs):
            for i in (0, 1) if r % 2 == 0 else (1, 0):
                stdin, stdout = procs[i].stdin, procs[i].stdout
                assert stdin is not None and stdout is not None
                stdin.write(f"{name} {int(plain)}\n")
                stdin.flush()
                times[i].append(float(stdout.readline()))
        a, b = np.array(times[0]), np.array(times[1])
        label = name + (" (plain NumPy rk4_step)" if plain else "")
        print(
            f"  {label:<29} before {np.median(a):6.3f} ({a.min():6.3f})   after {np.median(b):6.3f} "
            f"({b.min():6.3f})   ratio {np.median(b) / np.median(a):5.3f} ({b.min() / a.min():5.3f})",
            flush=True,
        )
    for p in procs:
        assert p.stdin is not None
        p.stdin.close()
        p.wait()


if __name__ == "__main__":
    main()
