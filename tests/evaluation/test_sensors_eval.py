"""`evaluate_sensors`: one town of one seed seen by two sensors, scored per sensor and across them."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from poleimage.descriptor.encoder import Encoder
from poleimage.evaluation.retrieval import cross_session_set, evaluate_retrieval
from poleimage.evaluation.sensors import evaluate_sensors
from poleimage.sim import load_dataset
from poleimage.training.tracking import collect


def test_every_sensor_sees_the_same_town_and_the_map_of_one_is_queried_by_the_other(tmp_path: Path) -> None:
    report = evaluate_sensors(tmp_path, ["HDL-64E", "VLP-16"], size="tiny", seed=3)
    towns = {s: load_dataset(tmp_path / s) for s in ("HDL-64E", "VLP-16")}
    assert [ds.sessions[0].sensor for ds in towns.values()] == ["HDL-64E", "VLP-16"]
    # the same streets and poles, the same drives: only the LiDAR differs
    a, b = towns.values()
    assert a.sessions[0].poles == b.sessions[0].poles and len(a.sessions[0].poles) > 0
    assert all(np.array_equal(s.poses, t.poses) for s, t in zip(a.sessions, b.sessions, strict=True))
    assert [s.sensor for s in report.sensors] == ["HDL-64E", "VLP-16"]
    assert all(s.detection.scans == sum(len(x) for x in a.sessions) for s in report.sensors)
    assert report.map_sensor == "HDL-64E" and list(report.cross) == ["VLP-16"]
    # the VLP-16's queries against the HDL-64E's first session: what the two towns' poles give, tracked
    observed = {name: collect(ds, workers=1) for name, ds in towns.items()}
    across = cross_session_set(observed["VLP-16"].with_map_from(observed["HDL-64E"]), "scan-pass", 0, 2)
    scores = evaluate_retrieval(across, {"CL": Encoder.load(None), "IRIS": "iris"}).overall
    assert report.cross["VLP-16"] == {m: round(r.recall(1), 4) for m, r in scores.items()}
    own = cross_session_set(observed["VLP-16"], "scan-pass", 0, 2)
    assert len(across.q_labels) == len(own.q_labels) == report.sensors[1].queries
    # a second run reads the towns the first one made
    made = (tmp_path / "VLP-16" / "dataset.json").stat().st_mtime_ns
    again = evaluate_sensors(tmp_path, ["VLP-16"], size="tiny", seed=3)
    assert (tmp_path / "VLP-16" / "dataset.json").stat().st_mtime_ns == made
    (vlp,) = again.sensors
    assert vlp.detection.overall == report.sensors[1].detection.overall
    assert (vlp.recall_at_1, vlp.queries) == (report.sensors[1].recall_at_1, report.sensors[1].queries)
    assert again.to_json()["cross_sensor"] == {"map": None, "recall_at_1_by_query_sensor": {}}
