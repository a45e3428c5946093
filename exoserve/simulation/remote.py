"""The render controller's session in a live service's stream (``exoserve simulate --service``).

:class:`StreamSession` is a :class:`~exoserve.simulation.controllers.RemoteSession`: each frame
the simulation's ``Render`` makes (:class:`exoserve.planning.render.Frame`) goes as one message
of ``/v1/plan/stream`` with ``render`` (robot frame; docs/api.md) and the answer's pressures
[kPa], the valves' command, come back with the plan's status. The session is opened anew
(``render.restart``, ``render.posture`` the start posture) at each run's first frame. A
WebSocket client (``websockets``), no web framework.
"""

from __future__ import annotations

import json
import time
from typing import Any

import numpy as np

from exoserve.planning.render import Frame
from exoserve.planning.targets import BandTarget


class SessionRefused(RuntimeError):
    """The service answered a frame with an error (its status and detail)."""


def _floats(v: Any) -> list[float]:
    return [float(x) for x in np.asarray(v, dtype=float).ravel()]


def band_message(target: BandTarget) -> dict:
    """A band target as a message's ``target`` (robot frame): anchor [m], stiffness [N/m], rest
    length [m]."""
    out: dict[str, Any] = {
        "kind": "band",
        "anchor": _floats(target.anchor),
        "stiffness": float(target.stiffness),
        "along": target.along,
    }
    if target.rest_length is not None:
        out["rest_length"] = float(target.rest_length)
    return out


class StreamSession:
    """A rendering session on ``url``'s stream (``http://host:port``) for ``target`` on ``arm``.

    Args:
        url: the service.
        target: the band.
        arm: ``right`` or ``left``.
        api_key: sent as ``X-API-Key`` (None: none).
        realtime: each frame leaves at its t on the wall clock (counted from the run's first
            frame); else as soon as the last is answered.
        timeout: seconds to open the stream and for each answer.
    """

    def __init__(
        self,
        url: str,
        target: BandTarget,
        arm: str = "right",
        api_key: str | None = None,
        realtime: bool = False,
        timeout: float = 60.0,
    ) -> None:
        from websockets.sync.client import connect

        ws_url = url.rstrip("/").replace("http://", "ws://").replace("https://", "wss://") + "/v1/plan/stream"
        headers = {"X-API-Key": api_key} if api_key else None
        self._ws = connect(ws_url, additional_headers=headers, open_timeout=timeout, max_size=2**22)
        self.target, self.arm, self.realtime, self.timeout = band_message(target), arm, realtime, timeout
        self._start: list[float] | None = None
        self._clock: float | None = None
        self._id = 0

    def close(self) -> None:
        self._ws.close()

    def open(self, start: np.ndarray) -> None:
        """The next frame opens the session anew at the start posture [rad]."""
        self._start, self._clock = _floats(start), None

    def step(self, frame: Frame) -> tuple[np.ndarray, np.ndarray, str, str | None]:
        """One frame as one message: (pa, pb) [kPa], the status and, for a ``rate_limited``
        answer, the status before the valves' cap (``uncapped_status``, else None).

        Raises:
            SessionRefused: the service answered with an error."""
        intent = frame.intent
        part: dict[str, Any] = {}
        if frame.qd is not None:
            part["qd"] = _floats(frame.qd)
        if intent is not None:
            if intent.velocity is not None:
                part["hand_velocity"] = _floats(intent.velocity)
            part["hand_acceleration"] = _floats(intent.acceleration)
            part["intent_t"] = float(intent.t)
        if frame.injected is not None:
            part["injected_energy"] = float(frame.injected)
        if self._start is not None:
            part["posture"], part["restart"] = self._start, True
            self._start = None
        self._id += 1
        msg = {
            "id": self._id,
            "arm": self.arm,
            "frame": "robot",
            "q": _floats(frame.q),
            "t": float(frame.t),
            "target": self.target,
            "render": part,
        }
        if self.realtime:
            now = time.monotonic()
            if self._clock is None:
                self._clock = now - frame.t
            wait = self._clock + frame.t - now
            if wait > 0:
                time.sleep(wait)
        self._ws.send(json.dumps(msg))
        answer = json.loads(self._ws.recv(timeout=self.timeout))
        if "error" in answer:
            raise SessionRefused(f"{answer.get('status_code')}: {answer['error'].get('detail')}")
        pa, pb = np.array(answer["pressure_a"], float), np.array(answer["pressure_b"], float)
        return pa, pb, answer["status"], answer.get("uncapped_status")
