"""The same town seen by every sensor: one simulated data set per sensor profile, all of one seed (the same
streets, poles and drives; only the LiDAR differs), scored for pole detection and cross-session retrieval,
and the cross-sensor case (the map's poles described from one sensor's scans, the queries from another's).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from poleimage.descriptor.encoder import Encoder
from poleimage.evaluation.detection import DetectionReport, evaluate_detection
from poleimage.evaluation.retrieval import cross_session_set, evaluate_retrieval
from poleimage.sim import Dataset, SimConfig, load_dataset, simulate
from poleimage.training.tracking import Observations, collect

log = logging.getLogger(__name__)

Size = Literal["default", "small", "tiny"]


@dataclass
class SensorScores:
    """One sensor's data set and its scores: detection (poles within 20 m) and Recall@1 of the encoder and
    of IRIS (the scan-pass protocol: a scan's pole against the poles of the first session)."""

    sensor: str
    data: str
    detection: DetectionReport
    recall_at_1: dict[str, float] = field(default_factory=dict)
    queries: int = 0

    def to_json(self) -> dict[str, object]:
        return {
            "sensor": self.sensor,
            "data": self.data,
            "detection": self.detection.to_json(),
            "retrieval": {"queries": self.queries, "recall_at_1": self.recall_at_1},
        }


def town_of(root: Path, sensor: str, size: Size, seed: int) -> Dataset:
    """The data set of ``sensor`` under ``root/<sensor>``: loaded where a run made it before, simulated
    otherwise (the same seed and size for every sensor: the same town)."""
    path = root / sensor
    if (path / "dataset.json").exists():
        ds = load_dataset(path)
        if ds.sessions and ds.sessions[0].sensor == sensor:
            return ds
    cfg = SimConfig.preset(size, seed=seed)
    cfg = cfg.model_copy(update={"sensor": cfg.sensor.model_copy(update={"model": sensor})})
    log.info("simulating the %s town of seed %d into %s", sensor, seed, path)
    return simulate(cfg, path, overwrite=True)


def _recall(obs: Observations, encoder: Encoder) -> tuple[dict[str, float], int]:
    rs = cross_session_set(obs, "scan-pass", 0, 2)
    rep = evaluate_retrieval(rs, {"CL": encoder, "IRIS": "iris"})
    return {m: round(r.recall(1), 4) for m, r in rep.overall.items()}, len(rs.q_labels)


@dataclass
class SensorsReport:
    """Every sensor's scores, and Recall@1 with the map's poles from ``map_sensor``'s first session and the
    queries from each other sensor's later sessions (``cross``: query sensor -> method -> Recall@1)."""

    size: str
    seed: int
    sensors: list[SensorScores]
    map_sensor: str | None = None
    cross: dict[str, dict[str, float]] = field(default_factory=dict)

    def to_json(self) -> dict[str, object]:
        return {
            "size": self.size,
            "seed": self.seed,
            "sensors": [s.to_json() for s in self.sensors],
            "cross_sensor": {"map": self.map_sensor, "recall_at_1_by_query_sensor": self.cross},
        }


def evaluate_sensors(
    root: Path,
    sensors: list[str],
    size: Size = "small",
    seed: int = 101,
    encoder: Encoder | None = None,
    map_sensor: str | None = "HDL-64E",
    progress: Callable[[str], None] | None = None,
) -> SensorsReport:
    """Score every sensor of ``sensors`` on its own data set of ``seed`` under ``root``, and each against a
    map made by ``map_sensor`` (None: no cross-sensor scores)."""
    enc = encoder or Encoder.load(None)
    report = SensorsReport(size, seed, [], map_sensor if map_sensor in sensors else None)
    observations = {}
    for name in sensors:
        if progress is not None:
            progress(name)
        ds = town_of(root, name, size, seed)
        scores = SensorScores(name, str(ds.root), evaluate_detection(ds, max_range_m=20.0))
        observations[name] = collect(ds, workers=1)
        scores.recall_at_1, scores.queries = _recall(observations[name], enc)
        report.sensors.append(scores)
    if report.map_sensor is not None:
        base = observations[report.map_sensor]
        for name, obs in observations.items():
            if name != report.map_sensor:
                report.cross[name] = _recall(obs.with_map_from(base), enc)[0]
    return report
