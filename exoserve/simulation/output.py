"""A run's files: the time-series CSV (and reading it back), the force-against-stretch figure.

CSV columns: ``t`` [s]; ``q1..q4`` [rad]; the hand ``x y z`` [m]; the user's hand
``xu yu zu`` [m]; commanded pressures ``pa1_cmd..pa4_cmd pb1_cmd..pb4_cmd`` and actual ones
``pa1..pa4 pb1..pb4`` [kPa]; ``fx fy fz``: force_on_hand, the force the device applies to the
hand [N], robot frame; ``band_fx band_fy band_fz``: the ideal band's pull there [N];
``force_along``, ``ideal_along`` [N] and ``stretch`` [m]. A first line starting ``#`` names
the controller, the arm and the band, for the viewer's replay.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

import numpy as np

from exoserve.errors import ConfigError
from exoserve.simulation.run import Trace
from exoserve.simulation.summary import along_band, injects_energy, stretch, summarize

COLUMNS = (
    ["t"]
    + [f"q{i}" for i in range(1, 5)]
    + ["x", "y", "z", "xu", "yu", "zu"]
    + [f"p{s}{i}_cmd" for s in "ab" for i in range(1, 5)]
    + [f"p{s}{i}" for s in "ab" for i in range(1, 5)]
    + ["fx", "fy", "fz", "band_fx", "band_fy", "band_fz", "force_along", "ideal_along", "stretch"]
)


def write_csv(trace: Trace, path: str | Path) -> Path:
    """Write the run's samples to ``path`` (see the module doc)."""
    rendered, ideal = along_band(trace)
    table = np.column_stack(
        [trace.t, trace.q, trace.x, trace.x_user, trace.p_cmd, trace.p, trace.force, trace.ideal]
        + [rendered, ideal, stretch(trace)]
    )
    band = trace.scenario.band
    meta = {
        "controller": trace.controller,
        "arm": trace.scenario.arm,
        "anchor": band.anchor.tolist(),
        "band_stiffness": band.stiffness,
        "rest_length": band.rest_length,
    }
    out = Path(path)
    with out.open("w", encoding="utf-8") as fh:
        fh.write("# exoserve simulate " + json.dumps(meta) + "\n")
        fh.write(",".join(COLUMNS) + "\n")
        np.savetxt(fh, table, delimiter=",", fmt="%.9g")
    return out


class SimulationFile(NamedTuple):
    """A simulation CSV read back: its header's fields and its columns by name."""

    meta: dict
    columns: dict[str, np.ndarray]


def read_csv(path: str | Path) -> SimulationFile:
    """Read a file :func:`write_csv` wrote.

    Raises:
        ConfigError: the file is unreadable or not a simulation CSV.
    """
    p = Path(path)
    try:
        with p.open(encoding="utf-8") as fh:
            first = fh.readline()
            header = fh.readline().strip().split(",")
            data = np.loadtxt(fh, delimiter=",", ndmin=2)
    except (OSError, ValueError) as exc:
        raise ConfigError("<file>", f"cannot read {p} as a simulation CSV: {exc}") from None
    prefix = "# exoserve simulate "
    if not first.startswith(prefix) or header != COLUMNS:
        raise ConfigError("<file>", f"{p} is not a file of exoserve simulate (its first lines differ)")
    try:
        meta = json.loads(first[len(prefix) :])
    except json.JSONDecodeError as exc:
        raise ConfigError("<file>", f"{p}: the first line's JSON is broken: {exc}") from None
    if data.shape[1] != len(COLUMNS):
        raise ConfigError("<file>", f"{p}: {data.shape[1]} columns, expected {len(COLUMNS)}")
    return SimulationFile(meta, {name: data[:, i] for i, name in enumerate(COLUMNS)})


def loop_area(trace: Trace) -> float:
    """The area [J] of the run's force-stretch loop, the closed integral of the force along the
    band [N] over the band's length [m]: the work the user does against the rendered pull over
    the cycle (positive: the device absorbs it; negative: the device gives energy back). The
    summary's ``injected_energy_j`` is the same balance at the hand in 3-D (all of -F_u, not only
    its part along the band), with the opposite sign."""
    rendered, _ = along_band(trace)
    length = trace.scenario.band.lengths(trace.x)
    return float(np.sum(0.5 * (rendered[1:] + rendered[:-1]) * np.diff(length)))


def _arrow(ax, s: np.ndarray, f: np.ndarray, i: int, color: object, text: str) -> None:
    """An arrow along the curve (s [cm], f [N]) at sample i, pointing the way the run goes."""
    j = min(i + max(3, s.size // 200), s.size - 1)
    ax.annotate(
        "", xy=(s[j], f[j]), xytext=(s[i], f[i]), arrowprops={"arrowstyle": "-|>", "color": color, "lw": 1.4}
    )
    if text:
        ax.annotate(
            text,
            xy=(s[i], f[i]),
            xytext=(4, 6 if text == "out" else -12),
            textcoords="offset points",
            fontsize=8,
            color=color,
        )


def figure_legend(traces: list[Trace]) -> tuple[list[str], str]:
    """The figure's words: one legend label per run (its loop's area [J], and ``INJECTS +E J``
    for a run that injects energy) and the title's note."""
    labels, injecting = [], []
    for tr in traces:
        label = f"{tr.controller}: loop area {loop_area(tr):+.3f} J"
        summary = summarize(tr)
        if injects_energy(summary):
            injecting.append(tr.controller)
            label += f", INJECTS {summary.injected_energy_j:+.3f} J"
        labels.append(label)
    note = "loop area: the energy the user puts in over the cycle (> 0: absorbed)"
    if injecting:
        note = f"{', '.join(injecting)} INJECTS energy (dashed)\n" + note
    return labels, note


def write_figure(traces: list[Trace], path: str | Path, title: str = "") -> Path:
    """The force along the band [N] against the stretch [m], one loop per run (controller), with
    the ideal line k (l - rest); arrows show the way out and back, the legend gives each loop's
    area as the energy [J] it takes from the user (:func:`loop_area`), and a run that injects
    energy (:func:`~exoserve.simulation.summary.injects_energy`) is drawn dashed and named so in
    the legend and the title; a PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.8, 4.8))
    colors = {"held": "#7f7f7f", "replan": "#1f77b4", "predict": "#d62728", "render": "#2ca02c"}
    lo, hi = np.inf, -np.inf
    labels, note = figure_legend(traces)
    for tr, label in zip(traces, labels, strict=True):
        rendered, _ = along_band(tr)
        s = stretch(tr) * 100.0
        color = colors.get(tr.controller)
        style = "--" if "INJECTS" in label else "-"
        (line,) = ax.plot(s, rendered, style, lw=1.2, color=color, label=label)
        walk = tr.scenario.path
        leg = walk.leg.duration
        for start, text in ((walk.pause, "out"), (walk.pause + leg, "back")):
            i = int(np.searchsorted(tr.t, start + 0.5 * leg))
            if i < s.size - 1:
                _arrow(ax, s, rendered, i, color=line.get_color(), text=text if tr is traces[0] else "")
        lo, hi = min(lo, float(s.min()) / 100.0), max(hi, float(s.max()) / 100.0)
    if traces:
        band, tr = traces[0].scenario.band, traces[0]
        l0 = float(band.lengths(tr.x[0]))
        grid = np.linspace(lo, hi, 50)
        ideal = band.stiffness * np.maximum(l0 + grid - band.rest_length, 0.0)
        ax.plot(grid * 100.0, ideal, "k:", lw=1.0, label="ideal k (l - rest)")
    ax.set_xlabel("stretch beyond the start [cm]")
    ax.set_ylabel("force along the band [N]")
    head = title or "force along the band against the stretch"
    ax.set_title(f"{head}\n{note}", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
