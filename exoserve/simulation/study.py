"""Runs by the table: controllers x speeds of a scene, their files, and the valve sweep.

:func:`run_table` simulates each controller at each speed of a scene and, with ``out``, writes
``<controller>_<speed>mps.csv`` per run, ``force_<speed>mps.png`` per speed and
``summary.json``. :func:`valve_sweep` repeats runs over valve time constants [s]. Units as in
:mod:`exoserve.simulation.summary`.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path

from exoserve.model.config import ExoConfig
from exoserve.simulation.controllers import CONTROLLERS, RemoteSession, Render
from exoserve.simulation.output import write_csv, write_figure
from exoserve.simulation.run import Simulator, Trace
from exoserve.simulation.scenario import Scenario, SceneFile, scenarios
from exoserve.simulation.summary import Summary, flags, summarize
from exoserve.simulation.user import ForceProfile


def _tag(speed: float) -> str:
    return f"{speed:g}mps"


def run_table(
    scene: SceneFile,
    config: ExoConfig | None = None,
    controllers: Sequence[str] = CONTROLLERS,
    speeds: Sequence[float] | None = None,
    valve_time_constant: float | None = None,
    out: str | Path | None = None,
    figures: bool = True,
    objective: str = "min_pressure",
    rate_limited: bool = False,
    push: ForceProfile | None = None,
    feedforward: bool = True,
    valve_lead: bool = True,
    passivity_observer: bool = True,
    remote: Callable[[Scenario], RemoteSession] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[list[Summary], list[Path]]:
    """Each controller at each speed [m/s] (default: the scene's) with the valves of ``config``
    (``valve_time_constant`` [s] overrides), planned with ``objective`` (``min_pressure``, or
    ``smooth``: the least change from the last command), capped at the valves' rate over a frame
    where ``rate_limited``; the summaries and the files written to ``out``. ``push``: the user
    pushes with this force profile instead of moving along the path (one run per controller,
    from the scene's start posture; files tagged ``push``). ``feedforward``, ``valve_lead``:
    the ``render`` controller's parts (:meth:`Simulator.controller`). ``remote``: the
    ``render`` controller's session for a scenario run elsewhere (``exoserve simulate
    --service``: a live service's stream), fed the same frames. ``progress(done, total)``:
    called after each run (counts of runs: controllers times speeds)."""
    bad = [c for c in controllers if c not in CONTROLLERS]
    if bad:
        raise ValueError(f"controllers must be among {list(CONTROLLERS)}, got {bad}")
    sim = Simulator(config, scene.arm, valve_time_constant=valve_time_constant)
    runs = scenarios(scene, sim.arm, sim.config, sim.user.stiffness, None if speeds is None else list(speeds))
    if push is not None:
        runs = runs[:1]  # the speed is the profile's
    folder = None if out is None else Path(out)
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
    summaries: list[Summary] = []
    paths: list[Path] = []
    for sc in runs:
        traces: list[Trace] = []
        for name in controllers:
            ctl = sim.controller(
                name,
                sc,
                objective,
                rate_limited=rate_limited,
                feedforward=feedforward,
                valve_lead=valve_lead,
                passivity_observer=passivity_observer,
            )
            if remote is not None and isinstance(ctl, Render):
                ctl.remote = remote(sc)
            trace = sim.run(sc, ctl, push=push)
            traces.append(trace)
            summaries.append(summarize(trace))
            if progress is not None:
                progress(len(summaries), len(runs) * len(controllers))
            tag = "push" if push is not None else _tag(sc.path.speed)
            if folder is not None:
                paths.append(write_csv(trace, folder / f"{name}_{tag}.csv"))
        if folder is not None and figures:
            title = (
                f"{sc.name}: {100 * sc.path.stretch:.0f} cm at {sc.path.speed:g} m/s, "
                f"valves {1e3 * sim.valves.time_constant:g} ms"
            )
            if push is not None:
                title = f"{sc.name}: the user's force profile, valves {1e3 * sim.valves.time_constant:g} ms"
            paths.append(write_figure(traces, folder / f"force_{tag}.png", title))
    if folder is not None:
        summary_path = folder / "summary.json"
        summary_path.write_text(json.dumps([s.as_dict() for s in summaries], indent=2) + "\n", "utf-8")
        paths.append(summary_path)
    return summaries, paths


def valve_sweep(
    scene: SceneFile,
    time_constants: Sequence[float],
    config: ExoConfig | None = None,
    controllers: Sequence[str] = ("replan", "predict", "render"),
    speeds: Sequence[float] | None = None,
    objective: str = "min_pressure",
    rate_limited: bool = False,
    feedforward: bool = True,
    valve_lead: bool = True,
    passivity_observer: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> list[Summary]:
    """:func:`run_table` (no files) at each valve time constant [s]; ``progress(done, total)``
    after each run, counted over the whole sweep."""
    out: list[Summary] = []
    for k, tau in enumerate(time_constants):
        step = None if progress is None else _offset(progress, k, len(time_constants))
        table = run_table(
            scene,
            config,
            controllers,
            speeds,
            valve_time_constant=tau,
            objective=objective,
            rate_limited=rate_limited,
            feedforward=feedforward,
            valve_lead=valve_lead,
            passivity_observer=passivity_observer,
            progress=step,
        )
        out.extend(table[0])
    return out


def _offset(progress: Callable[[int, int], None], k: int, parts: int) -> Callable[[int, int], None]:
    """``progress`` for the ``k``-th of ``parts`` equal parts of a sweep: counts over the whole."""

    def step(done: int, total: int) -> None:
        progress(k * total + done, parts * total)

    return step


def format_table(summaries: Sequence[Summary]) -> str:
    """The summaries as a text table (one row per run): errors as % of the swing k * stretch
    (RMS and worst), the RMS error [N], the felt slope out and back [N/m], the injected energy
    [J], the lag [ms], then what :func:`~exoserve.simulation.summary.flags` says of the run
    (injects energy, saturated, near-singular)."""
    head = (
        f"{'controller':>10} {'speed m/s':>9} {'valve ms':>8} {'kPa/s':>6} {'stretch cm':>10} {'rms N':>6} "
        f"{'rms %':>6} {'worst %':>7} {'out N/m':>7} {'back N/m':>8} {'energy J':>9} {'lag ms':>6}"
    )
    rows = [head]
    for s in summaries:
        cap = "*" if s.stretch_capped else " "
        said = flags(s)
        note = "  " + ", ".join(said) if said else ""
        rows.append(
            f"{s.controller:>10} {s.speed_m_s:9.2f} {1e3 * s.valve_time_constant_s:8.1f} "
            f"{s.valve_max_rate_kpa_s:6.0f} "
            f"{100 * s.stretch_m:9.1f}{cap} {s.rms_error_n:6.2f} {s.rms_error_swing_percent:6.2f} "
            f"{s.worst_error_swing_percent:7.2f} {s.slope_out_n_per_m:7.1f} {s.slope_back_n_per_m:8.1f} "
            f"{s.injected_energy_j:9.4f} {s.lag_ms:6.0f}{note}"
        )
    return "\n".join(rows)
