"""CPU time of one plan, per target kind, over many random valid plans with the slow corners.

Run: python bench/bench_plan_cpu.py [--n 100000] [--kinds direction,band,...] [--cpu 1]
                                    [--checkout PATH] [--slowest 5] [--replay KIND:INDEX]
A quick look: ``--n 2000``. The full run (100,000 plans of each of five kinds) takes 20-40
minutes per checkout on one quiet core (hours on a loaded one):
``nice python bench/bench_plan_cpu.py --cpu 1 > cpu.log``. ``--checkout PATH`` plans with
another checkout's ``exoserve`` (e.g. ``git worktree add /tmp/base <commit>``) on the same
bodies, for a before/after in one session.

What is timed: ``Service.plan`` (the target translated, the plan, its answer built) of a body
already validated by ``PlanRequest``, CPU time of this thread (``time.thread_time_ns``),
without a deadline (the service's ``plan_deadline_ms`` set to 60 s), so the figure is what a
plan costs, not where a deadline cut it. The long-lived objects are frozen out of the cyclic
collector's sight after a warm-up, as in a lane process.

Kinds: ``direction``, ``band``, ``band_rest`` (a band with ``rest_length``: its pull is a hand
load), ``min_stiffness`` (1-6 directions), ``matrix``. Each body is drawn from its own
generator, ``numpy.random.default_rng((SEED, kind, index))`` (with tests/valid_requests.py's
draws of q, directions, stiffnesses, forces, anchors and matrices), so ``--replay KIND:INDEX``
plans one again and prints its answer. In each kind: both objectives (half smooth), both
arms and frames, the full model three times in four, a hand force half the time (matrix: 60 %),
and for smooth the slow corners of the issue: ``previous`` all at 0 kPa (the Unity package's
old default) a third of the time, a far ``previous`` (each bundle at an end of the supply
range, or random) another third. Band poses where the stability margin binds come with the
band's pull and the hand forces at the limit (counted: the answers whose message says the
margin binds).

Prints per kind and objective: CPU time p50, p99, p99.99 and max [ms], the statuses, then the
smooth plans from 0 kPa alone; then the same with the ``--retime`` slowest plans (100) each
planned three times more and the least of its four times kept (:func:`_retimed`: the host's
interruptions only add to a plan's cost, and on a shared VM they land in the tail); then the
slowest cases (kind, index, CPU time after the re-timing, body) to replay.
Each kind also prints a host reference (:func:`host_reference`: a fixed workload with no
exoserve code, in CPU ms): two runs side by side, or two sessions, compare their plans' figures
only as far as their references agree (on this 2-core VM one core can run 5-15 % slower than
the other, and the host's speed moves from day to day).
"""

from __future__ import annotations

import argparse
import collections
import gc
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SEED = 28_005  # issue 28, item 5
KINDS = ("direction", "band", "band_rest", "min_stiffness", "matrix")


def _setup_path(checkout: str | None) -> None:
    """The exoserve to measure first on sys.path; this repository's tests (the draws) after."""
    sys.path.insert(0, str(ROOT))
    if checkout:
        sys.path.insert(0, str(Path(checkout).resolve()))


def make_body(space, kind: str, index: int) -> dict:
    """The ``index``-th body of ``kind`` (see the module docstring)."""
    from tests import valid_requests as vr

    rng = np.random.default_rng((SEED, KINDS.index(kind), index))
    arm = "right" if rng.random() < 0.5 else "left"
    frame = "robot" if rng.random() < 0.6 else "unity"
    q = vr.draw_q(rng, space, arm)
    if kind == "direction":
        target: dict = {
            "kind": "direction",
            "direction": vr.draw_vector(rng),
            "stiffness": vr.draw_stiffness(rng, space),
        }
    elif kind in ("band", "band_rest"):
        target = {
            "kind": "band",
            "anchor": vr.draw_anchor(rng, space, arm, q, frame),
            "stiffness": vr.draw_stiffness(rng, space),
        }
        if kind == "band_rest":
            length = float(np.linalg.norm(np.array(target["anchor"]) - space.hand(arm, q, frame)))
            v = rng.random()
            target["rest_length"] = 0.0 if v < 0.15 else float(rng.uniform(0.0, 1.2 * length))
            if rng.random() < 0.5:  # a pull within the force limit, mostly
                target["stiffness"] = float(round(10.0 ** float(rng.uniform(0.0, 3.0)), 6))
    elif kind == "min_stiffness":
        n = 1 + int(rng.random() * 6)
        target = {
            "kind": "min_stiffness",
            "directions": [vr.draw_vector(rng) for _ in range(n)],
            "stiffness": [vr.draw_stiffness(rng, space) for _ in range(n)],
        }
    else:
        target = {"kind": "matrix", "stiffness": vr.draw_matrix(rng, space, arm, q, frame)}
    smooth = rng.random() < 0.5
    body: dict = {
        "arm": arm,
        "frame": frame,
        "q": q,
        "target": target,
        "objective": "smooth" if smooth else "min_pressure",
        "stiffness_model": "full" if rng.random() < 0.75 else "joints",
    }
    if rng.random() < (0.6 if kind == "matrix" else 0.5):
        body["hand_force"] = vr.draw_force(rng, space)
    u = rng.random()
    if smooth or u < 0.2:
        if u < 1.0 / 3.0:  # the Unity package's old default: every bundle at 0 kPa
            zero = [0.0] * 4
            body["previous"] = {"pressure_a": zero, "pressure_b": list(zero)}
        elif u < 2.0 / 3.0:  # far: each bundle at an end of the supply range, or anywhere
            far = [
                [
                    (space.p_min if rng.random() < 0.5 else space.p_max)
                    if rng.random() < 0.5
                    else float(rng.uniform(space.p_min, space.p_max))
                    for _ in range(4)
                ]
                for _ in range(2)
            ]
            body["previous"] = {"pressure_a": far[0], "pressure_b": far[1]}
        else:
            prev: dict = {"pressure_a": vr.draw_pressures(rng, space)}
            if rng.random() < 0.75:
                prev["pressure_b"] = vr.draw_pressures(rng, space)
            body["previous"] = prev
    if smooth:
        w = rng.random()
        if w < 0.08:
            body["pressure_weight"] = 0.0
        elif w < 0.12:
            body["pressure_weight"] = space.max_rho
        elif w < 0.3:
            body["pressure_weight"] = float(10.0 ** rng.uniform(-3.0, math.log10(space.max_rho)))
    return body


def _zero_previous(body: dict) -> bool:
    prev = body.get("previous")
    return prev is not None and not any(prev["pressure_a"]) and not any(prev.get("pressure_b") or [1.0])


def _stats(ms: np.ndarray) -> str:
    if ms.size == 0:
        return "(none)"
    return (
        f"p50 {np.median(ms):7.3f}   p99 {np.percentile(ms, 99):7.2f}   "
        f"p99.99 {np.percentile(ms, 99.99):7.2f}   max {ms.max():7.2f} ms   (n={ms.size})"
    )


def host_reference(rounds: int = 5) -> float:
    """CPU ms of a fixed workload that uses no exoserve code (a thousand 4 x 4 NumPy solves
    and the same arithmetic in plain floats, the two kinds of work a plan does), the least of
    ``rounds``: where two runs' references differ, the host or the core moved, not the code."""
    rng = np.random.default_rng(0)
    a = rng.standard_normal((4, 4)) + 4.0 * np.eye(4)
    b = rng.standard_normal(4)
    rows = a.tolist()
    best = math.inf
    for _ in range(rounds):
        c0 = time.thread_time_ns()
        for _ in range(1000):
            np.linalg.solve(a, b)
            acc = 0.0
            for r in rows:
                for x in r:
                    acc += x * x / (1.0 + abs(x))
        best = min(best, (time.thread_time_ns() - c0) / 1e6)
    return best


def _retimed(ms: np.ndarray, args, kind: str, space, service, clock) -> np.ndarray:
    """ms [CPU ms] with its ``args.retime`` largest entries replaced by the least of four times:
    the first and three more plans of the same body, each with the softest-plan cache emptied
    (``stability_margin._SOFTEST``, where the checkout has it: a plan asks for that search twice,
    and a replay would find it there). A plan's CPU cost is its code's, and the host's
    interruptions only add to it: on this shared VM a burst of them puts a few hundred plans in
    a row 1.5-2 times over their cost, and the tail of 100,000 (p99.99 is the 10th largest) is
    where they land."""
    from exoserve.api.schemas import PlanRequest
    from exoserve.errors import InputError
    from exoserve.planning import stability_margin

    cache = getattr(stability_margin, "_SOFTEST", None)
    out = ms.copy()
    for k in np.argsort(ms)[::-1][: args.retime]:
        req = PlanRequest.model_validate(make_body(space, kind, int(k + args.start)))
        for _ in range(3):
            if cache is not None:
                cache[0] = None
            c0 = clock()
            try:
                service.plan(req)
            except InputError:
                pass
            out[k] = min(out[k], (clock() - c0) / 1e6)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=100_000, help="plans per kind")
    ap.add_argument("--kinds", default=",".join(KINDS))
    ap.add_argument("--cpu", type=int, default=None, help="pin to this core (os.sched_setaffinity)")
    ap.add_argument("--checkout", default=None, help="plan with this checkout's exoserve")
    ap.add_argument("--slowest", type=int, default=5, help="slowest cases printed per kind")
    ap.add_argument("--start", type=int, default=0, help="first index")
    ap.add_argument("--replay", default=None, help="KIND:INDEX: plan that body again, print it")
    ap.add_argument(
        "--retime",
        type=int,
        default=100,
        help="the slowest plans of each kind planned 3 times more (the least of the 4 times kept)",
    )
    args = ap.parse_args()
    _setup_path(args.checkout)
    if args.cpu is not None:
        os.sched_setaffinity(0, {args.cpu})

    import exoserve
    from exoserve.api.schemas import PlanRequest
    from exoserve.api.service import Service
    from exoserve.api.settings import ServiceSettings
    from exoserve.errors import InputError
    from tests.valid_requests import Space

    service = Service(ServiceSettings(plan_deadline_ms=60_000))
    space = Space(service)
    print(
        f"exoserve from {Path(exoserve.__file__).parent.parent}; pinned to {sorted(os.sched_getaffinity(0))}"
    )

    if args.replay:
        kind, index = args.replay.split(":")
        body = make_body(space, kind, int(index))
        print(json.dumps(body))
        req = PlanRequest.model_validate(body)
        for _ in range(3):
            c0 = time.thread_time_ns()
            answer, _ = service.plan(req)
            print(
                f"  {(time.thread_time_ns() - c0) / 1e6:.3f} ms CPU  {answer['status']}  {answer['message']}"
            )
        print(
            json.dumps({k: answer[k] for k in ("pressure_a", "pressure_b", "joint_stiffness")}, default=list)
        )
        return

    kinds = args.kinds.split(",")
    for kind in kinds:  # warm up: imports, caches
        for i in range(20):
            try:
                service.plan(PlanRequest.model_validate(make_body(space, kind, 10**9 + i)))
            except InputError:
                pass
    gc.collect()
    gc.freeze()
    clock = time.thread_time_ns
    results = {}
    t_all = time.perf_counter()
    for kind in kinds:
        cpu = np.zeros(args.n)
        objective, zero, status, margin = [], np.zeros(args.n, bool), collections.Counter(), 0
        refused = np.zeros(args.n, bool)
        chunk = 1000
        for c in range(args.start, args.start + args.n, chunk):
            idx = range(c, min(c + chunk, args.start + args.n))
            bodies = [make_body(space, kind, i) for i in idx]
            reqs = [PlanRequest.model_validate(b) for b in bodies]
            for i, body, req in zip(idx, bodies, reqs, strict=True):
                k = i - args.start
                objective.append(body["objective"])
                zero[k] = _zero_previous(body) and body["objective"] == "smooth"
                c0 = clock()
                try:
                    answer, _ = service.plan(req)
                except InputError:
                    cpu[k] = clock() - c0
                    refused[k] = True
                    status["refused (4xx)"] += 1
                    continue
                cpu[k] = clock() - c0
                status[f"{body['objective']}:{answer['status']}"] += 1
                margin += "stability margin binds" in answer["message"] or (
                    "stability margin" in answer["message"] and answer["status"] == "saturated_low"
                )
        ms = cpu / 1e6
        obj = np.array(objective)
        print(f"\n{kind}: {args.n} plans ({time.perf_counter() - t_all:.0f} s so far)")
        print(f"  host reference  {host_reference():.2f} ms (no exoserve code: compare it across runs)")
        print(f"  all             {_stats(ms)}")
        for o in ("min_pressure", "smooth"):
            print(f"  {o:<15} {_stats(ms[obj == o])}")
        print(f"  smooth from 0 kPa {_stats(ms[zero])}")
        print(f"  statuses: {dict(sorted(status.items()))}; the stability margin binds in {margin}")
        if args.retime:
            ms = _retimed(ms, args, kind, space, service, clock)
            print(f"  the slowest {args.retime} planned again (the least of 4 times each):")
            print(f"    all             {_stats(ms)}")
            print(f"    smooth from 0 kPa {_stats(ms[zero])}")
        slow = np.argsort(ms)[::-1][: args.slowest]
        print("  slowest (replay: --replay KIND:INDEX):")
        for k in slow:
            body = json.dumps(make_body(space, kind, int(k + args.start)))
            print(f"    {kind}:{k + args.start}  {ms[k]:.2f} ms  {body}")
        results[kind] = ms
    print(
        "\nSummary (CPU ms per plan"
        + (f"; the slowest {args.retime} re-timed as above):" if args.retime else "):")
    )
    for kind, ms in results.items():
        print(f"  {kind:<14} {_stats(ms)}")


if __name__ == "__main__":
    main()
