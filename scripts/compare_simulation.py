"""Did a change move any simulation result beyond rounding? Dump the runs on each tree, compare.

Run from each tree's root (the same script; it uses only the simulation's public pieces):

    python scripts/compare_simulation.py dump /tmp/before.npz [--speed 0.3,1]   # the old commit
    python scripts/compare_simulation.py dump /tmp/after.npz  [--speed 0.3,1]   # the new one
    python scripts/compare_simulation.py compare /tmp/before.npz /tmp/after.npz [--pressure-tolerance 1e-9]

``dump`` runs what ``exoserve simulate --speed ...`` runs (every controller at each speed [m/s]
on the packaged scene, in process) and keeps, at full precision, each frame's plan (its
pressures [kPa] and status), every step's commanded and actual pressures [kPa] and joint angles
[rad], and each run's summary (every figure of ``summary.json``). ``compare`` prints the largest
difference of each and exits 1 where a status or any other non-numeric value differs, a run is
missing or has another length, or a plan's, a command's or an actual pressure differs by more
than the tolerance [kPa] (default 1e-9).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def dump(path: Path, speeds: list[float] | None) -> None:
    """Every controller's run at each speed [m/s] into ``path`` (.npz)."""
    from exoserve.simulation.controllers import CONTROLLERS
    from exoserve.simulation.run import Simulator
    from exoserve.simulation.scenario import load_scene_file, scenarios
    from exoserve.simulation.summary import summarize

    scene = load_scene_file()
    sim = Simulator(None, scene.arm)
    arrays: dict[str, np.ndarray] = {}
    summaries: dict[str, Any] = {}
    for sc in scenarios(scene, sim.arm, sim.config, sim.user.stiffness, speeds):
        for name in CONTROLLERS:
            ctl = sim.controller(name, sc)
            plans: list[np.ndarray] = []
            statuses: list[str] = []
            command = ctl.command

            def recorded(
                *args: Any,
                _command: Any = command,
                _ctl: Any = ctl,
                _plans: Any = plans,
                _st: Any = statuses,
                **kwargs: Any,
            ) -> Any:
                out = _command(*args, **kwargs)  # (render's tracked intent: wearer_hand=)
                last = _ctl.last
                _plans.append(np.concatenate([last.pressure_a, last.pressure_b]))
                _st.append(last.status)
                return out

            setattr(ctl, "command", recorded)  # noqa: B010 (an instance attribute over the method)
            trace = sim.run(sc, ctl)
            key = f"{name}_{sc.path.speed:g}"
            arrays[f"{key}.plans"] = np.array(plans)
            arrays[f"{key}.p_cmd"], arrays[f"{key}.p"], arrays[f"{key}.q"] = trace.p_cmd, trace.p, trace.q
            summaries[key] = {"summary": summarize(trace).as_dict(), "frame_statuses": statuses}
    arrays["summaries"] = np.array(json.dumps(summaries))
    np.savez(path, **arrays)  # type: ignore[arg-type]
    print(f"{path}: {len(summaries)} runs")


def differences(a: Any, b: Any, where: str, out: dict[str, Any]) -> None:
    """Walk two JSON values: the largest numeric difference into out["largest"] as (|a - b|,
    where, a, b), every other difference into out["other"]."""
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            if key not in a or key not in b:
                out["other"].append((f"{where}.{key}", a.get(key), b.get(key)))
            else:
                differences(a[key], b[key], f"{where}.{key}", out)
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (u, v) in enumerate(zip(a, b, strict=True)):
            differences(u, v, f"{where}[{i}]", out)
    elif _number(a) and _number(b):
        if a == b or (math.isnan(a) and math.isnan(b)):
            return
        gap = abs(a - b)
        if not gap <= out["largest"][0]:
            out["largest"] = (gap, where, a, b)
    elif a != b:
        out["other"].append((where, a, b))


def _number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def compare(before: Path, after: Path, tolerance: float) -> int:
    """Print the differences of two dumps; 1 where they differ beyond rounding (module doc)."""
    a, b = np.load(before), np.load(after)
    failed = False
    sa, sb = (json.loads(str(x["summaries"])) for x in (a, b))
    out: dict[str, Any] = {"largest": (0.0, None, None, None), "other": []}
    differences(sa, sb, "summaries", out)
    gap, where, x, y = out["largest"]
    print(
        f"summaries: largest numeric difference {gap:.3g}"
        + (f" at {where} ({x!r} vs {y!r})" if where else "")
    )
    for where, x, y in out["other"][:20]:
        print(f"summaries: {where} differs: {x!r} vs {y!r}")
    failed |= bool(out["other"])
    for key in sorted(k for k in a.files if k != "summaries"):
        if key not in b.files or a[key].shape != b[key].shape:
            print(f"{key}: missing or of another shape in {after}")
            failed = True
            continue
        worst = float(np.max(np.abs(a[key] - b[key]))) if a[key].size else 0.0
        unit = "rad" if key.endswith(".q") else "kPa"
        bad = unit == "kPa" and not worst <= tolerance
        failed |= bad
        print(
            f"{key}: {a[key].shape[0]} rows, largest difference {worst:.3g} {unit}"
            + (" (too large)" if bad else "")
        )
    print("FAILED" if failed else f"equal within {tolerance:g} kPa, statuses identical")
    return 1 if failed else 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    d = sub.add_parser("dump", help="run every controller at each speed and keep the results")
    d.add_argument("out", type=Path)
    d.add_argument("--speed", help="comma-separated speeds [m/s] (default: the scene's)")
    c = sub.add_parser("compare", help="compare two dumps")
    c.add_argument("before", type=Path)
    c.add_argument("after", type=Path)
    c.add_argument("--pressure-tolerance", type=float, default=1e-9, help="kPa (default 1e-9)")
    args = parser.parse_args()
    if args.command == "dump":
        dump(args.out, None if args.speed is None else [float(s) for s in args.speed.split(",")])
        return 0
    return compare(args.before, args.after, args.pressure_tolerance)


if __name__ == "__main__":
    sys.exit(main())
