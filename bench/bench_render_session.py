"""The stream's rendering session against a plain stream message: round trips on a live server.

Run: python bench/bench_render_session.py URL  (e.g. http://127.0.0.1:8000, an `exoserve serve`
already running; a quiet machine gives the figures that mean something). Prints the median and
p99 of each message's round trip [us]: a plain plan at q, and a rendering-session frame (its
state to the lane and back, the valves' model, the reference posture, the feedforward, the lead).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from websockets.sync.client import connect

sys.path.insert(0, str(Path(__file__).resolve().parent))
from timing import row, sample  # noqa: E402

Q = [0.7, 0.26, 0.78, 0.17]
BAND = {"kind": "band", "anchor": [0.35, -0.25, -0.75], "stiffness": 100.0, "rest_length": 0.3}
FRAME = 1 / 90  # s


def main(url: str, n: int = 300) -> None:
    ws_url = url.rstrip("/").replace("http://", "ws://") + "/v1/plan/stream"
    with connect(ws_url, open_timeout=60) as ws:

        def ask(msg: dict) -> dict:
            ws.send(json.dumps(msg))
            answer = json.loads(ws.recv(timeout=60))
            if "error" in answer:
                raise RuntimeError(answer["error"])
            return answer

        print(row("plain stream message", sample(lambda: ask({"q": Q, "target": BAND}), n)))
        clock = [0.0]
        render = {"hand_velocity": [0.0, 0.0, 0.3], "hand_acceleration": [0.0, 0.0, 0.0]}

        def frame() -> None:
            clock[0] += FRAME
            ask({"q": Q, "target": BAND, "t": clock[0], "render": render})

        print(row("rendering-session frame", sample(frame, n)))


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: bench_render_session.py URL")
    main(sys.argv[1])
