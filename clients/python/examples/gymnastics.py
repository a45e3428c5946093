"""The virtual-gymnastics trajectory through the light client: pressures and stiffness along it.

    python examples/gymnastics.py [URL] [--scene FILE] [--steps N] [--deadline-ms MS]
                                  [--plot FILE.png] [--preload]

Reads a gymnastics scene (a TOML file: ``anchor`` [m], ``band_stiffness`` [N/m], optional
``rest_length`` [m], ``arm``, and ``points``: joint angles J1..J4 in degrees; default: the
scene the service ships, exoserve/data/gymnastics.toml), goes through its points with N joint-
space steps between each two (a trajectory as a game would sample it), and plans the whole
trajectory in one request (/v1/plan/trajectory) for the band from the hand to the anchor (its
stiffness alone, as the README's Table 1; ``--preload``: with the scene's ``rest_length``, the
band's pull too, which the muscles then hold as well: there the plans saturate). It is
planned for later, not for a frame: each point with the service's longest deadline
(``max_deadline_ms``, ``--deadline-ms`` to choose another), so the same scene gives the same
answers however busy the service's machine is. Prints one line per point: its status, the
stiffness along the band the plan gives [N/m] and the muscle pressures [kPa]. With ``--plot``
it draws both along the trajectory (needs matplotlib). Exits 1 if a point is neither ``ok`` nor
says why (``saturated_*``, ...), or if a point called ``ok`` is off its target by more than 0.1
%.
"""

from __future__ import annotations

import argparse
import math
import sys
import tomllib
from pathlib import Path

from exoserve_client import Client, band

SCENE = Path(__file__).resolve().parents[3] / "exoserve" / "data" / "gymnastics.toml"


def trajectory(points_deg: list[list[float]], steps: int) -> list[list[float]]:
    """Joint angles [rad]: the scene's points with ``steps`` evenly spaced ones between each
    two (linear in joint space)."""
    out: list[list[float]] = []
    for a, b in zip(points_deg, points_deg[1:], strict=False):
        for i in range(steps + 1):
            s = i / (steps + 1)
            out.append([math.radians(x + s * (y - x)) for x, y in zip(a, b, strict=True)])
    out.append([math.radians(x) for x in points_deg[-1]])
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("url", nargs="?", default="http://127.0.0.1:8000")
    ap.add_argument("--scene", type=Path, default=SCENE, help="a gymnastics scene (TOML)")
    ap.add_argument("--steps", type=int, default=4, help="points between two of the scene's")
    ap.add_argument("--plot", type=Path, help="write the figure here (PNG; needs matplotlib)")
    ap.add_argument(
        "--preload",
        action="store_true",
        help="the band pulls (the scene's rest_length), as `exoserve gymnastics --preload`; "
        "default off, as the README's Table 1 (the paper's stiffness only)",
    )
    ap.add_argument(
        "--deadline-ms",
        type=float,
        default=None,
        help="each point's deadline [ms]; default the service's longest (max_deadline_ms)",
    )
    args = ap.parse_args(argv)
    scene = tomllib.loads(args.scene.read_text())
    qs = trajectory(scene["points"], max(args.steps, 0))
    rest = scene.get("rest_length") if args.preload else None
    target = band(scene["anchor"], scene["band_stiffness"], rest)
    arm = scene.get("arm", "right")
    with Client(args.url, timeout=60) as client:
        deadline = "max" if args.deadline_ms is None else args.deadline_ms  # "max": offline work
        answer = client.plan_trajectory([(q, target) for q in qs], arm=arm, deadline_ms=deadline)
    plans = answer.points
    pull = f", pulling from its rest length {scene.get('rest_length')} m" if args.preload else ", no preload"
    print(f"{len(plans)} points, arm {arm}, band {scene['band_stiffness']:g} N/m to {scene['anchor']}{pull}")
    print(f"{'i':>3} {'status':>15} {'k band':>9}  pressure a / b [kPa]")
    bad = 0
    for i, p in enumerate(plans):
        k = p.achieved_along[0] if p.achieved_along else float("nan")
        pa = " ".join(f"{x:5.0f}" for x in p.pressure_a)
        pb = " ".join(f"{x:5.0f}" for x in p.pressure_b)
        print(f"{i:>3} {p.status:>15} {k:9.2f}  {pa} / {pb}")
        if p.status == "ok" and not abs(k / scene["band_stiffness"] - 1.0) <= 1e-3:
            bad += 1  # an ok plan must give what was asked
        elif p.status not in ("ok", "saturated_low", "saturated_high", "approximate", "timed_out"):
            bad += 1  # unstable, or a status this example does not know
    if args.plot:
        plot(plans, scene["band_stiffness"], args.plot)
        print(f"figure: {args.plot}")
    return 1 if bad else 0


def plot(plans, asked: float, path: Path) -> None:
    """Write :func:`figure` to ``path`` (PNG)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
    except ImportError:
        sys.exit("--plot needs matplotlib: pip install 'exoserve-client[plot]'")
    figure(plans, asked).savefig(path, dpi=100)


def figure(plans, asked: float):
    """Pressures [kPa] per muscle and the stiffness along the band [N/m] against the point,
    ``asked`` [N/m] as a line (a matplotlib Figure; the notebook trajectory.ipynb shows it)."""
    import matplotlib.pyplot as plt

    x = range(len(plans))
    fig, (top, bottom) = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
    for j in range(len(plans[0].pressure_a)):
        (line,) = top.plot(x, [p.pressure_a[j] for p in plans], label=f"J{j + 1} a")
        top.plot(x, [p.pressure_b[j] for p in plans], "--", color=line.get_color(), label=f"J{j + 1} b")
    top.set_ylabel("pressure [kPa]")
    top.legend(ncol=4, fontsize="small")
    k = [p.achieved_along[0] if p.achieved_along else float("nan") for p in plans]
    bottom.plot(x, k, "o-", label="planned (stiffness along the band)")
    bottom.axhline(asked, color="grey", linestyle=":", label=f"asked, {asked:g} N/m")
    bottom.set_ylabel("stiffness [N/m]")
    bottom.set_xlabel("trajectory point")
    bottom.legend(fontsize="small")
    fig.tight_layout()
    return fig


if __name__ == "__main__":
    sys.exit(main())
