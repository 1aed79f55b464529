"""Change evidence on the small town: with the simulator's labels (the bound), changed and unchanged poles
part; two passes confirm only regions that agree."""

from __future__ import annotations

import numpy as np
import pytest

from poleimage.change.evidence import ChangeRegion
from poleimage.evaluation.evidence import PassScore, confirmed, evidence_scores, roc_points, separation
from poleimage.sim import Dataset


def _region(kind: str, x: float, volume: float) -> ChangeRegion:
    return ChangeRegion(kind, int(volume / 0.008), volume, 0.3, 1.0, 0.0, 1.0, (x, 0.0, 0.5))  # type: ignore[arg-type]


def _pass(session: int, *regions: ChangeRegion, changes: tuple[str, ...] = ()) -> PassScore:
    score = max((r.volume_m3 for r in regions), default=0.0)
    return PassScore(7, session, score, 0.5, (4, 4), changes, regions)


def test_confirmed_takes_the_smaller_of_two_matching_regions() -> None:
    a = _pass(1, _region("added", 1.0, 0.4), _region("removed", 2.0, 0.9))
    b = _pass(2, _region("added", 1.5, 0.2))
    assert confirmed(a, b) == pytest.approx(0.2)  # the added ones, 0.5 m apart
    assert confirmed(a, b, match_m=0.4) == 0.0
    assert confirmed(a, _pass(2, _region("removed", 1.0, 0.3))) == pytest.approx(0.3)  # removed meets removed
    assert confirmed(a, _pass(2)) == 0.0


def test_separation_of_single_and_confirmed_passes_by_hand() -> None:
    scores = [
        _pass(1, _region("added", 1.0, 0.3), changes=("object_added",)),
        _pass(2, _region("added", 1.1, 0.25), changes=("object_added",)),
    ]
    scores += [PassScore(k, s, 0.01 * k, 0.5, (4, 4), ()) for k in range(11, 21) for s in (1, 2)]
    res = separation(scores, "true")
    assert (res.pairs, res.changed) == (22, 2)
    assert res.auc == 1.0 and res.recall_at[0.01] == 1.0
    assert res.by_kind == {"object_added": (2, 1.0)}
    # consecutive passes: the changed pole's two (0.25 agreed), and ten unchanged pairs without regions
    assert (res.confirmed_pairs, res.confirmed_changed) == (11, 1)
    assert res.confirmed_auc == 1.0


def test_simulator_labels_part_changed_from_unchanged_poles_on_the_small_town(small_dataset: Dataset) -> None:
    scores = evidence_scores(small_dataset, "true")
    changed = [p for p in scores if p.changed]
    unchanged = [p for p in scores if not p.changed]
    # measured 2026-12-16: 37 pole-session pairs, 15 changed; unchanged at most 0.04 m3, changed 0.144 and up
    # (0.16 before the simulator's foliage became dense: a little more of a change stands behind foliage)
    assert (len(scores), len(changed)) == (37, 15)
    assert max(p.score for p in unchanged) <= 0.05
    assert min(p.score for p in changed) >= 0.14


def test_an_added_region_never_confirms_a_removed_one() -> None:
    a = _pass(1, _region("added", 1.0, 0.4))
    assert confirmed(a, _pass(2, _region("removed", 1.0, 0.4))) == 0.0


def test_a_change_that_came_between_two_passes_pairs_them_with_neither_side() -> None:
    scores = [_pass(1), _pass(2, _region("added", 1.0, 0.3), changes=("object_added",)), _pass(3)]
    scores[2] = PassScore(7, 3, 0.3, 0.5, (4, 4), ("object_added",), scores[1].regions)
    scores += [PassScore(k, s, 0.0, 0.5, (4, 4), ()) for k in range(11, 21) for s in (1, 2)]
    res = separation(scores, "true")
    # pole 7: (1, 2) straddles the change and is left out; (2, 3) is changed and confirmed at 0.3
    assert (res.confirmed_pairs, res.confirmed_changed) == (11, 1)
    assert res.confirmed_recall_at[0.01] == 1.0


def test_recall_at_a_rate_takes_the_negatives_order_statistic() -> None:
    # ten negatives 0.01 ... 0.10: at 1 % no negative may lie above the threshold, so it is 0.10, and a
    # positive at 0.0995 is not found (an interpolated quantile would have put the threshold at 0.0991)
    scores = [PassScore(k, 1, 0.01 * k, 0.5, (4, 4), ()) for k in range(1, 11)]
    scores.append(PassScore(99, 1, 0.0995, 0.5, (4, 4), ("object_added",)))
    assert separation(scores, "true").recall_at[0.01] == 0.0


def test_roc_points_flag_scores_above_each_threshold() -> None:
    fpr, tpr = roc_points(np.array([0.3, 0.1]), np.array([0.0, 0.0, 0.2]))
    # thresholds 0.3, 0.2, 0.1, 0.0 and none: ties with the threshold are not flagged
    assert fpr.tolist() == [0.0, 0.0, 1 / 3, 1 / 3, 1.0]
    assert tpr.tolist() == [0.0, 0.5, 0.5, 1.0, 1.0]
