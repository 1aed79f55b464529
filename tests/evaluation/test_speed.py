"""The stage benchmark: every stage timed, the stages adding up, identification against the surveyed map."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from poleimage.cli import app
from poleimage.evaluation.scale import bench_map_scale
from poleimage.evaluation.speed import bench_evidence_scans, bench_pipeline, differing_outputs
from poleimage.sim import Dataset

STAGES = ("read", "ground", "detect", "image", "encode", "identify")


def test_pipeline_bench_times_every_stage(small_dataset: Dataset, tmp_path: Path) -> None:
    ticks: list[tuple[int, int]] = []
    outputs = tmp_path / "outputs.npz"
    res = bench_pipeline(
        small_dataset, n_scans=6, progress=lambda d, t: ticks.append((d, t)), outputs=outputs
    )
    _outputs_tell_versions_apart(outputs, tmp_path)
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


def _outputs_tell_versions_apart(outputs: Path, tmp_path: Path) -> None:
    # what the pipeline made of each timed scan, for a faster version of the code to be held to it
    with np.load(outputs, allow_pickle=False) as z:
        made = {k: z[k] for k in z.files}
    assert int(made["0.poles.n"][0]) >= 1 and made["0.images"].shape[1:] == (80, 360)
    assert made["0.descriptors"].shape == (int(made["0.poles.n"][0]), 128)
    assert {"0.sight.nearest", "0.labels.0", "0.lean.n", "0.plan.xy", "5.window_scans"} <= set(made)
    assert not any(".seconds" in k for k in made)  # how long a stage took is no output
    assert differing_outputs(made, dict(made)) == []
    other = dict(made)
    other["0.descriptors"] = made["0.descriptors"].copy()
    other["0.descriptors"][0, 0] = np.nextafter(other["0.descriptors"][0, 0], np.float32(2))  # one ulp
    del other["5.window_scans"]
    other["extra"] = np.zeros(1)
    assert differing_outputs(made, other) == ["0.descriptors", "5.window_scans", "extra"]
    # `poleimage bench same`: exit code 0 for the same, 1 for a difference, 2 for what is no such file
    np.savez(tmp_path / "other.npz", **other)
    (tmp_path / "bad.npz").write_bytes(b"not an npz")
    same = CliRunner().invoke(app, ["bench", "same", str(outputs), str(outputs)])
    assert same.exit_code == 0 and "the same to the bit" in same.output
    differ = CliRunner().invoke(app, ["bench", "same", str(outputs), str(tmp_path / "other.npz")])
    assert differ.exit_code == 1 and "3 of" in differ.output and "0.descriptors" in differ.output
    bad = CliRunner().invoke(app, ["bench", "same", str(outputs), str(tmp_path / "bad.npz")])
    assert bad.exit_code == 2 and "not a `bench pipeline --outputs` file" in bad.output


def test_map_scale_bench_fills_the_map_with_distractor_cities(small_dataset: Dataset) -> None:
    res = bench_map_scale(small_dataset, poles=6000, queries=6, every=4)
    assert res["map_poles"] == 6000
    assert res["distractor_cities"] == -(-(6000 - res["real_city_poles"]) // res["real_city_poles"])
    assert res["scans"] >= 5 and res["detections"] > 0
    assert res["with_prior"]["identified_correctly"] >= 0.9
    assert res["with_prior"]["median_ms"] > 0 and res["without_prior"]["median_ms"] > 0
    assert 0.95 <= res["without_prior"]["ann_recall_at_k"] <= 1.0
    assert set(res["without_prior_by_ef_search"]) == {"64", "128", "256", "512"}
    assert res["index_bytes"] > 6000 * 128 * 4


def test_evidence_bench_times_the_view_and_each_pole(small_dataset: Dataset) -> None:
    ticks: list[tuple[int, int]] = []
    res = bench_evidence_scans(small_dataset, n_scans=4, progress=lambda d, t: ticks.append((d, t)))
    assert res["scans"] == 4 and ticks[-1] == (4, 4)
    poles, view, whole, per_pole = (
        float(res[k]) for k in ("median_poles", "view_median_ms", "median_ms", "per_pole_median_ms")
    )
    assert poles >= 1
    assert 0 < view < whole and per_pole > 0
