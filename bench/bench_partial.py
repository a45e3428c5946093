"""What a plan cut short answers: its step from the previous command and how often it sits at
supply pressure, over random valid requests of every kind (issue 28).

Run: python bench/bench_partial.py [N]   (N random valid plans per kind, default 10,000)

For each kind of tests/valid_requests.py, N bodies, each planned through the service's
``Service.plan`` with a deadline that has already passed (every solver stops at its first
deadline check, as under a tiny ``deadline_ms``: a check keeps 1 ms for the answer), once with a
previous command (both bundles; drawn where the body has none) and once without. Printed per
kind: how many answers were cut (timed_out) and, among them, the step from previous [kPa]
(median, p99, max over both bundles), how many have a bundle at the supply pressure (600 kPa)
with previous (and how many of those rose there from below) and without (and how many of those
have a joint that cannot hold its torque: pinned at the pressure limits), and the statuses of
the plans that were not cut (they ran no deadline check: closed forms, saturated targets). Then
the issue's reproducer's status at deadlines of 1, 2, 5, 10 and 20 ms (20 plans each), the cost
of one deadline check [ns] (median, p99) and of Service.plan_fallback [us] (median, p99, max).
Runs on any version of exoserve on the path (set PYTHONPATH to another checkout to compare).
"""

from __future__ import annotations

import collections
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.append(str(ROOT))  # after PYTHONPATH: another checkout's exoserve and tests win

from exoserve import deadline  # noqa: E402
from exoserve.api import schemas  # noqa: E402
from exoserve.api.service import Service, to_previous  # noqa: E402
from exoserve.api.settings import ServiceSettings  # noqa: E402
from exoserve.deadline import Deadline  # noqa: E402
from exoserve.errors import InputError  # noqa: E402
from tests.conftest import REPRO  # noqa: E402
from tests.valid_requests import KINDS, Space, draw_pressures, make_body  # noqa: E402


def passed() -> Deadline:
    d = Deadline(0.0)
    d.cancel()
    return d


def at_supply(res, p_max: float) -> bool:
    return bool(max(float(np.max(res.pressure_a)), float(np.max(res.pressure_b))) >= p_max - 1e-9)


def rose_to_supply(res, prev, p_max: float) -> bool:
    """A bundle at the supply pressure whose previous command was below it."""
    top = p_max - 1e-9
    a = (res.pressure_a >= top) & (prev.pressure_a < top)
    b = (res.pressure_b >= top) & (prev.pressure_b < top)
    return bool(a.any() or b.any())


def kind_figures(svc: Service, space: Space, kind: str, n: int) -> None:
    rng = np.random.default_rng(2028)
    steps: list[float] = []
    top_prev = top_none = cut_prev = cut_none = rose = top_clamped = 0
    other: collections.Counter[str] = collections.Counter()
    t0 = time.perf_counter()
    for i in range(n):
        body = make_body(space, kind, 100_000 + i)
        body.pop("deadline_ms", None)
        prev = dict(body.get("previous") or {"pressure_a": draw_pressures(rng, space)})
        prev.setdefault("pressure_b", draw_pressures(rng, space))
        with_prev = {**body, "previous": prev}
        without = {k: v for k, v in body.items() if k != "previous"}
        if without.get("objective") == "smooth" and kind != "smooth":
            without["objective"] = "min_pressure"  # smooth without previous is min_pressure
        try:
            req = schemas.PlanRequest.model_validate(with_prev)
            _, res = svc.plan(req, deadline=passed())
        except InputError:
            continue
        if res.status == "timed_out":
            cut_prev += 1
            p = to_previous(req.previous)
            assert p is not None and p.pressure_b is not None
            steps.append(
                max(
                    float(np.abs(res.pressure_a - p.pressure_a).max()),
                    float(np.abs(res.pressure_b - p.pressure_b).max()),
                )
            )
            top_prev += at_supply(res, space.p_max)
            rose += rose_to_supply(res, p, space.p_max)
        else:
            other[res.status] += 1
        try:
            _, res = svc.plan(schemas.PlanRequest.model_validate(without), deadline=passed())
        except InputError:
            continue
        if res.status == "timed_out":
            cut_none += 1
            top_none += at_supply(res, space.p_max)
            top_clamped += at_supply(res, space.p_max) and bool(res.infeasible_joints)
    s = np.array(steps) if steps else np.zeros(1)
    print(
        f"{kind:14s} cut {cut_prev:6d}/{n}  step from previous [kPa] median {np.median(s):7.2f} "
        f"p99 {np.percentile(s, 99):7.2f} max {s.max():7.2f}  at 600 kPa: with previous "
        f"{top_prev:5d} ({100.0 * top_prev / max(cut_prev, 1):4.1f} %; risen there {rose}), without "
        f"{top_none:5d}/{cut_none} ({100.0 * top_none / max(cut_none, 1):4.1f} %; with a joint that "
        f"cannot hold its torque {top_clamped})  not cut: {dict(other)}  "
        f"[{time.perf_counter() - t0:.0f} s]",
        flush=True,
    )


def repro_statuses(svc: Service) -> None:
    for ms in (1, 2, 5, 10, 20):
        seen: collections.Counter[str] = collections.Counter()
        for _ in range(20):
            req = schemas.PlanRequest.model_validate({**REPRO, "deadline_ms": ms})
            seen[svc.plan(req)[1].status] += 1
        print(f"reproducer at deadline_ms {ms:2d}: {dict(seen)}", flush=True)


def check_cost() -> None:
    """One deadline check inside a clock deadline [ns per check], 200 batches of 10,000."""
    per = []
    with deadline.within(Deadline(3600.0)):
        check = deadline.check
        for _ in range(200):
            t0 = time.perf_counter_ns()
            for _ in range(10_000):
                check()
            per.append((time.perf_counter_ns() - t0) / 10_000)
    print(f"deadline.check: median {np.median(per):.1f} ns, p99 {np.percentile(per, 99):.1f} ns")


def fallback_cost(svc: Service, space: Space, n: int = 2000) -> None:
    """Service.plan_fallback's wall time [us] (median, p99, max) on random valid bodies of each
    kind, with the body's previous where it has one (versions that have it)."""
    if not hasattr(svc, "plan_fallback"):
        print("Service.plan_fallback: not in this version")
        return
    for kind in KINDS:
        reqs = []
        for i in range(n):
            body = make_body(space, kind, 200_000 + i)
            body.pop("deadline_ms", None)
            reqs.append(schemas.PlanRequest.model_validate(body))
        wall, cpu = [], []
        for req in reqs:
            t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
            try:
                svc.plan_fallback(req, None, None)
            except InputError:
                continue
            cpu.append((time.thread_time_ns() - c0) / 1e3)
            wall.append((time.perf_counter_ns() - t0) / 1e3)
        w, c = np.array(wall), np.array(cpu)
        print(
            f"plan_fallback {kind:14s} CPU median {np.median(c):5.0f} us, p99 {np.percentile(c, 99):5.0f}, "
            f"max {c.max():5.0f}; wall median {np.median(w):5.0f} us, p99 {np.percentile(w, 99):6.0f}, "
            f"max {w.max():6.0f} ({w.size} plans)",
            flush=True,
        )


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 10_000
    import exoserve

    print(f"exoserve from {Path(exoserve.__file__).parent}, {n} plans per kind")
    svc = Service(ServiceSettings(access_log=False, plan_deadline_ms=60_000.0))
    space = Space(svc)
    check_cost()
    fallback_cost(svc, space)
    repro_statuses(svc)
    for kind in KINDS:
        kind_figures(svc, space, kind, n)


if __name__ == "__main__":
    main()
