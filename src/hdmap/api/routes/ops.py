"""The operators' view (``/v1/ops``) and Prometheus ``/v1/metrics`` (analyst or admin);
retry and cancel are ``/v1/jobs/{id}/retry|cancel``. Flower works beside it (task events
are on)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request, Response
from prometheus_client import CollectorRegistry, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily
from prometheus_client.registry import Collector
from starlette.concurrency import run_in_threadpool

from hdmap.api.deps import Analyst, CtxDep
from hdmap.service import ops
from hdmap.service.context import AppContext

router = APIRouter(tags=["operations"])


@router.get("/ops", summary="Queues, workers, jobs by state, throughput, latencies, failures")
async def overview(ctx: CtxDep, who: Analyst) -> dict[str, Any]:
    """Queue depth per queue, live workers (with their queues), jobs by state, the last
    hour's throughput and stage latencies (p50, p95), and recent failures with their codes."""
    return await run_in_threadpool(ops.overview, ctx)


class _Collector(Collector):
    def __init__(self, ctx: AppContext, uploads: ops.UploadCounter) -> None:
        self.ctx, self.uploads = ctx, uploads

    def collect(self) -> Any:
        states = GaugeMetricFamily("hdmap_jobs", "jobs by state", labels=["state"])
        for state, n in self.ctx.jobs.counts_by_state().items():
            states.add_metric([state], n)
        yield states
        depth = GaugeMetricFamily("hdmap_queue_depth", "messages waiting", labels=["queue"])
        for q, waiting in ops.queue_depths(self.ctx).items():
            if waiting is not None:
                depth.add_metric([q], waiting)
        yield depth
        stats = ops.job_stats(self.ctx, 1.0)
        lat = GaugeMetricFamily("hdmap_stage_seconds", "stage duration over the last hour",
                                labels=["stage", "quantile"])
        for stage, v in stats["stage_latency"].items():
            for q, key in (("0.5", "p50_s"), ("0.95", "p95_s")):
                if v[key] is not None:
                    lat.add_metric([stage, q], v[key])
        yield lat
        done = GaugeMetricFamily("hdmap_jobs_finished_last_hour", "jobs that ended",
                                 labels=["state"])
        done.add_metric(["succeeded"], stats["succeeded"])
        done.add_metric(["failed"], stats["failed"])
        yield done
        up = CounterMetricFamily("hdmap_upload_bytes", "bytes received by this API process")
        up.add_metric([], self.uploads.bytes)
        yield up


@router.get("/metrics", summary="Prometheus metrics", response_class=Response)
async def metrics(request: Request, ctx: CtxDep, who: Analyst) -> Response:
    reg: CollectorRegistry | None = getattr(request.app.state, "metrics_registry", None)
    if reg is None:
        reg = CollectorRegistry()
        reg.register(_Collector(ctx, request.app.state.upload_counter))
        request.app.state.metrics_registry = reg
    body = await run_in_threadpool(generate_latest, reg)
    return Response(body, media_type="text/plain; version=0.0.4; charset=utf-8")
