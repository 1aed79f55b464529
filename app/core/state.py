"""What one service process holds: settings, the engine, the encoder and pipeline, the metrics."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any

from prometheus_client import CollectorRegistry, Counter, Histogram
from sqlalchemy import Engine
from sqlalchemy.orm import sessionmaker

from app.core.settings import Settings
from app.scans.window import RecentScans
from poleimage.descriptor.encoder import Encoder
from poleimage.matching import MapPoles, PairIndex
from poleimage.pipeline import PipelinePool, ScanPipeline, window_reach_m


@dataclass
class Metrics:
    registry: CollectorRegistry
    requests: Counter
    latency: Histogram
    scans: Counter
    stage: Histogram
    poles: Counter
    proposals: Counter

    @classmethod
    def create(cls) -> Metrics:
        reg = CollectorRegistry()
        return cls(
            reg,
            Counter(
                "poleimage_http_requests",
                "HTTP requests by route and status",
                ["method", "route", "status"],
                registry=reg,
            ),
            Histogram("poleimage_http_request_seconds", "request latency by route", ["route"], registry=reg),
            Counter("poleimage_scans", "scans processed by outcome", ["outcome"], registry=reg),
            Histogram(
                "poleimage_scan_stage_seconds",
                "time per pipeline stage",
                ["stage"],
                buckets=(0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5),
                registry=reg,
            ),
            Counter("poleimage_poles_detected", "poles detected in uploaded scans", registry=reg),
            Counter("poleimage_changes_proposed", "map updates proposed by kind", ["kind"], registry=reg),
        )


@dataclass
class ServiceState:
    settings: Settings
    engine: Engine
    sessions: sessionmaker[Any]
    # sessions that write: on SQLite they open with BEGIN IMMEDIATE, so that a transaction which reads and
    # then writes waits for the write lock up front, instead of failing when another writer committed first
    writes: sessionmaker[Any]
    encoder: Encoder
    pipeline: ScanPipeline | PipelinePool  # the pool: the CPU work in processes of its own
    console_secret: bytes
    metrics: Metrics = field(default_factory=Metrics.create)
    # one writer at a time within a process: identification reads the map it then updates
    write_lock: threading.Lock = field(default_factory=threading.Lock)
    # (map version, its mapped poles, their pair index): what identification without a prior searches
    constellation: tuple[int, MapPoles, PairIndex] | None = None
    # each robot session's last scans, for the windows a sparse sensor's scans are detected in
    recent: RecentScans = field(init=False)

    def __post_init__(self) -> None:
        cfg = self.pipeline.config
        # a scan farther back than the pipeline's range saw none of the ground around this scan's poles; of a
        # scan kept, a window reads the points within the ground's reach of a sensor that far on
        self.recent = RecentScans(
            cfg.window_scans - 1, max_travel_m=cfg.max_range_m, crop_m=window_reach_m(cfg) + cfg.max_range_m
        )
