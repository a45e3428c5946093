"""Regenerate every table of docs/simulation.md with the current defaults.

Run from the repository's root (each table's block in the doc names its command):

    python scripts/simulation_tables.py                 # print the tables
    python scripts/simulation_tables.py --write         # and write them (and the figures) into docs/
    python scripts/simulation_tables.py --only figures  # one table (names: see TABLES)

Each table sits in docs/simulation.md between ``<!-- table NAME: ... -->`` and
``<!-- /table NAME -->``; ``--write`` replaces what is between, and the opening line says which
script, which defaults (the packaged parameter file and scenes) and which commit made it. The
runs are ``exoserve simulate``'s own (exoserve.simulation.study and random_scenes), in process;
they are deterministic, so a table changes only when the code or the defaults do. The whole set
takes some minutes (the 50 random scenes most of it).
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from exoserve.model.config import load_config, parse_config  # noqa: E402
from exoserve.simulation.random_scenes import format_random, random_study  # noqa: E402
from exoserve.simulation.scenario import load_scene_file, with_changes  # noqa: E402
from exoserve.simulation.study import run_table, valve_sweep  # noqa: E402
from exoserve.simulation.summary import INFEASIBLE_FLAG, SATURATED_FLAG, Summary, injects_energy  # noqa: E402

DOC = ROOT / "docs" / "simulation.md"
SPEEDS = (0.1, 0.3, 1.0)


def _config(**changes: float):
    """The packaged parameter file with ``table__key`` changes (``valves__max_rate=1e5``)."""
    data = load_config().model_dump()
    for key, value in changes.items():
        table, name = key.split("__")
        data[table][name] = value
    return parse_config(data, "scripts/simulation_tables.py")


def _note(s: Summary) -> str:
    out = []
    if injects_energy(s):
        out.append("injects")
    if s.saturated_share > SATURATED_FLAG:
        out.append(f"sat {100 * s.saturated_share:.0f} %")
    if s.infeasible_share > INFEASIBLE_FLAG:
        out.append(f"infeasible {100 * s.infeasible_share:.1f} %")
    return f" ({', '.join(out)})" if out else ""


def _cell(s: Summary | None) -> str:
    """rms % / worst % of the swing, felt slope out / back [N/m], energy into the user [J]."""
    if s is None:
        return ""
    return (
        f"{s.rms_error_swing_percent:.2f} / {s.worst_error_swing_percent:.2f}, "
        f"{s.slope_out_n_per_m:.0f} / {s.slope_back_n_per_m:.0f}, {s.injected_energy_j:+.3f}{_note(s)}"
    )


def _short(s: Summary) -> str:
    """rms % / worst % of the swing / energy into the user [J]."""
    return (
        f"{s.rms_error_swing_percent:.2f} / {s.worst_error_swing_percent:.2f} / "
        f"{s.injected_energy_j:+.3f}{_note(s)}"
    )


def _by_speed(summaries: Sequence[Summary], controller: str) -> dict[float, Summary]:
    return {s.speed_m_s: s for s in summaries if s.controller == controller}


def figures() -> str:
    """The controllers on the packaged scenes (issue 29's figures)."""
    rows = ["| scene, valves | controller | 0.1 m/s | 0.3 m/s | 1 m/s |", "|---|---|---|---|---|"]
    cases: list[tuple[str, str, dict, Sequence[str], Sequence[float]]] = [
        ("near rest (default), 30 ms", "band_stretch", {}, ("held", "replan", "predict", "render"), SPEEDS),
        (
            "near rest, 1 ms, 10^5 kPa/s",
            "band_stretch",
            {"valves__time_constant": 0.001, "valves__max_rate": 1e5},
            ("predict", "render"),
            (0.3, 1.0),
        ),
        ("preloaded, 30 ms", "band_stretch_preloaded", {}, ("predict", "render"), SPEEDS),
        (
            "point 1 (near-singular), 30 ms",
            "band_stretch_point1",
            {},
            ("replan", "predict", "render"),
            SPEEDS,
        ),
    ]
    for label, scene_name, changes, controllers, speeds in cases:
        cfg = _config(**changes)
        scene = load_scene_file(scene_name)
        for observer in (True, False):
            names = list(controllers) if observer else ["render"]
            table, _ = run_table(scene, cfg, names, speeds, passivity_observer=observer)
            for name in names:
                runs = _by_speed(table, name)
                title = name if name != "render" else ("**render**" if observer else "render, no observer")
                cells = [_cell(runs.get(v)) for v in SPEEDS]
                rows.append(f"| {label} | {title} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def random_scenes() -> str:
    """50 random scenes, seed 29, 0.3 m/s: the observer-less controllers, then render with its observer."""
    refused: dict[str, int] = {}
    plain = random_study(
        50, 29, (0.3,), ("held", "replan", "predict", "render"), passivity_observer=False, refused=refused
    )
    observed = random_study(50, 29, (0.3,), ("render",), passivity_observer=True)
    text_plain = format_random(plain, 50, 29).splitlines()
    text_observed = format_random(observed, 50, 29, refused).splitlines()
    lines = text_plain[:2] + [line.replace("    render", "render, no observer") for line in text_plain[2:]]
    lines += [line.replace("    render", "render (observer)") for line in text_observed[2:]]
    return "    " + "\n    ".join(lines)


def gentle_user() -> str:
    """The default scene with a gentler user (--acceleration 3)."""
    scene = with_changes(load_scene_file(), acceleration=3.0)
    table, _ = run_table(scene, None, ("held", "replan", "predict", "render"), SPEEDS)
    rows = ["| controller | 0.1 m/s | 0.3 m/s | 1 m/s |", "|---|---|---|---|"]
    for name in ("held", "replan", "predict", "render"):
        runs = _by_speed(table, name)
        rows.append(f"| {name} | " + " | ".join(_cell(runs.get(v)) for v in SPEEDS) + " |")
    return "\n".join(rows)


def lookahead() -> str:
    """predict's look-ahead fraction (--lookahead F), with and without rate-limited plans."""
    scene = load_scene_file()
    rows = ["| fraction | plans | 0.1 m/s | 0.3 m/s | 1 m/s |", "|---|---|---|---|---|"]
    default = load_config().controller.predict_lookahead
    for fraction in (0.25, 0.5, 0.75, 1.0):
        for limited in (False, True):
            table, _ = run_table(
                scene,
                _config(controller__predict_lookahead=fraction),
                ("predict",),
                SPEEDS,
                rate_limited=limited,
            )
            runs = _by_speed(table, "predict")
            mark = " (the default)" if fraction == default else ""
            plans = "rate-limited" if limited else "free"
            rows.append(
                f"| {fraction:g}{mark} | {plans} | " + " | ".join(_short(runs[v]) for v in SPEEDS) + " |"
            )
    return "\n".join(rows)


def rate_limited() -> str:
    """Plans capped at the valves' rate (--rate-limited), two users."""
    rows = ["| controller | user | 0.1 m/s | 0.3 m/s | 1 m/s |", "|---|---|---|---|---|"]
    for acc in (10.0, 3.0):
        scene = with_changes(load_scene_file(), acceleration=acc)
        table, _ = run_table(scene, None, ("replan", "predict"), SPEEDS, rate_limited=True)
        for name in ("replan", "predict"):
            runs = _by_speed(table, name)
            rows.append(f"| {name} | {acc:g} m/s^2 | " + " | ".join(_short(runs[v]) for v in SPEEDS) + " |")
    return "\n".join(rows)


def time_constant() -> str:
    """The valves' time constant (--sweep, ms) at 0.3 m/s."""
    taus = (0.5, 2, 5, 10, 20, 30, 50, 80)
    cols = [
        ("replan", 10.0, False),
        ("predict", 10.0, False),
        ("render", 10.0, False),
        ("predict", 3.0, False),
        ("predict", 3.0, True),
    ]
    head = " | ".join(f"{n}, {a:g} m/s^2{', rate-limited plans' if r else ''}" for n, a, r in cols)
    rows = [f"| tau_v ms | {head} |", "|---" * (len(cols) + 1) + "|"]
    grid: dict[tuple[str, float, bool], list[Summary]] = {}
    for name, acc, limited in cols:
        scene = with_changes(load_scene_file(), acceleration=acc)
        grid[(name, acc, limited)] = valve_sweep(
            scene, [t / 1e3 for t in taus], None, (name,), (0.3,), rate_limited=limited
        )
    assumed = 1e3 * load_config().valves.time_constant
    for i, tau in enumerate(taus):
        mark = " (assumed)" if tau == assumed else ""
        rows.append(f"| {tau:g}{mark} | " + " | ".join(_short(grid[c][i]) for c in cols) + " |")
    return "\n".join(rows)


def rate_limit() -> str:
    """The valves' rate limit (--valve-rate, kPa/s), predict at 0.3 m/s."""
    cols = [(10.0, False), (10.0, True), (3.0, False), (3.0, True)]
    head = " | ".join(f"{a:g} m/s^2{', rate-limited plans' if r else ''}" for a, r in cols)
    rows = [f"| rate kPa/s | {head} |", "|---" * (len(cols) + 1) + "|"]
    assumed = load_config().valves.max_rate
    for rate in (1000.0, 3000.0, 10000.0, 30000.0):
        cells = []
        for acc, limited in cols:
            scene = with_changes(load_scene_file(), acceleration=acc)
            table, _ = run_table(
                scene, _config(valves__max_rate=rate), ("predict",), (0.3,), rate_limited=limited
            )
            cells.append(_short(table[0]))
        mark = " (assumed)" if rate == assumed else ""
        rows.append(f"| {rate:g}{mark} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


TABLES: dict[str, tuple[Callable[[], str], str]] = {
    "figures": (
        figures,
        "exoserve simulate [--scene S] [--valve-ms 1 --valve-rate 100000] [--no-passivity-observer]",
    ),
    "random": (random_scenes, "exoserve simulate --random 50 --seed 29 [--no-passivity-observer]"),
    "gentle": (gentle_user, "exoserve simulate --acceleration 3"),
    "lookahead": (lookahead, "exoserve simulate --controller predict --lookahead F [--rate-limited]"),
    "rate_limited": (rate_limited, "exoserve simulate --rate-limited [--acceleration 3]"),
    "time_constant": (time_constant, "exoserve simulate --sweep 0.5,2,5,10,20,30,50,80 --speed 0.3 ..."),
    "rate_limit": (rate_limit, "exoserve simulate --valve-rate R --controller predict --speed 0.3 ..."),
}


def _commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "exoserve"], cwd=ROOT, capture_output=True, text=True
        )
    except OSError:
        return "unknown"
    return out.stdout.strip() + ("+changes" if dirty.stdout.strip() else "")


def write(doc: Path, tables: dict[str, str]) -> None:
    """Replace each table's block in ``doc``; a block missing from the doc is an error."""
    text = doc.read_text("utf-8")
    commit = _commit()
    for name, body in tables.items():
        pattern = re.compile(rf"<!-- table {name}:.*?-->\n.*?<!-- /table {name} -->", re.S)
        if not pattern.search(text):
            raise SystemExit(
                f"{doc}: no block for table {name!r} (<!-- table {name}: ... --> ... <!-- /table {name} -->)"
            )
        head = f"<!-- table {name}: generated by scripts/simulation_tables.py; do not edit by hand -->"
        said = (
            f"*Generated by `python scripts/simulation_tables.py --write` with the current defaults "
            f"(the packaged parameter file and scenes), commit {commit}; the rows are "
            f"`{TABLES[name][1]}`.*"
        )
        block = f"{head}\n{said}\n\n{body}\n<!-- /table {name} -->"
        text = pattern.sub(lambda _m, b=block: b, text, count=1)
    doc.write_text(text, "utf-8")


def write_figures(folder: Path) -> list[Path]:
    """The doc's figures: the default scene at 0.3 m/s, every controller (force_0.3mps.png), and
    predict against render without its observer, which injects energy (force_0.3mps_injecting.png)."""
    from exoserve.simulation.output import write_figure
    from exoserve.simulation.run import Simulator
    from exoserve.simulation.scenario import scenarios

    sim = Simulator()
    sc = scenarios(load_scene_file(), sim.arm, sim.config, sim.user.stiffness, [0.3])[0]
    every = [sim.run(sc, sim.controller(name, sc)) for name in ("held", "replan", "predict", "render")]
    injecting = [every[2], sim.run(sc, sim.controller("render", sc, passivity_observer=False))]
    title = f"default scene: {100 * sc.path.stretch:.0f} cm at 0.3 m/s, valves 30 ms"
    return [
        write_figure(every, folder / "force_0.3mps.png", title),
        write_figure(
            injecting, folder / "force_0.3mps_injecting.png", title + "; render without its observer"
        ),
    ]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", action="store_true", help=f"write the tables into {DOC.relative_to(ROOT)}")
    parser.add_argument("--only", help=f"comma-separated tables among {', '.join(TABLES)}")
    args = parser.parse_args(argv)
    names = list(TABLES) if args.only is None else args.only.split(",")
    unknown = [n for n in names if n not in TABLES]
    if unknown:
        parser.error(f"--only: {', '.join(unknown)} unknown; choose among {', '.join(TABLES)}")
    tables = {}
    for name in names:
        tables[name] = TABLES[name][0]()
        print(f"## {name}\n{tables[name]}\n", flush=True)
    if args.write:
        write(DOC, tables)
        if args.only is None:
            for path in write_figures(DOC.parent / "simulation"):
                print(f"wrote {path.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
