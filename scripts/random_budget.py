#!/usr/bin/env python
"""The random scenes' error budget: render on a seed's scenes with one source switched off at a time.

    python scripts/random_budget.py --seed 8080 [--n 50] [--rows base,ideal,floor,...] [--json FILE]

Each row runs render at 0.3 m/s on the same N scenes (``exoserve simulate --random N --seed S``'s)
and prints the median / p90 / worst RMS error [% of the swing] and the runs that inject energy:

* ``base``: as ``exoserve simulate --random`` runs it;
* ``ideal``: near-ideal valves (1 ms, 1e5 kPa/s);
* ``floor``: the supply's floor lowered to -600 kPa for the valves and the lead (valves that
  vent as fast near 0 kPa as anywhere else; the plans still >= 0 kPa, not kept within the
  lead's reach, which the floor set);
* ``floor+rate``: that and the valves' rate at 1e6 kPa/s (only the lag left);
* ``noobs``: no passivity observer; ``ideal+noobs``, ``floor+rate+noobs``: together;
* ``exact``: the intended motion is the user's own (the scene's is off by up to 15 % in speed,
  :data:`~exoserve.simulation.random_scenes.INTENT_SPEED_ERROR`);
* ``fast``: a plan every quarter frame (FAST times the frame rate: what the frames' sampling
  of the feedforward costs); ``ideal+exact+noobs``, ``ideal+exact+noobs+fast``: together (the
  floor of the rest: the arm's and the user's own dynamics against one plan per frame);
* ``preview``: the ideal row's pressures followed through the scene's own valves by the commands
  that do it best with the whole run known ahead (:mod:`exoserve.simulation.preview`), replayed
  open loop: what any controller aiming at those pressures could get from these valves (each
  command kept within the valves' knee, rate * tau, of the pressure, where the lag holds exactly).

No timings. Slow rows: ``preview`` runs three simulations a scene.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

import numpy as np

from exoserve.model.config import ExoConfig, load_config, parse_config
from exoserve.simulation.controllers import Render
from exoserve.simulation.preview import Replayed, following_commands
from exoserve.simulation.random_scenes import RandomScene, draw_scenes, scene_simulator
from exoserve.simulation.run import frame_steps
from exoserve.simulation.summary import Summary, injects_energy, summarize

ROWS = (
    "base",
    "ideal",
    "floor",
    "floor+rate",
    "noobs",
    "ideal+noobs",
    "floor+rate+noobs",
    "exact",
    "fast",
    "ideal+exact+noobs",
    "ideal+exact+noobs+fast",
    "preview",
)
SPEED = 0.3  # m/s, the aim's
IDEAL = (0.001, 1e5)  # s, kPa/s: near-ideal valves
LOW = -600.0  # kPa: the lowered floor
FAST = 4.0  # the ``fast`` row's plan rate, as a multiple of the parameter file's frame rate


def run_row(cfg: ExoConfig, scene: RandomScene, row: str) -> Summary:
    """One scene's summary under ``row`` (module doc)."""
    parts = set(row.split("+"))
    sc = scene.scenarios[0]
    if "preview" in parts:
        ideal = scene_simulator(scene, cfg, *IDEAL)
        trace = ideal.run(sc, "render")
        real = scene_simulator(scene, cfg)
        frames = frame_steps(trace.t.size, real.dt, 1.0 / real.frame_rate)
        v = real.valves
        commands, _ = following_commands(
            trace.p, frames, real.dt, v.time_constant, p_min=v.p_min, p_max=v.p_max, rate=v.max_rate
        )
        replay = Replayed(real.planner, sc.band.target(), sc.start, commands)
        return summarize(real.run(sc, replay))
    tau, rate = IDEAL if "ideal" in parts else (scene.valve_time_constant, cfg.valves.max_rate)
    if "rate" in parts:
        rate = 1e6
    if "exact" in parts:
        sc = replace(sc, intended=None)
    if "fast" in parts:
        data = cfg.model_dump()
        data["controller"]["frame_rate"] *= FAST
        cfg = parse_config(data, "fast row")
    sim = scene_simulator(scene, cfg, tau, rate)
    if "floor" in parts:
        sim.valves = replace(sim.valves, p_min=LOW)
    ctl = sim.controller("render", sc, passivity_observer="noobs" not in parts)
    assert isinstance(ctl, Render)
    if "floor" in parts:
        ctl.within_reach = False  # the reach box is the 0 kPa floor's
        ctl.reset()
    return summarize(sim.run(sc, ctl))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=29)
    ap.add_argument("--n", type=int, default=50)
    ap.add_argument("--rows", default=",".join(ROWS), help=f"comma-separated, of {', '.join(ROWS)}")
    ap.add_argument("--json", help="write each row's per-scene RMS [% of the swing] here")
    args = ap.parse_args()
    rows = args.rows.split(",")
    for row in rows:
        if row not in ROWS:
            ap.error(f"unknown row {row!r}: choose from {', '.join(ROWS)}")
    cfg = load_config()
    scenes = draw_scenes(args.n, args.seed, (SPEED,), cfg)
    out = {}
    print(f"{args.n} random scenes, seed {args.seed}, render at {SPEED} m/s: RMS % of the swing")
    print(f"{'row':24s} {'median':>7s} {'p90':>7s} {'worst':>7s} inject")
    for row in rows:
        sums = [run_row(cfg, scene, row) for scene in scenes]
        rms = np.array([s.rms_error_swing_percent for s in sums])
        injecting = sum(injects_energy(s) for s in sums)
        out[row] = rms.tolist()
        print(
            f"{row:24s} {np.median(rms):7.2f} {np.percentile(rms, 90):7.2f} {rms.max():7.2f} "
            f"{injecting}/{len(sums)}",
            flush=True,
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f)


if __name__ == "__main__":
    main()
