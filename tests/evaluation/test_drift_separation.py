"""Drift separation: the AUC by hand, and which track pairs are compared and called changed."""

from __future__ import annotations

import numpy as np
import pytest

from poleimage.evaluation.drift import drift_pairs, precision_at_recall, recall_at_precision, roc_auc
from poleimage.sim.sessions import Change
from poleimage.training.tracking import Observations


def test_roc_auc_by_hand() -> None:
    # positives 3 and 1 against negatives 2 and 0: 3 > 2, 3 > 0, 1 < 2, 1 > 0 -> 3 of 4
    assert roc_auc([3.0, 1.0], [2.0, 0.0]) == pytest.approx(0.75)
    assert roc_auc([1.0], [1.0]) == pytest.approx(0.5)  # a tie counts half
    assert np.isnan(roc_auc([], [1.0]))


def test_operating_points_by_hand() -> None:
    pos = [0.9, 0.8, 0.6, 0.4, 0.2]
    neg = [0.85, 0.5, 0.3, 0.1]
    # recall 0.9 of 5 positives needs all 5: the threshold is 0.2, passing 5 positives and 3 negatives
    assert precision_at_recall(pos, neg, 0.9) == pytest.approx(5 / 8)
    # recall 0.6 needs 3: the threshold 0.6 passes 0.9, 0.8, 0.6 and the negative 0.85
    assert precision_at_recall(pos, neg, 0.6) == pytest.approx(3 / 4)
    # precision 0.8 or more: only the threshold 0.9 (1 of 1); 0.8 passes 2 of 3, 0.6 3 of 4
    assert recall_at_precision(pos, neg, 0.8) == pytest.approx(1 / 5)
    assert recall_at_precision(pos, neg, 0.75) == pytest.approx(3 / 5)
    assert recall_at_precision([0.1], [0.5], 0.8) == 0.0
    assert np.isnan(precision_at_recall([], [1.0], 0.9)) and np.isnan(recall_at_precision([1.0], [], 0.8))


def _obs(track_gt: list[int], track_session: list[int], track_count: list[int]) -> Observations:
    t = len(track_gt)
    none = np.zeros(0, np.int64)
    return Observations(
        sessions=["session_00", "session_01", "session_02"],
        obs_track=none,
        obs_session=none,
        obs_scan=none,
        obs_range=np.zeros(0, np.float32),
        obs_xy=np.zeros((0, 2)),
        obs_images=np.zeros((0, 4, 8), np.uint8),
        track_session=np.array(track_session, np.int64),
        track_xy=np.zeros((t, 2)),
        track_count=np.array(track_count, np.int64),
        track_images=np.zeros((t, 4, 8), np.uint8),
        track_gt=np.array(track_gt, np.int64),
    )


def _change(session: int, poles: tuple[int, ...]) -> Change:
    return Change(1, "object_added", session, poles[0], 900, "bin", (0.0, 0.0, 0.0), None, 0.1, 1.0, poles)


def test_drift_pairs_take_the_longest_tracks_and_the_changes_up_to_their_session() -> None:
    # pole 5: session 0 twice (track 1 is longer), sessions 1 and 2; pole 6: session 0 and 2;
    # pole 7: only session 1 (no reference); an untracked pole (-1) never counts
    obs = _obs([5, 5, 5, 5, 6, 6, 7, -1], [0, 0, 1, 2, 0, 2, 1, 0], [2, 9, 3, 4, 5, 5, 5, 5])
    pairs, changed = drift_pairs(obs, [_change(2, (5, 8)), _change(1, (6,))])
    assert pairs.tolist() == [[1, 2], [1, 3], [4, 5]]
    # pole 5 changed in session 2 (not yet in session 1); pole 6 in session 1, so by session 2 too
    assert changed.tolist() == [False, True, True]
