"""The Unity session's slew against a live service (clients/unity/Tests~/Slew/SlewRun.cs under
Mono): PlanSession over the stream with the package's defaults (objective smooth, SafePressure
0 kPa, MaxRate from /v1/model), the hand moving (J1 +-0.3 rad at 0.5 Hz), ~90 frames a second.

Scenarios, each a fresh service on a port of --port's range (the service's default deadline
unless said):
  healthy     20 s: "start" (the first 5 s: connect, the ramp leaving Safe), "moving" (15 s)
  deadline-3  --plan-deadline-ms 3 (timeouts forced): 15 s
  kill        4 s, kill -9, restart on the same port, 8 s more ("restarted")
  stop        SafeAfterSeconds 2 s: SIGSTOP 0.8 s (the stream times out and reconnects while
              the command holds: the first message after it carries previous and t), 6 s more
  nginx       two replicas behind deploy/nginx/exoserve.conf, SafeAfterSeconds 5 s: 4 s, the
              replica carrying the stream killed (-9), 6 s more ("failover")
  rendering   as healthy, in the service's rendering session (SessionOptions.RenderingSession),
              twice: with the package's RenderingLead (the lead bounded by the valves' modelled
              pressure: the worst step is that pressure's) and with RenderingLead false (the
              command bounded at MaxRate x dt, which cuts the lead's steps)

Per phase: frames, the share following the plan (Plan or Slewing) after the phase's first
second, the worst command step against its bound (MaxRate x dt; in a lead-bound rendering
session while the command follows a plan, MaxRate x (dt + 2 tau); excess <= 0: never faster),
the largest step and its bound, statuses, and what the first message of each stream carried.

Run: python bench/bench_unity_slew.py [--port 18400] [--only healthy,kill]
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from tests.conftest import start_server, stop_server  # noqa: E402
from tests.unity_slew import SlewProcess, build  # noqa: E402


def _default_deadline_env() -> dict[str, str]:
    """The service's own plan deadline (the tests' servers use a generous one)."""
    from exoserve.api.settings import ServiceSettings

    return {"EXOSERVE_PLAN_DEADLINE_MS": str(ServiceSettings.model_fields["plan_deadline_ms"].default)}


def _sleep_frames(run: SlewProcess, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            run.seen.append(run.lines.get(timeout=0.1))
        except Exception:  # noqa: BLE001 - queue.Empty
            pass


def healthy(exe: Path, port: int) -> dict:
    proc, url = start_server(env=_default_deadline_env(), port=port)
    run = SlewProcess(exe, url)
    try:
        _sleep_frames(run, 5)
        run.send("phase moving")
        _sleep_frames(run, 15)
        return run.finish()
    finally:
        run.kill()
        stop_server(proc)


def rendering(exe: Path, port: int) -> dict:
    proc, url = start_server(env=_default_deadline_env(), port=port)
    out: dict = {}
    try:
        for label, extra in (("lead", ()), ("no-lead", ("no-lead",))):
            run = SlewProcess(exe, url, "rendering", *extra)
            try:
                _sleep_frames(run, 5)
                run.send(f"phase moving-{label}")
                _sleep_frames(run, 15)
                summary = run.finish()
            finally:
                run.kill()
            if not out:
                out = summary
            else:
                out["phases"].update(summary["phases"])
        return out
    finally:
        stop_server(proc)


def deadline_3(exe: Path, port: int) -> dict:
    proc, url = start_server("--plan-deadline-ms", "3", port=port)
    run = SlewProcess(exe, url)
    try:
        _sleep_frames(run, 15)
        return run.finish()
    finally:
        run.kill()
        stop_server(proc)


def kill(exe: Path, port: int) -> dict:
    proc, url = start_server(env=_default_deadline_env(), port=port)
    run = SlewProcess(exe, url)
    try:
        _sleep_frames(run, 4)
        run.send("phase killed")
        proc.kill()
        proc.wait(timeout=30)
        _sleep_frames(run, 1)
        proc, _ = start_server(env=_default_deadline_env(), port=port)
        run.send("phase restarted")
        _sleep_frames(run, 8)
        return run.finish()
    finally:
        run.kill()
        if proc.poll() is None:
            stop_server(proc)


def stop(exe: Path, port: int) -> dict:
    proc, url = start_server(env=_default_deadline_env(), port=port)
    run = SlewProcess(exe, url, "safe-after", "2")
    try:
        _sleep_frames(run, 4)
        run.send("phase stopped")
        os.kill(proc.pid, signal.SIGSTOP)
        try:
            _sleep_frames(run, 0.8)
        finally:
            os.kill(proc.pid, signal.SIGCONT)
        _sleep_frames(run, 6)
        return run.finish()
    finally:
        run.kill()
        stop_server(proc)


def failover(exe: Path, port: int) -> dict:
    from tests.test_deploy import _start_nginx, nginx_binary, nginx_config
    from tests.test_unity_sample import _stream_plans

    nginx = nginx_binary()
    assert nginx, "nginx is missing: scripts/ensure-nginx installs Debian's"
    replicas = [start_server(env=_default_deadline_env(), port=port + 1 + i) for i in range(2)]
    url = f"http://127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as folder:
        main = nginx_config(Path(folder), [u.removeprefix("http://") for _, u in replicas], port)
        gateway = _start_nginx(nginx, Path(folder), main, url)
        run = SlewProcess(exe, url, "safe-after", "5")
        try:
            _sleep_frames(run, 3)
            before = [_stream_plans(u) for _, u in replicas]
            _sleep_frames(run, 1)
            after = [_stream_plans(u) for _, u in replicas]
            carrying = next(i for i in range(2) if after[i] > before[i])
            run.send("phase failover")
            replicas[carrying][0].kill()
            _sleep_frames(run, 6)
            return run.finish()
        finally:
            run.kill()
            gateway.terminate()
            gateway.wait(timeout=10)
            for proc, _ in replicas:
                if proc.poll() is None:
                    stop_server(proc)


SCENARIOS = {
    "healthy": healthy,
    "deadline-3": deadline_3,
    "kill": kill,
    "stop": stop,
    "nginx": failover,
    "rendering": rendering,
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--port", type=int, default=18400, help="the services' port (default 18400)")
    ap.add_argument("--only", default=",".join(SCENARIOS), help="scenarios, comma-separated")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        exe = build(Path(tmp))
        for name in args.only.split(","):
            summary = SCENARIOS[name](exe, args.port)
            print(
                f"== {name}: MaxRate {summary['max_rate']:g} kPa/s (from /v1/model: "
                f"{summary['max_rate_from_service']}), gentle ramp {summary['safe_ramp']:g} kPa/s, "
                f"{summary['connections']} stream(s)"
            )
            for phase, f in summary["phases"].items():
                share = f["following_fraction"]
                print(
                    f"  {phase:10s} frames {f['frames']:5d}  following after 1 s "
                    f"{f['following_after_first_second']}/{f['frames_after_first_second']}"
                    f" = {100 * share:5.1f} %  (Plan {f['plan']}, Slewing {f['slewing']}, Ramp {f['ramp']},"
                    f" Hold {f['hold']}, Safe {f['safe']})"
                )
                print(
                    f"  {'':10s} worst command step - its bound {f['worst_excess_kpa']:+.3f} kPa "
                    f"(largest step "
                    f"{f['worst_step_kpa']:.2f} kPa of {f['worst_step_bound_kpa']:.2f} allowed); statuses: "
                    f"timed_out {f['timed_out']}, rate_limited {f['rate_limited']}, other {f['other_status']}"
                    f" of {f['answered']} answers"
                )
                lead = float(f["worst_lead_excess_kpa"])  # (C#'s JSON writes -Infinity as a string)
                if lead != float("-inf"):
                    print(
                        f"  {'':10s} lead bounded by the valves' model: worst |command - model| - "
                        f"MaxRate*tau_v {lead:+.3f} kPa"
                    )
                print(
                    f"  {'':10s} commands as answered {f['as_answered']} of {f['frames']} frames; command "
                    f"steps beyond MaxRate*dt {f['steps_beyond_max_rate']}"
                )
                print(
                    f"  {'':10s} first messages {f['first_messages']} (with previous "
                    f"{f['first_with_previous']}); 0-kPa previous {f['zero_previous']}; without t "
                    f"{f['without_t']}; t not increasing {f['t_not_increasing']}"
                )


if __name__ == "__main__":
    main()
