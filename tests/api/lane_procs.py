"""The processes of a test server (a real `exoserve serve`): its fork server and lanes, found
through /proc (Linux) by parent and name, so that a test acts on its own server's only."""

from __future__ import annotations

import os
from pathlib import Path


def _stat(pid: int) -> tuple[int, str] | None:
    """(parent pid, name) of a process, or None if it has gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    name = text[text.index("(") + 1 : text.rindex(")")]
    return int(text[text.rindex(")") + 2 :].split()[1]), name


def children(pid: int) -> list[int]:
    """The processes whose parent is ``pid``."""
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            st = _stat(int(entry))
            if st is not None and st[0] == pid:
                out.append(int(entry))
    return out


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def fork_server(server_pid: int) -> int | None:
    """The lanes' fork server of the server process ``server_pid`` (its one worker)."""
    for pid in children(server_pid):
        if "multiprocessing.forkserver" in cmdline(pid):
            return pid
    return None


def lanes(fork_server_pid: int) -> dict[str, int]:
    """The lane processes forked from ``fork_server_pid``: name (``exo-interactive``,
    ``exo-stream-0``, ...) -> pid."""
    out = {}
    for pid in children(fork_server_pid):
        st = _stat(pid)
        if st is not None and st[1].startswith("exo-"):
            out[st[1]] = pid
    return out
