"""The planner's C kernels against their Python reference, in one process, on the same plans.

Run: python bench/bench_native.py [--n 20000] [--kinds direction,band,...] [--cpu 1]

Each body of bench/bench_plan_cpu.py's draws (the same generator and indices, so
``bench_plan_cpu.py --replay KIND:INDEX`` replays one) is planned twice by one ``Service``:
with the compiled kernels (``_NATIVE`` True in ``least_change``, ``stability_margin``,
``barrier``, ``kkt_polish`` and ``matrix``: least change's Newton method, its convex solve and
``soften_set``, the reaching barrier's centring and predictor, the softest plan's search along
the curves of a double least eigenvalue, the bounds barrier's centring, the KKT finish's Newton
loop, the matrix fit's Gauss-Newton loop) and with the Python methods they replace (all False),
in an order that alternates from body to body. The
one-entry cache of the softest plan with the margin (``stability_margin._SOFTEST``) is emptied
before each plan, so neither run reuses the other's search. CPU time of this thread
(``time.thread_time_ns``), no deadline.

Prints per kind, for each of the two and their ratio (Python / compiled): CPU ms p50, p99,
p99.99 and max, for all plans and for the smooth plans from 0 kPa; and how many answers
differ (status, message or any pressure, to the bit: the kernels compute the Python methods'
floats, so it must be 0).
"""

from __future__ import annotations

import argparse
import gc
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from bench_plan_cpu import KINDS, _zero_previous, host_reference, make_body  # noqa: E402


def _q(ms: np.ndarray) -> list[float]:
    """p50, p99, p99.99 and max [ms] (NaN where there is none)."""
    if ms.size == 0:
        return [float("nan")] * 4
    return [*(float(np.percentile(ms, q)) for q in (50, 99, 99.99)), float(ms.max())]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=20_000, help="bodies per kind")
    ap.add_argument("--kinds", default=",".join(KINDS))
    ap.add_argument("--cpu", type=int, default=None, help="pin to this core")
    args = ap.parse_args()
    if args.cpu is not None:
        os.sched_setaffinity(0, {args.cpu})

    from exoserve.api.schemas import PlanRequest
    from exoserve.api.service import Service
    from exoserve.api.settings import ServiceSettings
    from exoserve.errors import InputError
    from exoserve.planning import barrier, kkt_polish, least_change, matrix, stability_margin
    from tests.valid_requests import Space

    modules = (least_change, stability_margin, barrier, kkt_polish, matrix)
    if any(m._native is None for m in modules) or stability_margin._curves is None:
        sys.exit("bench_native: the C modules are not built (scripts/setup-venv)")
    service = Service(ServiceSettings(plan_deadline_ms=60_000))
    space = Space(service)

    def plan(req, native: bool):
        for module in modules:
            module._NATIVE = native
        stability_margin._SOFTEST[0] = None
        c0 = time.thread_time_ns()
        answer, _ = service.plan(req)
        return (time.thread_time_ns() - c0) / 1e6, answer

    kinds = args.kinds.split(",")
    for kind in kinds:  # warm-up
        for i in range(20):
            try:
                req = PlanRequest.model_validate(make_body(space, kind, 10**9 + i))
                plan(req, True)
                plan(req, False)
            except InputError:
                pass
    gc.collect()
    gc.freeze()
    for kind in kinds:
        native_ms, python_ms, zero, differ = [], [], [], 0
        for i in range(args.n):
            body = make_body(space, kind, i)
            req = PlanRequest.model_validate(body)
            order = (True, False) if i % 2 == 0 else (False, True)
            got = {}
            try:
                for native in order:
                    got[native] = plan(req, native)
            except InputError:
                continue
            native_ms.append(got[True][0])
            python_ms.append(got[False][0])
            zero.append(body["objective"] == "smooth" and _zero_previous(body))
            a, b = got[True][1], got[False][1]
            same = a["status"] == b["status"] and a["message"] == b["message"]
            for k in ("pressure_a", "pressure_b"):
                same = same and [float(x).hex() for x in a[k]] == [float(x).hex() for x in b[k]]
            differ += not same
        nat, py, z = np.array(native_ms), np.array(python_ms), np.array(zero)
        ref = host_reference()
        print(f"\n{kind}: {nat.size} plans; host reference {ref:.2f} ms; answers that differ: {differ}")
        for label, mask in (("all", np.ones(nat.size, bool)), ("smooth from 0 kPa", z)):
            qn, qp = _q(nat[mask]), _q(py[mask])
            print(f"  {label} (n={int(mask.sum())}): p50 / p99 / p99.99 / max [ms CPU]")
            print("    compiled " + " / ".join(f"{x:.3f}" for x in qn))
            print("    Python   " + " / ".join(f"{x:.3f}" for x in qp))
            print("    ratio    " + " / ".join(f"{p / n:.2f}" for n, p in zip(qn, qp, strict=True)))


if __name__ == "__main__":
    main()
