"""Newton steps of the margin's reaching solve over random valid plans: what its budget cuts.

Run: python bench/bench_reaching_steps.py [--n 100000] [--kinds direction,band,band_rest]
                                          [--top 8] [--no-budget]
Plans bench/bench_plan_cpu.py's bodies (the same draws: ``bench_plan_cpu.py --replay
KIND:INDEX`` replays one) without a deadline, and records every call of
:func:`exoserve.planning.stability_margin.least_pressure_reaching` (the target planned on the
stability margin, where the margin binds): its Newton steps, CPU time and whether it converged.
Prints per kind: the number of solves, the steps' p50, p99, p99.9 and max, the CPU time's p50,
p99 and max [ms], how many solves took more than 100, 150, 200, 250 and 300 steps, and the
``--top`` solves with the most steps (index, steps, ms, converged). ``--no-budget`` lifts the
solve's budget (``stability_margin._BUDGET``) to count the steps each solve takes to converge;
with it the solves that reach the budget show as not converged, at the budget's count.
(Issue 28: the figures behind ``_BUDGET``, docs/performance.md.)
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000, help="bodies per kind")
    ap.add_argument("--kinds", default="direction,band,band_rest")
    ap.add_argument("--top", type=int, default=8, help="solves with the most steps printed per kind")
    ap.add_argument("--no-budget", action="store_true", help="lift the reaching solve's budget")
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))

    from bench.bench_plan_cpu import make_body
    from exoserve.api.schemas import PlanRequest
    from exoserve.api.service import Service
    from exoserve.api.settings import ServiceSettings
    from exoserve.errors import InputError
    from exoserve.planning import stability_margin
    from tests.valid_requests import Space

    if args.no_budget:
        stability_margin._BUDGET = 10**9
    print(f"the reaching solve's budget: {stability_margin._BUDGET} Newton steps")
    solve = stability_margin.least_pressure_reaching
    records: list[tuple[int, int, float, bool]] = []  # (index, steps, CPU ms, converged)
    index = [0]

    def recording(*a, **kw):
        c0 = time.thread_time_ns()
        got = solve(*a, **kw)
        records.append((index[0], got.iterations, (time.thread_time_ns() - c0) / 1e6, got.converged))
        return got

    stability_margin.least_pressure_reaching = recording  # direction.py calls it through the module
    service = Service(ServiceSettings(plan_deadline_ms=60_000))
    space = Space(service)
    for kind in args.kinds.split(","):
        records.clear()
        for i in range(args.n):
            index[0] = i
            try:
                service.plan(PlanRequest.model_validate(make_body(space, kind, i)))
            except InputError:
                pass  # (refused bodies: bench_plan_cpu.py counts them)
        if not records:
            print(f"{kind}: no reaching solve in {args.n} plans")
            continue
        steps = np.array([r[1] for r in records])
        ms = np.array([r[2] for r in records])
        p50, p99, p999 = np.percentile(steps, [50, 99, 99.9])
        print(
            f"{kind}: {len(records)} reaching solves in {args.n} plans; Newton steps p50 {p50:.0f} "
            f"p99 {p99:.0f} p99.9 {p999:.0f} max {steps.max()}; CPU p50 {np.percentile(ms, 50):.2f} "
            f"p99 {np.percentile(ms, 99):.2f} max {ms.max():.2f} ms"
        )
        print("  more than " + ", ".join(f"{k}: {int((steps > k).sum())}" for k in (100, 150, 200, 250, 300)))
        top = sorted(records, key=lambda r: -r[1])[: args.top]
        print(
            "  most steps (index, steps, ms, converged): "
            + ", ".join(f"{kind}:{i} {s} {t:.1f} {c}" for i, s, t, c in top)
        )


if __name__ == "__main__":
    main()
