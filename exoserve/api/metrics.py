"""Prometheus metrics (prometheus-client) of one worker process: ``GET /metrics``.

* ``exoserve_http_request_seconds{route, method, status}``: latency of each HTTP request, by
  route template (``/v1/plan``, not the raw path, so the label set stays small);
* ``exoserve_stream_message_seconds{outcome}``: time to answer one stream message
  (``plan`` or ``error``);
* ``exoserve_plans_total{status, stiffness_model, source}``: plan statuses of single plans, stream
  messages and trajectory points;
* ``exoserve_build_info{version, commit}``: always 1, the version and the source commit
  (:func:`build_commit`);
* ``exoserve_realtime_loop``: 1 while the event loop's thread runs under the real-time policy
  (:mod:`exoserve.api.realtime`), else 0; ``exoserve_realtime_loop_state_info{setting,
  policy, reason}`` says why, and ``exoserve_realtime_loop_demotions`` how often its CPU budget put it
  back to the normal policy;
* the standard ``process_*`` series (CPU seconds, resident memory, open files, start time) of
  this worker.

Following the Prometheus conventions, no ``*_created`` series are exported (prometheus-client's
``disable_created_metrics``: they double the series for a timestamp nobody scrapes for).

The HTTP latencies are recorded by :class:`exoserve.api.middleware.AccessLog` (with the request
id and the access line, from the same timing). Each worker process keeps its own registry: with
several workers a scrape sees the worker it reached (scrape each, or run one worker per replica;
docs/deploy.md).
"""

from __future__ import annotations

import os
import subprocess
from functools import cache
from pathlib import Path

from prometheus_client import (
    CollectorRegistry,
    Counter,
    Gauge,
    Histogram,
    Info,
    ProcessCollector,
    disable_created_metrics,
    generate_latest,
)
from prometheus_client.exposition import CONTENT_TYPE_LATEST

from exoserve import __version__
from exoserve.api.realtime import RealtimeLoop

# Process-wide in prometheus-client: no *_created series (Prometheus conventions).
disable_created_metrics()

# The variable that names the source commit of a build (the Docker image sets it from its
# COMMIT build argument); elsewhere the commit comes from git, where the package is a checkout.
COMMIT_VARIABLE = "EXOSERVE_BUILD_COMMIT"

# Latency buckets [s]: a plan is about a millisecond over HTTP, a trajectory up to seconds.
BUCKETS = (0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 30.0)
CONTENT_TYPE = CONTENT_TYPE_LATEST


class Metrics:
    """The registry and the instruments of one application."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        ProcessCollector(registry=self.registry)
        Info("exoserve_build", "version and source commit of this service", registry=self.registry).info(
            {"version": __version__, "commit": build_commit()}
        )
        self.http = Histogram(
            "exoserve_http_request_seconds",
            "HTTP request latency [s] by route template, method and status",
            ("route", "method", "status"),
            buckets=BUCKETS,
            registry=self.registry,
        )
        self.stream = Histogram(
            "exoserve_stream_message_seconds",
            "time to answer one stream message [s]",
            ("outcome",),
            buckets=BUCKETS,
            registry=self.registry,
        )
        self.plans = Counter(
            "exoserve_plans",
            "plans by status, stiffness model and source (plan, stream, trajectory)",
            ("status", "stiffness_model", "source"),
            registry=self.registry,
        )

        self.realtime = Gauge(
            "exoserve_realtime_loop",
            "1 while the event loop's thread runs SCHED_RR (realtime_loop), else 0",
            registry=self.registry,
        )
        self.realtime_info = Info(
            "exoserve_realtime_loop_state",
            "the realtime_loop setting, the event loop thread's policy and why",
            registry=self.registry,
        )
        self.realtime_demotions = Gauge(
            "exoserve_realtime_loop_demotions",
            "times the event loop went back to the normal policy over its CPU budget "
            "(realtime_loop_cpu_share) since the worker started",
            registry=self.registry,
        )

    def report_realtime(self, state: RealtimeLoop) -> None:
        """The event loop's policy now (called at start-up and on every change)."""
        self.realtime.set(1.0 if state.in_effect else 0.0)
        self.realtime_info.info({"setting": state.setting, "policy": state.policy, "reason": state.reason})
        self.realtime_demotions.set(state.demotions)

    def count_plan(self, status: str, model: str, source: str, n: int = 1) -> None:
        self.plans.labels(status, model, source).inc(n)

    def exposition(self) -> bytes:
        return generate_latest(self.registry)


@cache
def build_commit() -> str:
    """The source commit this service runs: ``EXOSERVE_BUILD_COMMIT`` where set (the Docker
    image's), else ``git rev-parse HEAD`` of the checkout the package is in, else ``unknown``."""
    commit = os.environ.get(COMMIT_VARIABLE, "").strip()
    if commit:
        return commit
    root = Path(__file__).resolve().parents[2]
    if not (root / ".git").exists():
        return "unknown"
    try:
        out = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() or "unknown"
