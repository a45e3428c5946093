"""What a WebGL player's plans cost in a real browser: the jslib stream
(clients/unity/Runtime/Plugins/WebGL/ExoserveWebSocket.jslib, in headless chromium through
clients/unity/Tests~/WebGLStream/harness.html) against HTTP (the browser's fetch, POST /v1/plan,
what UnityWebRequest does in a WebGL player), one plan in flight at a time as PlanSession sends
them, against a live service with its default plan deadline.

Each plan is the sample's band (J1 swinging), objective smooth: on the stream with `t` (the
stream plans from its last answer); over HTTP with that answer as `previous` (as the session
sends it). Round trip [ms]: from the send to the answer's callback (performance.now(), in the
page). --load K adds K client threads posting /v1/plan in a loop (the interactive lane busy, as
when a lab's scripts share the service). Blocks of 50 alternate between the two paths.

Run: python bench/bench_webgl_stream.py [--plans 400] [--load 0]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from tests.conftest import start_server, stop_server  # noqa: E402
from tests.test_unity_webgl import HERE, JSLIB, _js, _page, _serve_page  # noqa: E402
from tests.test_viewer import _browser  # noqa: E402

BLOCK = 50
# One block in the page: a[0] the path ("stream" or "http"), a[1] the socket id or the URL,
# a[2] how many, a[3] the first t [s]; returns [[round trip ms, status], ...].
RUN = """
const out = [];
let previous = window.lastAnswer || null;
for (let i = 0; i < a[2]; i++) {
  const t = a[3] + 0.011 * i;
  const body = {frame: 'unity', q: [0.7 + 0.3 * Math.sin(t * Math.PI), 0.26, 0.78, 0.17],
                target: {kind: 'band', anchor: [0.25, -0.75, 0.35], stiffness: 90}, objective: 'smooth'};
  let answer;
  const t0 = performance.now();
  if (a[0] === 'stream') {
    body.t = t;
    const from = exo.events.length;
    if (exo.send(a[1], JSON.stringify(body), 10000) !== 0) throw new Error('stream not open');
    const e = await exo.next(from, e => e.id === a[1], 20000);
    if (e.kind !== 'message') throw new Error('stream closed: ' + JSON.stringify(e));
    answer = JSON.parse(e.text);
  } else {
    if (previous) body.previous = previous;
    const r = await fetch(a[1], {method: 'POST', headers: {'Content-Type': 'application/json'},
                                 body: JSON.stringify(body)});
    answer = await r.json();
  }
  out.push([performance.now() - t0, answer.status || ('error ' + JSON.stringify(answer).slice(0, 80))]);
  if (answer.pressure_a) previous = {pressure_a: answer.pressure_a, pressure_b: answer.pressure_b};
}
window.lastAnswer = previous;
return out;
"""


def _load(url: str, stop: threading.Event) -> None:
    import httpx

    body = {
        "q": [0.7, 0.26, 0.78, 0.17],
        "target": {"kind": "band", "anchor": [0.25, -0.75, 0.35], "stiffness": 90},
        "frame": "unity",
        "objective": "smooth",
    }
    with httpx.Client(timeout=30) as c:
        while not stop.is_set():
            try:
                c.post(url + "/v1/plan", json=body)
            except httpx.HTTPError:
                pass


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plans", type=int, default=400, help="plans per path")
    ap.add_argument("--load", type=int, default=0, help="client threads posting /v1/plan meanwhile")
    args = ap.parse_args()
    from exoserve.api.settings import ServiceSettings

    deadline = ServiceSettings.model_fields["plan_deadline_ms"].default
    folder = Path(tempfile.mkdtemp(prefix="webgl-bench-"))
    shutil.copy(HERE / "harness.html", folder / "harness.html")
    shutil.copy(JSLIB, folder / "ExoserveWebSocket.jslib")
    page, origin = _serve_page(folder)
    proc, url = start_server("--cors-origins", origin, env={"EXOSERVE_PLAN_DEADLINE_MS": str(deadline)})
    stop = threading.Event()
    loaders = [threading.Thread(target=_load, args=(url, stop), daemon=True) for _ in range(args.load)]
    driver = _browser()
    samples: dict[str, list] = {"stream": [], "http": []}
    try:
        _page(driver, origin)
        sid = _js(
            driver,
            "const id = exo.connect(a[0], 10000);"
            "const e = await exo.next(0, e => e.id === id, 20000);"
            "if (e.kind !== 'open') throw new Error(JSON.stringify(e)); return id;",
            url.replace("http://", "ws://") + "/v1/plan/stream",
        )
        for t in loaders:
            t.start()
        t0 = 1.0
        while min(len(v) for v in samples.values()) < args.plans:
            for path, target in (("stream", sid), ("http", url + "/v1/plan")):
                samples[path] += _js(driver, RUN, path, target, BLOCK, t0)
                t0 += 0.011 * BLOCK
    finally:
        stop.set()
        driver.quit()
        stop_server(proc)
        page.shutdown()
        shutil.rmtree(folder, ignore_errors=True)
    print(f"plan deadline {deadline} ms, {args.load} loading client threads, {args.plans} plans per path")
    print(f"{'path':8} {'n':>5} {'median ms':>10} {'p99 ms':>8} {'max ms':>8} {'> deadline':>11}  statuses")
    for path, rows in samples.items():
        ms = np.array([r[0] for r in rows[: args.plans]])
        statuses: dict[str, int] = {}
        for r in rows[: args.plans]:
            statuses[r[1]] = statuses.get(r[1], 0) + 1
        late = int((ms > deadline).sum())
        print(
            f"{path:8} {ms.size:5d} {np.median(ms):10.2f} {np.percentile(ms, 99):8.2f} {ms.max():8.2f}"
            f" {late:5d} ({100 * late / ms.size:.1f} %)  {json.dumps(statuses)}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
