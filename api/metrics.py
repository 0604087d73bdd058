"""Prometheus metrics of one service, in a registry of its own (two apps in one process keep their counts apart).

Requests are counted as they are served; rounds, frames, closed episodes, open sessions and the batcher's figures
are read from the engine and the session manager when ``/metrics`` is scraped, so neither has to know about metrics.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

from fastapi import Request
from prometheus_client import CollectorRegistry, Counter, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

from api.engine import Engine
from api.sessions import SessionManager

__all__ = ["ServiceMetrics", "count_requests", "CONTENT_TYPE"]

CONTENT_TYPE = "text/plain; version=0.0.4"


class ServiceMetrics:
    """The service's counters; ``render`` is the text ``/metrics`` serves."""

    def __init__(self, engine: Engine, sessions: SessionManager):
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "echoarena_requests",
            "HTTP requests by route and status.",
            ["method", "route", "status"],
            registry=self.registry,
        )
        self.request_seconds = Counter(
            "echoarena_request_seconds", "Time spent serving requests by route.", ["route"], registry=self.registry
        )
        self.registry.register(_ServiceCollector(engine, sessions))

    def observe(self, method: str, route: str, status: int, seconds: float) -> None:
        self.requests.labels(method, route, str(status)).inc()
        self.request_seconds.labels(route).inc(seconds)

    def render(self) -> bytes:
        return generate_latest(self.registry)


class _ServiceCollector(Collector):
    """What the engine and the session manager count, read at scrape time (the default model's batcher)."""

    def __init__(self, engine: Engine, sessions: SessionManager):
        self.engine, self.sessions = engine, sessions

    def collect(self) -> Iterator[Metric]:
        e, batcher = self.engine, self.engine.batchers[self.engine.default]
        yield CounterMetricFamily("echoarena_rounds", "World-model rounds generated.", value=e.rounds)
        yield CounterMetricFamily("echoarena_frames_generated", "Frames generated.", value=e.frames)
        yield CounterMetricFamily("echoarena_episodes_closed", "Episodes closed.", value=self.sessions.closed)
        yield GaugeMetricFamily("echoarena_sessions_active", "Open sessions.", value=len(self.sessions))
        batches = CounterMetricFamily(
            "echoarena_batches", "World-model forwards by number of sessions batched together.", labels=["size"]
        )
        for size, n in sorted(batcher.batch_sizes.items()):
            batches.add_metric([str(size)], n)
        yield batches
        yield CounterMetricFamily(
            "echoarena_world_model_busy_seconds", "Time the world model spent in forwards.", value=batcher.busy_s
        )
        yield CounterMetricFamily(
            "echoarena_batch_queue_wait_seconds",
            "Time rounds waited in the batcher's queue, summed over rounds.",
            value=batcher.queue_wait_s,
        )


async def count_requests(request: Request, call_next):
    """HTTP middleware: every reply counted by method, matched route (or ``unmatched``) and status, and timed."""
    t0 = time.perf_counter()
    resp = await call_next(request)
    route = request.scope.get("route")
    path = getattr(route, "path", "unmatched")
    request.app.state.metrics.observe(request.method, path, resp.status_code, time.perf_counter() - t0)
    return resp
