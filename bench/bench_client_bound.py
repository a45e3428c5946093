"""What a client's bound on the rendering session's commands does to the band the wearer feels:
the closed-loop simulation's ``render`` controller with its commands passed through the light
client's :class:`exoserve_client.Slew` each frame, as a client passes them to the valves.

Run: python bench/bench_client_bound.py [--speeds 0.1,0.3,1]

Rows, on the packaged default scene (2 cm past the band's rest length) and on 50 random scenes
(seed 29, 0.3 m/s): the simulation alone (the service's command as it is: the figures of
docs/simulation.md); ``lead bound`` (``Slew(..., time_constant=tau_v)``, the Unity package's
``RenderingLead`` and ``client.stream(slew=True, lead=True)``: the valves' modelled pressure no
faster than the rate, each command within rate * tau_v of it); ``command slew`` (``Slew(rate)``:
the command itself no faster than the rate, what both clients did before); ``no intent`` (no
client bound, but the frames carry no intended hand motion: an empty ``render``, what the Unity
sample sent before ``sendIntendedMotion``; the service then feeds no dynamics forward). Errors as % of the
band's swing k * stretch: RMS and worst sample; the random rows their median and p90 of the RMS.
No timing: the figures are the runs'.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "clients" / "python" / "src"))
from exoserve_client import Slew  # noqa: E402

from exoserve.model.config import load_config  # noqa: E402
from exoserve.planning.render import Frame  # noqa: E402
from exoserve.simulation.random_scenes import draw_scenes, scene_simulator  # noqa: E402
from exoserve.simulation.run import Simulator  # noqa: E402
from exoserve.simulation.scenario import load_scene_file, scenarios, with_changes  # noqa: E402
from exoserve.simulation.summary import summarize  # noqa: E402

BOUNDS = ("alone", "lead bound", "command slew", "no intent")


def run(sim: Simulator, sc, bound: str):
    """The render controller's run on ``sc``, its commands through the client's ``bound``."""
    ctl = sim.controller("render", sc)
    if bound == "no intent":  # the frames as a client without an intended motion sends them
        framed = ctl.frame_input

        def without_intent(q, t, injected, wearer_hand=None):
            f = framed(q, t, injected, wearer_hand)
            return Frame(f.t, f.q, None, None, f.injected)

        ctl.frame_input = without_intent
    plain, rate, tau = ctl.command, sim.valves.max_rate, sim.valves.time_constant
    slew: list[Slew] = []

    def through_client(q, v, t=0.0, injected=None, wearer_hand=None):
        pa, pb = plain(q, v, t, injected, wearer_hand)
        if bound in ("alone", "no intent"):
            return pa, pb
        if not slew:
            start = tuple(x.tolist() for x in ctl.initial())
            slew.append(Slew(rate, start=start, time_constant=tau if bound == "lead bound" else None))
        slew[0].follow(pa.tolist(), pb.tolist(), t)
        return np.array(slew[0].pressure_a), np.array(slew[0].pressure_b)

    ctl.command = through_client
    return summarize(sim.run(sc, ctl))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speeds", default="0.1,0.3,1")
    ap.add_argument("--random", type=int, default=50, help="random scenes (0: none)")
    args = ap.parse_args()
    speeds = [float(x) for x in args.speeds.split(",")]
    cfg = load_config()
    print("default scene: RMS % / worst % of the swing")
    print(f"  {'valves':>14} {'speed':>5} " + " ".join(f"{b:>16}" for b in BOUNDS))
    near_ideal = cfg.model_dump()
    near_ideal["valves"].update(time_constant=0.001, max_rate=1e5)
    from exoserve.model.config import parse_config

    for label, config in (("assumed", cfg), ("near-ideal", parse_config(near_ideal, "near-ideal valves"))):
        sim = Simulator(config)
        for v in speeds if label == "assumed" else [0.3]:
            sc = scenarios(
                with_changes(load_scene_file(), speeds=[v]), sim.arm, sim.config, sim.user.stiffness
            )[0]
            cells = []
            for b in BOUNDS:
                s = run(sim, sc, b)
                cells.append(f"{s.rms_error_swing_percent:6.2f} / {s.worst_error_swing_percent:6.2f}")
            print(f"  {label:>14} {v:5.2f} " + " ".join(f"{c:>16}" for c in cells))
    if args.random:
        print(f"{args.random} random scenes, seed 29, 0.3 m/s: RMS % median / p90")
        scenes = draw_scenes(args.random, 29, (0.3,), cfg)
        rms: dict[str, list[float]] = {b: [] for b in BOUNDS}
        for scene in scenes:
            sim = scene_simulator(scene, cfg)
            for b in BOUNDS:
                rms[b].append(run(sim, scene.scenarios[0], b).rms_error_swing_percent)
        print(
            "  "
            + "   ".join(f"{b}: {np.median(x):5.2f} / {np.percentile(x, 90):5.2f}" for b, x in rms.items())
        )


if __name__ == "__main__":
    main()
