"""The lane processes' fork server: started early, it builds the service once for all lanes.

Lane processes (:mod:`exoserve.api.lane_process`) are forked from multiprocessing's fork
server: a fresh, single-threaded interpreter. Its preload (:mod:`exoserve.api.lane_preload`)
imports the service's modules, builds a :class:`~exoserve.api.service.Service` from the
worker's settings and plans a point of every kind, so a lane forked from it starts warm in
milliseconds and shares those pages with its siblings until it writes to them.

:func:`start` only spawns the server (it imports nothing heavy here): called before the worker
imports the service itself (``exoserve serve`` does, before its fail-fast check of the
parameter file), the fork server's imports and model run on the other core meanwhile, and the
lanes are ready about when the worker is. Whoever starts a lane first without it gets a fork
server too, whose preload then builds the service while the lane waits.

The settings reach the fork server in the variable :data:`SETTINGS_VARIABLE` (JSON, without the
API key: a lane never checks keys), read by the preload; a lane whose settings differ (a test
that builds several apps in one process) builds its own service.
"""

from __future__ import annotations

import json
import multiprocessing
import os
from typing import Any

PRELOAD = "exoserve.api.lane_preload"
SETTINGS_VARIABLE = "EXOSERVE_LANE_PRELOAD_SETTINGS"
# Where there is no fork server (Windows, macOS's default builds have one): spawn, which
# imports everything per lane.
HAVE_FORK_SERVER = "forkserver" in multiprocessing.get_all_start_methods()
CONTEXT: Any = multiprocessing.get_context("forkserver" if HAVE_FORK_SERVER else "spawn")
if HAVE_FORK_SERVER:
    CONTEXT.set_forkserver_preload([PRELOAD])


def settings_key(settings: Any) -> str:
    """The settings a lane's service depends on, as the fork server's preload gets them
    (JSON; the API key left out)."""
    return json.dumps(settings.model_dump(mode="json", exclude={"api_key", "api_key_file"}), sort_keys=True)


def running() -> bool:
    """Whether this process has a fork server that runs (not stopped, not dead: one that was
    killed is left for :func:`start` to replace)."""
    from multiprocessing import forkserver

    pid = getattr(getattr(forkserver, "_forkserver", None), "_forkserver_pid", None)
    if not pid:
        return False
    waitid = getattr(os, "waitid", None)
    if waitid is None:
        return True
    try:  # WNOWAIT: look without reaping it (multiprocessing reaps it when it starts a new one)
        return waitid(os.P_PID, pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is None
    except ChildProcessError:
        return False


def start(settings: Any) -> None:
    """Spawn the fork server now, if this process has none (or the one it had has died), with
    ``settings`` for its preload; returns at once (the preload runs in the server)."""
    if not HAVE_FORK_SERVER or running():
        return
    from multiprocessing import forkserver

    os.environ[SETTINGS_VARIABLE] = settings_key(settings)
    try:
        forkserver.ensure_running()
    finally:
        os.environ.pop(SETTINGS_VARIABLE, None)
