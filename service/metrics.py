"""/metrics in Prometheus text format.

Two sources: what this API process sees (request latency, upload bytes: prometheus-client objects)
and what every process of the service did to jobs (jobs by state, queue depth, stage durations,
retries, failures by code), read from Redis at scrape time, so any number of workers on any number
of machines add up without a Prometheus per worker. The job counters are written by the
lifecycle's state changes (lifecycle.records), in the same transaction as the change."""

from __future__ import annotations

import logging

from prometheus_client import CollectorRegistry, Counter, Histogram, disable_created_metrics, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, HistogramMetricFamily

log = logging.getLogger("handsplice.metrics")

disable_created_metrics()  # the *_created series only double the output
REGISTRY = CollectorRegistry(auto_describe=True)
CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"

REQUEST_LATENCY = Histogram("handsplice_http_request_duration_seconds", "HTTP requests by route and status.",
                            ("method", "route", "status"), registry=REGISTRY,
                            buckets=(0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60))
UPLOAD_BYTES = Counter("handsplice_upload_bytes", "Bytes received in body and hand parts.", ("part",),
                       registry=REGISTRY)
STATES = ("queued", "running", "succeeded", "failed", "canceled")


def observe_request(method: str, route: str, status: int, seconds: float) -> None:
    REQUEST_LATENCY.labels(method, route, str(status)).observe(seconds)


def observe_upload(part: str, n: int) -> None:
    UPLOAD_BYTES.labels(part).inc(n)


class JobCollector:
    """Reads the lifecycle's counters and indexes from Redis on each scrape."""

    def __init__(self, ctx):
        self.ctx = ctx

    def describe(self):
        return []

    def collect(self):
        from lifecycle import metrics as jm  # the lifecycle owns the key layout

        c = self.ctx
        by_state = GaugeMetricFamily("handsplice_jobs", "Job records by state (retained ones).", labels=("state",))
        for state, n in c.records.count_by_state().items():
            by_state.add_metric((state,), n)
        yield by_state
        yield GaugeMetricFamily("handsplice_queue_depth", "Jobs waiting on the queue for a worker.",
                                value=jm.queue_depth(c.settings, c.conn))
        counters = jm.read(c.conn, c.settings.queue)
        retries = CounterMetricFamily("handsplice_job_retries", "Attempts re-queued after a transient failure.")
        retries.add_metric((), counters.retries)
        yield retries
        failures = CounterMetricFamily("handsplice_job_failures", "Jobs that ended failed, by error code.",
                                       labels=("code",))
        for code, n in sorted(counters.failures.items()):
            failures.add_metric((code,), n)
        yield failures
        stages = HistogramMetricFamily("handsplice_stage_duration_seconds", "Pipeline stage durations of "
                                       "succeeded jobs.", labels=("stage",))
        for stage, h in sorted(counters.stages.items()):
            stages.add_metric((stage,), buckets=h.buckets, sum_value=h.sum)
        yield stages


def exposition(ctx) -> bytes:
    registry = CollectorRegistry()
    registry.register(JobCollector(ctx))
    return generate_latest(REGISTRY) + generate_latest(registry)
