"""Prometheus metrics (prometheus-client) of one worker process: ``GET /metrics``.

* ``exoserve_http_request_seconds{route, method, status}``: latency of each HTTP request, by
  route template (``/v1/plan``, not the raw path, so the label set stays small);
* ``exoserve_stream_message_seconds{outcome}``: time to answer one stream message
  (``plan`` or ``error``);
* ``exoserve_plans_total{status, stiffness_model, source}``: plan statuses of single plans, stream
  messages and trajectory points.

The HTTP latencies are recorded by :class:`exoserve.api.middleware.AccessLog` (with the request
id and the access line, from the same timing). Each worker process keeps its own registry: with
several workers a scrape sees the worker it reached (scrape each, or run one worker per replica;
docs/deploy.md).
"""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Histogram, generate_latest
from prometheus_client.exposition import CONTENT_TYPE_LATEST

# Latency buckets [s]: a plan is about a millisecond over HTTP, a trajectory up to seconds.
BUCKETS = (0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 30.0)
CONTENT_TYPE = CONTENT_TYPE_LATEST


class Metrics:
    """The registry and the instruments of one application."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry()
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

    def count_plan(self, status: str, model: str, source: str, n: int = 1) -> None:
        self.plans.labels(status, model, source).inc(n)

    def exposition(self) -> bytes:
        return generate_latest(self.registry)
