"""Prometheus metrics of one app instance, in its own registry so several apps (tests) never collide.

Semantics follow Triton's: request counts by route and status, latency per stage (queue vs compute),
engine executions vs inferences (their ratio is the mean micro-batch size).
"""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest

LATENCY_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.075, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)
STAGES = ("decode", "preprocess", "queue", "inference", "postprocess", "total")


class ServiceMetrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "tinypose_requests_total",
            "HTTP requests by route template and status code.",
            ["route", "method", "status"],
            registry=self.registry,
        )
        self.request_seconds = Histogram(
            "tinypose_request_duration_seconds",
            "HTTP request duration by route template, seconds.",
            ["route"],
            buckets=LATENCY_BUCKETS,
            registry=self.registry,
        )
        self.stage_seconds = Histogram(
            "tinypose_stage_duration_seconds",
            "Duration of each /predict stage, seconds.",
            ["stage"],
            buckets=LATENCY_BUCKETS,
            registry=self.registry,
        )
        self.in_flight = Gauge(
            "tinypose_in_flight_requests", "HTTP requests being served now.", registry=self.registry
        )
        self.queue_depth = Gauge(
            "tinypose_queue_depth", "Admitted requests waiting for the engine.", registry=self.registry
        )
        self.rejected = Counter(
            "tinypose_rejected_total", "Requests refused because the queue was full.", registry=self.registry
        )
        self.engine_executions = Counter(
            "tinypose_engine_executions_total", "Engine calls (one per micro-batch).", registry=self.registry
        )
        self.engine_inferences = Counter(
            "tinypose_engine_inferences_total", "Images run through the engine.", registry=self.registry
        )
        self.model_load_seconds = Gauge(
            "tinypose_model_load_seconds", "Time to load the engine at start-up.", registry=self.registry
        )
        self.model_warmup_seconds = Gauge(
            "tinypose_model_warmup_seconds",
            "Time of the warm-up runs and of choosing the engine mode at start-up.",
            registry=self.registry,
        )

    def observe_stages(self, timings_ms: dict[str, float]) -> None:
        for stage in STAGES:
            key = f"{stage}_ms"
            if key in timings_ms:
                self.stage_seconds.labels(stage).observe(timings_ms[key] / 1e3)

    def render(self) -> bytes:
        return generate_latest(self.registry)
