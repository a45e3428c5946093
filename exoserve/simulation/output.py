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
from exoserve.simulation.summary import along_band, stretch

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


def write_figure(traces: list[Trace], path: str | Path, title: str = "") -> Path:
    """The force along the band [N] against the stretch [m], one line per run (controller),
    with the ideal line k (l - rest); a PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    colors = {"held": "#7f7f7f", "replan": "#1f77b4", "predict": "#d62728", "render": "#2ca02c"}
    lo, hi = np.inf, -np.inf
    for tr in traces:
        rendered, _ = along_band(tr)
        s = stretch(tr)
        ax.plot(s * 100.0, rendered, lw=1.2, color=colors.get(tr.controller), label=tr.controller)
        lo, hi = min(lo, float(s.min())), max(hi, float(s.max()))
    if traces:
        band, tr = traces[0].scenario.band, traces[0]
        l0 = float(band.lengths(tr.x[0]))
        s = np.linspace(lo, hi, 50)
        ideal = band.stiffness * np.maximum(l0 + s - band.rest_length, 0.0)
        ax.plot(s * 100.0, ideal, "k--", lw=1.0, label="ideal k (l - rest)")
    ax.set_xlabel("stretch beyond the start [cm]")
    ax.set_ylabel("force along the band [N]")
    ax.set_title(title or "force along the band against the stretch")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
