"""Prometheus metrics of one app (its own registry, so several apps in one process do not collide)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import TYPE_CHECKING

from prometheus_client import CollectorRegistry, Counter, Histogram
from prometheus_client.core import GaugeMetricFamily
from prometheus_client.registry import Collector
from starlette.types import ASGIApp, Message, Receive, Scope, Send

if TYPE_CHECKING:
    from dexfactory.jobs.queue import JobQueue


class _QueueDepth(Collector):
    """Queue depths read from Redis at scrape time."""

    def __init__(self, queue: JobQueue) -> None:
        self.queue = queue

    def collect(self) -> Iterator[GaugeMetricFamily]:
        gauge = GaugeMetricFamily("dexfactory_queue_depth", "RQ jobs waiting per queue", labels=["queue"])
        try:
            for name, depth in self.queue.depths().items():
                gauge.add_metric([name], depth)
        except Exception:  # Redis down: the other metrics still scrape; /readyz reports the outage
            return
        yield gauge


class ApiMetrics:
    def __init__(self, queue: JobQueue) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "dexfactory_http_requests", "HTTP requests", ["method", "route", "status"], registry=self.registry
        )
        self.latency = Histogram(
            "dexfactory_http_request_duration_seconds",
            "HTTP request latency",
            ["method", "route"],
            buckets=(0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0),
            registry=self.registry,
        )
        self.jobs_created = Counter("dexfactory_jobs_created", "generation jobs created", registry=self.registry)
        self.jobs_cancelled = Counter("dexfactory_jobs_cancelled", "generation jobs cancelled", registry=self.registry)
        self.policies_created = Counter("dexfactory_policies_created", "training jobs created", registry=self.registry)
        self.registry.register(_QueueDepth(queue))


class MetricsMiddleware:
    """Counts and times every request by route template (``/jobs/{job_id}``, not the concrete path)."""

    def __init__(self, app: ASGIApp, metrics: ApiMetrics) -> None:
        self.app, self.metrics = app, metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        status = 500

        async def record_status(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
            await send(message)

        try:
            await self.app(scope, receive, record_status)
        finally:
            route = getattr(scope.get("route"), "path", "unmatched")
            self.metrics.requests.labels(scope["method"], route, str(status)).inc()
            self.metrics.latency.labels(scope["method"], route).observe(time.perf_counter() - start)
