"""The stage benchmark: every stage timed, the stages adding up, identification against the surveyed map."""

from __future__ import annotations

from poleimage.evaluation.speed import bench_pipeline
from poleimage.sim import Dataset

STAGES = ("read", "ground", "detect", "image", "encode", "identify")


def test_pipeline_bench_times_every_stage(small_dataset: Dataset) -> None:
    ticks: list[tuple[int, int]] = []
    res = bench_pipeline(small_dataset, n_scans=6, progress=lambda d, t: ticks.append((d, t)))
    assert res["scans"] == 6
    assert ticks[-1] == (12, 12)
    for stage in STAGES:
        assert res[f"{stage}_median_ms"] > 0
        assert res[f"{stage}_p90_ms"] >= res[f"{stage}_median_ms"]
    assert res["total_median_ms"] >= max(res[f"{s}_median_ms"] for s in STAGES)
    assert res["median_points"] > 10_000 and res["median_poles"] >= 1
    surveyed = {(round(p.x, 2), round(p.y, 2)) for s in small_dataset.sessions for p in s.poles}
    assert res["map_poles"] == len(surveyed)
    # the poles a scan detects are found in the map of surveyed poles from a 1 m / 2 deg prior
    assert 0.75 <= res["identified_share"] <= 1.0
