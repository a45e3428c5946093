"""Write a parameter TOML with fitted values, marked *calibrated*; everything else unchanged.

The base file's text is kept line by line (its comments, the *assumed* notes of the values not
fitted); each fitted value's line is rewritten with a comment that says *CALIBRATED*, the date,
the data file and its SHA-256, the 95 % interval and the fit's RMS. The result loads with
``--config`` like any parameter file (and is checked on writing: it is parsed back).
"""

from __future__ import annotations

import datetime as _dt
import re
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from exoserve.errors import InputError
from exoserve.model.config import DEFAULT_CONFIG, ExoConfig, load_config

_KEY = re.compile(r"^(\s*)([A-Za-z_][A-Za-z0-9_]*)(\s*=\s*)([^#]*?)(\s*)(#.*)?$")


@dataclass(frozen=True)
class Change:
    """One fitted value: its table ("muscle", or a joint's name), key, TOML value and note."""

    table: str
    key: str
    value: str
    note: str


def base_text(path: str | Path | None) -> str:
    """The base parameter file's text (the packaged default when ``path`` is None)."""
    if path is None:
        return resources.files("exoserve.data").joinpath(DEFAULT_CONFIG).read_text("utf-8")
    return Path(path).read_text("utf-8")


def mark(source: str, sha256: str, interval: str, quality: str, date: str | None = None) -> str:
    """The note of a calibrated value."""
    day = date or _dt.date.today().isoformat()
    return f"CALIBRATED {day} from {Path(source).name} (sha256 {sha256[:16]}), {interval}, {quality}"


def apply(text: str, changes: list[Change], header: str) -> str:
    """``text`` with each change's line rewritten (in [muscle], or the [[joints]] entry whose
    name is the change's table), and ``header`` (comment lines) at the top.

    Raises:
        InputError: a change whose key is not in the base file.
    """
    out = [f"# {line}" if line else "#" for line in header.splitlines()]
    out.append("#")
    pending = {(c.table, c.key): c for c in changes}
    out.extend(_rewrite(line, table, pending) for table, line in _tables(text))
    if pending:
        missing = [f"{t}.{k}" for t, k in pending]
        raise InputError(f"the base parameter file has no {missing}")
    return "\n".join(out) + "\n"


def _tables(text: str) -> list[tuple[str, str]]:
    """(table, line) for every line of a parameter file's text: the table is ``muscle`` and
    the like, a [[joints]] entry's ``name``, or ``""`` above the first table."""
    out: list[tuple[str, str]] = []
    table = ""
    joint_lines: list[str] = []  # the current [[joints]] entry, held until its name is known

    def flush() -> None:
        name = None
        for line in joint_lines:
            m = _KEY.match(line)
            if m and m.group(2) == "name":
                name = m.group(4).strip().strip('"')
        out.extend((name or "", line) for line in joint_lines)
        joint_lines.clear()

    for line in text.splitlines():
        stripped = line.strip()
        if stripped.startswith("["):
            flush()
            table = "joints" if stripped.startswith("[[joints]]") else stripped.strip("[]").strip()
            if table == "joints":
                joint_lines.append(line)
            else:
                out.append((table, line))
            continue
        if table == "joints":
            joint_lines.append(line)
        else:
            out.append((table, line))
    flush()
    return out


def notes(text: str) -> dict[tuple[str, str], tuple[str, str]]:
    """(table, key) -> (value as written, its comment without ``#``) of every key of a
    parameter file's text; the table as in :class:`Change`."""
    found = {}
    for table, line in _tables(text):
        m = _KEY.match(line)
        if m:
            found[(table, m.group(2))] = (m.group(4).strip(), (m.group(6) or "").lstrip("#").strip())
    return found


def _rewrite(line: str, table: str, pending: dict) -> str:
    m = _KEY.match(line)
    if not m:
        return line
    change = pending.pop((table, m.group(2)), None)
    if change is None:
        return line
    return f"{m.group(1)}{m.group(2)}{m.group(3)}{change.value}  # {change.note}"


def write(path: str | Path, text: str) -> ExoConfig:
    """Write ``text`` to ``path`` and parse it back (a file that does not load is not left)."""
    p = Path(path)
    p.write_text(text, "utf-8")
    try:
        return load_config(p)
    except Exception:
        p.unlink(missing_ok=True)
        raise
