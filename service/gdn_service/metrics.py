"""Prometheus metrics of one service process (`GET /metrics`): requests, latencies, in flight.

Each app gets its own registry, so several apps (tests) can live in one process.
"""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram

STAGES = ("preprocess", "encode", "denoise", "guidance", "filter", "total")
_BUCKETS = (0.005, 0.01, 0.02, 0.03, 0.05, 0.08, 0.1, 0.2, 0.3, 0.5, 1.0, 2.0, 5.0)


class ServiceMetrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "gdn_requests",
            "HTTP requests by route and status",
            ["route", "status"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "gdn_request_seconds",
            "Request latency by route",
            ["route"],
            buckets=_BUCKETS,
            registry=self.registry,
        )
        self.stage = Histogram(
            "gdn_stage_seconds",
            "Grasp pipeline latency by stage",
            ["stage"],
            buckets=_BUCKETS,
            registry=self.registry,
        )
        self.in_flight = Gauge(
            "gdn_in_flight",
            "Grasp requests admitted: their body being read, computed or answered",
            registry=self.registry,
        )
        self.rejected_busy = Counter(
            "gdn_rejected_busy",
            "Requests answered 503 at the concurrency limit",
            registry=self.registry,
        )
