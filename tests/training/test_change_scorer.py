"""The change scorer's training on a simulated town: the passes replayed as the service makes them, each
region's truth from the simulator's changes, the fit and its default threshold, and the commands."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from poleimage.change.scorer import FEATURES, TRAINED_FEATURES, RegionScorer, VolumeScorer
from poleimage.change.tracker import TrackerConfig
from poleimage.cli import app
from poleimage.cli import evaluate_change as eval_cli
from poleimage.descriptor.encoder import Encoder
from poleimage.pipeline import ScanPipeline
from poleimage.sim import Dataset
from poleimage.training.change_scorer import (
    MATCH_M,
    ReplayedPass,
    fit_scorer,
    measure,
    pass_scores,
    region_table,
    replay,
)


@pytest.fixture(scope="module")
def passes(small_dataset: Dataset) -> list[ReplayedPass]:
    return replay(small_dataset, ScanPipeline(Encoder.load(None)))


def test_every_later_session_is_a_pass_of_each_mapped_pole_with_each_region_judged(
    passes: list[ReplayedPass], small_dataset: Dataset
) -> None:
    assert {p.session for p in passes} == set(range(1, len(small_dataset.sessions)))
    assert all(p.scans >= 2 for p in passes)  # a pass of one scan cannot propose
    assert all(len(p.real) == len(p.regions) for p in passes)
    assert {p.truth for p in passes} >= {"changed", "unchanged"}
    # a region is real exactly when a change present by its session lies within MATCH_M of its centre
    for p in passes:
        places = [
            xy
            for c in small_dataset.changes
            if 0 < c.session <= p.session
            for xy in [c.position[:2], *([c.from_position[:2]] if c.from_position else [])]
        ]
        for r, real in zip(p.regions, p.real, strict=True):
            near = any(np.hypot(r.centre[0] - x, r.centre[1] - y) <= MATCH_M for x, y in places)
            assert real == near
            assert len(r.features) == len(FEATURES)
    x, y = region_table(passes)
    assert x.shape == (sum(len(p.regions) for p in passes), len(FEATURES)) and y.dtype == bool


def test_a_pass_is_judged_after_each_of_its_scans_as_the_service_judges_it(
    passes: list[ReplayedPass],
) -> None:
    scorer = RegionScorer.default()
    for p in passes:
        assert len(p.judged) == p.scans - TrackerConfig().min_pass_scans + 1  # from the second scan on
        feats, volumes = p.judged[-1]  # the last judgement is the whole pass
        np.testing.assert_array_equal(
            feats, np.array([r.features for r in p.regions]).reshape(-1, len(FEATURES))
        )
        np.testing.assert_array_equal(volumes, [r.volume_m3 for r in p.regions])
    each, last = pass_scores(passes, scorer), pass_scores(passes, scorer, "last")
    assert (each >= last).all()
    assert (each > last).any()  # some pass looked more changed half-way than at its end
    best = [
        max((float(scorer.score(f, v).max()) for f, v in p.judged if len(v)), default=0.0) for p in passes
    ]
    np.testing.assert_array_equal(each, best)


def test_the_fit_sets_its_threshold_at_one_percent_of_the_unchanged_passes(
    passes: list[ReplayedPass],
) -> None:
    scorer = fit_scorer(passes, trained_on="the small town")
    quiet = [p for p in passes if p.truth == "unchanged"]
    neg = pass_scores(quiet, scorer)
    assert np.mean(neg > scorer.default_threshold) <= 0.01
    assert scorer.default_threshold in neg  # an order statistic of them, not interpolated
    m = measure(passes, {"learned": scorer, "volume": VolumeScorer()})
    assert m["learned"].changed == sum(p.truth == "changed" for p in passes)
    assert m["learned"].false_alarms_at_default <= 0.01
    # the threshold of each false-alarm rate, on the same passes: the fit's own at 1 %
    assert set(m["learned"].threshold_at) == {0.01, 0.05, 0.1}
    assert m["learned"].threshold_at[0.01] == scorer.default_threshold
    for rate, th in m["volume"].threshold_at.items():
        assert m["volume"].recall_at[rate] == float(np.mean(m["volume"].scores[0] > th))
        assert float(np.mean(m["volume"].scores[1] > th)) <= rate
    assert 0.0 <= m["volume"].auc <= 1.0 and m["volume"].default_threshold == 0.1


def test_train_and_eval_commands(small_dataset: Dataset, passes: list[ReplayedPass], tmp_path: Path) -> None:
    runner = CliRunner()
    out, figures = tmp_path / "scorer.json", tmp_path / "train.json"
    res = runner.invoke(
        app,
        [
            "train",
            "change-scorer",
            "--data",
            str(small_dataset.root),
            "--out",
            str(out),
            "--json",
            str(figures),
        ],
    )
    assert res.exit_code == 0, res.output
    scorer = RegionScorer.load(out)
    assert json.loads(figures.read_text())["scorer"]["version"] == scorer.version
    x, y = region_table(passes)  # the command replays the town as the fixture did
    assert f"{len(x)} regions ({int(y.sum())} real changes)" in res.output
    # the eval command on the scorer just trained, on the same town: its replay (``replayed``, the one
    # the train command has just run for real) is the fixture's passes, not a third replay of the town
    asked: list[Path] = []

    def replayed(data: Path, label: str) -> list[ReplayedPass]:
        asked.append(data)
        return passes

    roc = tmp_path / "roc.png"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(eval_cli, "replayed", replayed)
        res = runner.invoke(
            app,
            [
                "eval",
                "change-scorer",
                "--data",
                str(small_dataset.root),
                "--scorer",
                str(out),
                "--roc",
                str(roc),
            ],
        )
    assert res.exit_code == 0, res.output
    assert asked == [small_dataset.root]  # it asked for the town's passes, once
    assert f"{len(passes)} passes" in res.output
    assert scorer.version in res.output and "volume" in res.output
    assert roc.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # by default the command fits TRAINED_FEATURES (not the doubted share); --all-features fits every one
    assert scorer.features == TRAINED_FEATURES
    every = tmp_path / "every.json"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(eval_cli, "replayed", replayed)
        train = ["train", "change-scorer", "--data", str(small_dataset.root), "--out", str(every)]
        res = runner.invoke(app, [*train, "--all-features"])
    assert res.exit_code == 0, res.output
    assert RegionScorer.load(every).features == FEATURES
    # a real drive has no changes to learn from: a clear error, exit 2
    real = tmp_path / "drive"
    (real / "velodyne").mkdir(parents=True)
    (real / "poses.txt").write_text("")
    res = runner.invoke(app, ["train", "change-scorer", "--data", str(real), "--out", str(out)])
    assert res.exit_code == 2
