"""The calibration CSV formats, read and checked (docs/calibration.md).

Every row is kept or refused with a message naming its line: nothing is dropped silently
(``--drop-outliers`` is explicit and lists what it drops, see :mod:`exoserve.calibration.fit`).

Muscle rows (a test rig: one muscle, or a bundle of ``muscles`` in parallel)::

    pressure_kpa, contraction_m, force_n[, muscles][, branch]

Joint rows (one antagonistic joint held at angles, both bundles pressurised)::

    q_deg, pa_kpa, pb_kpa, torque_nm[, direction]

``branch`` is ``rising`` or ``falling`` (the pressure's direction, for the hysteresis band);
``direction`` is +1 or -1 (the way the joint was approaching, for the friction band).
"""

from __future__ import annotations

import csv
import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from exoserve.errors import InputError


class CalibrationDataError(InputError):
    """Calibration data that cannot be fitted as given; the message says what to fix."""


MUSCLE_COLUMNS = ("pressure_kpa", "contraction_m", "force_n")
JOINT_COLUMNS = ("q_deg", "pa_kpa", "pb_kpa", "torque_nm")


@dataclass(frozen=True)
class Table:
    """Checked columns of a calibration CSV.

    Attributes:
        columns: name -> (n,) float array (``branch`` as +1 rising / -1 falling / 0 none).
        lines: (n,) the CSV line number of each row (1 = the header), for messages.
        source: where the data came from (a path, or ``<memory>``).
        sha256: hex digest of the file's bytes (empty for in-memory data).
    """

    columns: dict[str, np.ndarray]
    lines: np.ndarray
    source: str
    sha256: str

    def __len__(self) -> int:
        return int(self.lines.size)

    def subset(self, keep: np.ndarray) -> Table:
        """The rows where ``keep`` (a boolean mask) is True."""
        return Table(
            {k: v[keep] for k, v in self.columns.items()}, self.lines[keep], self.source, self.sha256
        )


def read_csv(path: str | Path, required: tuple[str, ...], optional: tuple[str, ...]) -> Table:
    """Read a calibration CSV with a header row; numbers only (``branch`` may be a word).

    Raises:
        CalibrationDataError: unreadable file, missing or unknown columns, a non-number,
            NaN or Infinity (naming the line and column).
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise CalibrationDataError(f"cannot read {p}: {exc.strerror}") from None
    text = raw.decode("utf-8-sig", errors="replace")
    rows = [
        r
        for r in csv.reader(
            line for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")
        )
    ]
    if not rows:
        raise CalibrationDataError(f"{p}: empty file; the first row must name the columns {list(required)}")
    header = [h.strip() for h in rows[0]]
    twice = sorted({h for h in header if header.count(h) > 1})
    if twice:  # (its values went into one list twice as long: a broadcast error)
        raise CalibrationDataError(f"{p}: column(s) {twice} given more than once; the header has {header}")
    missing = [c for c in required if c not in header]
    if missing:
        raise CalibrationDataError(f"{p}: missing column(s) {missing}; the header has {header}")
    unknown = [c for c in header if c not in required + optional]
    if unknown:
        raise CalibrationDataError(
            f"{p}: unknown column(s) {unknown}; allowed: {list(required + optional)} (units in the names)"
        )
    return parse_rows(rows[1:], header, str(p), hashlib.sha256(raw).hexdigest())


def parse_rows(rows: list[list[str]], header: list[str], source: str = "<memory>", sha256: str = "") -> Table:
    """Columns of floats from string rows (line 2 is the first data row)."""
    values: dict[str, list[float]] = {h: [] for h in header}
    lines = []
    for i, row in enumerate(rows):
        line = i + 2
        if len(row) != len(header):
            raise CalibrationDataError(
                f"{source} line {line}: {len(row)} fields, the header has {len(header)}"
            )
        for name, cell in zip(header, row, strict=True):
            cell = cell.strip()
            if name == "branch":
                word = cell.lower()
                if word not in ("rising", "falling", ""):
                    raise CalibrationDataError(
                        f"{source} line {line}: branch must be 'rising' or 'falling', got {cell!r}"
                    )
                values[name].append(1.0 if word == "rising" else -1.0 if word == "falling" else 0.0)
                continue
            try:
                v = float(cell)
            except ValueError:
                raise CalibrationDataError(
                    f"{source} line {line}: {name} is not a number: {cell!r}"
                ) from None
            if not math.isfinite(v):
                raise CalibrationDataError(
                    f"{source} line {line}: {name} is NaN or Infinity; measure it again or delete the row"
                )
            values[name].append(v)
        lines.append(line)
    return Table(
        {k: np.array(v, dtype=float) for k, v in values.items()}, np.array(lines, dtype=int), source, sha256
    )


def reject_first(table: Table, bad: np.ndarray, values: np.ndarray, message: str) -> None:
    """Raise naming the first row where ``bad`` holds: ``"<file> line N: " + message``, with
    that row's value formatted into ``message``'s ``{}`` if it has one.

    Raises:
        CalibrationDataError: when any row is bad.
    """
    rows = np.flatnonzero(bad)
    if rows.size:
        i = int(rows[0])
        raise CalibrationDataError(f"{table.source} line {table.lines[i]}: {message.format(values[i])}")


def check_pressures(table: Table, names: tuple[str, ...], p_max: float, units_ok: bool) -> None:
    """Pressures [kPa] >= 0, within 1.5x the supply maximum, and not bar or psi in disguise.

    Raises:
        CalibrationDataError: naming the first offending line.
    """
    for name in names:
        v = table.columns[name]
        advice = "give gauge pressure in kPa (0 = atmospheric)"
        reject_first(table, v < 0.0, v, f"{name} = {{:g}} kPa is negative; {advice}")
        top = float(v.max()) if v.size else 0.0
        if top > 1.5 * p_max:
            raise CalibrationDataError(
                f"{table.source}: {name} reaches {top:g} kPa, beyond 1.5x the supply maximum "
                f"{p_max:g} kPa: Pa given as kPa?"
            )
        if not units_ok and 0.0 < top <= 0.15 * p_max:
            raise CalibrationDataError(
                f"{table.source}: {name} reaches only {top:g} kPa: bar or psi given as kPa? "
                f"({p_max:g} kPa = {p_max / 100:g} bar = {p_max / 6.894757:.0f} psi); multiply "
                "bar by 100 or psi by 6.895, or pass --units-ok if these are kPa"
            )


def check_contractions(table: Table, name: str, nominal_length: float) -> None:
    """Contractions [m] in [0, 0.5 Ln): a PAM shortens by at most about a third of its length.

    Raises:
        CalibrationDataError: mm given as m, negative or beyond the physical range.
    """
    v = table.columns[name]
    advice = "contraction is the shortening from the nominal length"
    reject_first(table, v < 0.0, v, f"{name} = {{:g}} m is negative: {advice}")
    top = float(v.max()) if v.size else 0.0
    if top >= 1.0:
        raise CalibrationDataError(f"{table.source}: {name} reaches {top:g}: mm given as m? (divide by 1000)")
    if top >= 0.5 * nominal_length:
        raise CalibrationDataError(
            f"{table.source}: {name} reaches {top:g} m, half the nominal length "
            f"{nominal_length:g} m or more, beyond what a pneumatic muscle contracts"
        )


def check_enough(table: Table, n_params: int, what: str) -> None:
    """At least 3 rows per fitted parameter (and more rows than parameters by 3)."""
    need = max(3 * n_params, n_params + 3)
    if len(table) < need:
        raise CalibrationDataError(
            f"{table.source}: {len(table)} rows for {n_params} parameters ({what}); need at least {need}"
        )
