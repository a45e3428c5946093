"""Live mode (``exoserve serve --viewer``): the viewer in a process of its own, fed the newest
plan of each arm.

The request path only stores a reference (:meth:`LiveViewer.tap`, a dictionary assignment);
a thread of the server wakes at most ``LIVE_HZ`` times a second and sends the newest plans
through a pipe to the viewer's process, which draws them (viser, the browser's socket, the
scene's bookkeeping: milliseconds a frame, none of it sharing the server's interpreter). They go
in the order the service made them, so the viewer's panel ends on the arm planned last.
"""

from __future__ import annotations

import itertools
import multiprocessing
import os
import sys
import threading
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

from exoserve.planning.plans import PlanResult
from exoserve.planning.targets import Target

# Plans forwarded to the viewer per second, at most (per arm, the newest).
LIVE_HZ = 10.0


def _run(conn: Connection, config: str | None, host: str, port: int, stale_after: float) -> None:
    """The viewer's process: draw every plan that arrives, until the pipe closes. Its standard
    output goes to standard error: the service's stdout carries only its JSON log lines, and
    viser prints a banner (the page's address) when it starts."""
    os.dup2(2, 1)  # what native code writes to fd 1
    sys.stdout = sys.stderr  # what Python code (viser's rich console) prints
    from exoserve.model.config import load_config
    from exoserve.stiffness.exoskeleton import Exoskeleton
    from exoserve.viewer.app import Viewer

    viewer = Viewer(
        Exoskeleton(load_config(config)), host=host, port=port, live=True, stale_after=stale_after
    )
    conn.send("ready")
    try:
        while True:
            try:
                items = conn.recv()
            except (EOFError, OSError):
                return
            for arm, q, target, res in items:
                viewer.show(arm, q, target, res)
    finally:
        viewer.close()


class LiveViewer:
    """The server's side of live mode: the viewer's process and the forwarding thread.

    Args:
        config: the parameter file of the service (None: the packaged one).
        host, port: where the viewer's page is served.
        stale_after: the age [s] at which the viewer shows the last plan as stale.
    """

    def __init__(self, config: str | Path | None, host: str, port: int, stale_after: float = 1.0) -> None:
        ctx = multiprocessing.get_context("spawn")  # a fresh interpreter: no inherited threads
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_run,
            args=(child, None if config is None else str(config), host, port, float(stale_after)),
            name="exoserve-viewer",
            daemon=True,
        )
        self._proc.start()
        child.close()
        # per arm: (the plan's number, the plan); the numbers order what is sent
        self._latest: dict[str, tuple[int, tuple[str, np.ndarray, Target, PlanResult]]] = {}
        self._count = itertools.count()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._forward, name="exoserve-viewer-feed", daemon=True)
        self._thread.start()

    def tap(self, arm: str, q: np.ndarray, target: Target, res: PlanResult) -> None:
        """Hand over a plan the service just made (on the request path: one assignment)."""
        self._latest[arm] = (next(self._count), (arm, q, target, res))  # next(): atomic
        self._wake.set()

    def _forward(self) -> None:
        period = 1.0 / LIVE_HZ
        ready = False
        while not self._stop.is_set():
            if not ready:  # the viewer builds its model first (about a second)
                if self._conn.poll(0.5):
                    ready = self._conn.recv() == "ready"
                continue
            if not self._wake.wait(0.5):
                continue
            self._wake.clear()
            taken = [self._latest.pop(arm, None) for arm in list(self._latest)]
            items = [item for _, item in sorted(t for t in taken if t is not None)]
            try:
                self._conn.send(items)
            except (OSError, ValueError):  # the viewer's process is gone
                return
            self._stop.wait(period)

    def close(self) -> None:
        self._stop.set()
        self._conn.close()
        self._proc.terminate()
        self._proc.join(timeout=2)
