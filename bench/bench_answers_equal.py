"""Do two checkouts plan the same? Statuses and pressures of random valid plans, side by side.

Run: python bench/bench_answers_equal.py --checkout PATH [--n 5000] [--kinds direction,band]
                                         [--smooth-only]
Plans bench/bench_plan_cpu.py's bodies (the same draws, ``--replay KIND:INDEX`` replays one)
with this checkout's ``exoserve`` and with the one at PATH (e.g. ``git worktree add --detach
/tmp/base main``), each in its own process, without a deadline (60 s), and prints per kind:
how many answers have equal statuses, how many have pressures within ``--tolerance`` [kPa]
(1e-3), and every body that differs (index, objective, both statuses, the largest pressure
difference and both total pressures [kPa]), with a count of the min_pressure plans among them
that got cheaper or costlier (their objective), and of the matrix plans among them how many
match their target closer or farther (the relative compliance error, ``residual``). A change
that only makes a plan cheaper to compute must show 0 differences, or (a solver that now
reaches its optimum more exactly) none costlier (or, for matrix, none farther).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def dump(kinds: list[str], n: int, start: int, smooth_only: bool) -> None:
    """Print one JSON line per body: kind, index, status, pressures [kPa] (or the refusal)."""
    import exoserve
    from bench.bench_plan_cpu import make_body
    from exoserve.api.schemas import PlanRequest
    from exoserve.api.service import Service
    from exoserve.api.settings import ServiceSettings
    from exoserve.errors import ExoserveError
    from tests.valid_requests import Space

    print(f"exoserve from {Path(exoserve.__file__).parent.parent}", flush=True)
    service = Service(ServiceSettings(plan_deadline_ms=60_000))
    space = Space(service)
    for kind in kinds:
        for i in range(start, start + n):
            body = make_body(space, kind, i)
            if smooth_only and body["objective"] != "smooth":
                continue
            row: dict = {"kind": kind, "index": i, "objective": body["objective"]}
            try:
                answer, _ = service.plan(PlanRequest.model_validate(body))
                row.update(
                    status=answer["status"],
                    p=list(answer["pressure_a"]) + list(answer["pressure_b"]),
                    residual=answer.get("residual"),
                )
            except ExoserveError as exc:
                row.update(status=f"refused: {type(exc).__name__}", p=[])
            print(json.dumps(row), flush=True)


def run(checkout: Path, args: argparse.Namespace) -> dict:
    cmd = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--dump",
        "--n",
        str(args.n),
        "--start",
        str(args.start),
    ]
    cmd += ["--kinds", args.kinds] + (["--smooth-only"] if args.smooth_only else [])
    env = dict(os.environ, PYTHONPATH=f"{checkout}{os.pathsep}{ROOT}")
    out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout
    print(out.splitlines()[0] if out else "(no output)")  # which exoserve planned
    rows = (json.loads(line) for line in out.splitlines() if line.startswith("{"))
    return {(r["kind"], r["index"]): r for r in rows}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkout", help="the other checkout (the baseline)")
    ap.add_argument("--n", type=int, default=5000, help="bodies per kind")
    ap.add_argument("--start", type=int, default=0, help="first index")
    ap.add_argument("--kinds", default="direction,band,band_rest")
    ap.add_argument("--smooth-only", action="store_true", help="only the bodies with objective smooth")
    ap.add_argument("--tolerance", type=float, default=1e-3, help="[kPa]")
    ap.add_argument("--dump", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.dump:
        dump(args.kinds.split(","), args.n, args.start, args.smooth_only)
        return
    if not args.checkout:
        ap.error("--checkout PATH is needed")
    ours, theirs = run(ROOT, args), run(Path(args.checkout).resolve(), args)
    for kind in args.kinds.split(","):
        keys = sorted(k for k in ours if k[0] == kind)
        same_status = close = cheaper = dearer = closer = farther = 0
        for key in keys:
            a, b = ours[key], theirs[key]
            # a refusal has no pressures: one side refused and the other answered differ by inf
            same_shape = len(a["p"]) == len(b["p"])
            diff = (
                max((abs(x - y) for x, y in zip(a["p"], b["p"], strict=True)), default=0.0)
                if same_shape
                else math.inf
            )
            same_status += a["status"] == b["status"]
            close += a["status"] == b["status"] and diff <= args.tolerance
            if a["status"] != b["status"] or diff > args.tolerance:
                # min_pressure's objective: the total pressure [kPa]
                total_a, total_b = sum(a["p"]), sum(b["p"])
                if a["status"] == b["status"] and a["objective"] == "min_pressure":
                    cheaper += total_a < total_b
                    dearer += total_a > total_b
                # the matrix target's relative compliance error (unit-free), where both have one
                res_a, res_b = a.get("residual"), b.get("residual")
                match = ""
                if res_a is not None and res_b is not None:
                    closer += res_a < res_b
                    farther += res_a > res_b
                    rel = (res_a - res_b) / res_b
                    match = f", residual {res_b:.12g} -> {res_a:.12g} (relative {rel:+.1e})"
                print(
                    f"  differs {kind}:{key[1]} ({a['objective']})  {b['status']} -> {a['status']}  "
                    f"max |dp| {diff:.4g} kPa, total pressure {total_b:.4f} -> {total_a:.4f} kPa{match}"
                )
        print(
            f"{kind}: {len(keys)} bodies, statuses equal {same_status}, "
            f"pressures within {args.tolerance:g} kPa {close}; of the other min_pressure plans with "
            f"equal statuses, cheaper {cheaper}, costlier {dearer} (total pressure); of the differing "
            f"plans with a residual (matrix), closer {closer}, farther {farther}"
        )


if __name__ == "__main__":
    main()
