"""Retrieval metrics by hand, and the bundled encoder against the handcrafted baseline."""

import numpy as np
import pytest

from poleimage.descriptor.encoder import Encoder
from poleimage.evaluation.retrieval import (
    Ranks,
    RetrievalSet,
    cross_session_set,
    evaluate_retrieval,
)
from poleimage.training.tracking import Observations


def test_recall_and_mrr_of_given_ranks() -> None:
    r = Ranks([1, 2, 4, 11])
    assert r.recall(1) == 0.25 and r.recall(5) == 0.75 and r.recall(10) == 0.75
    assert r.mrr == pytest.approx((1 + 1 / 2 + 1 / 4 + 1 / 11) / 4)


def test_rolled_copies_are_found_first_by_iris() -> None:
    rng = np.random.default_rng(0)
    db = (rng.random((4, 80, 360)) < 0.03).astype(np.uint8)
    q = np.stack([np.roll(db[k], 40 * k + 7, axis=1) for k in (2, 0, 3)])
    rs = RetrievalSet(
        "t", db, np.array([10, 11, 12, 13]), q, np.array([12, 10, 13]), np.full(3, 7.0, np.float32)
    )
    rep = evaluate_retrieval(rs, {"IRIS": "iris"})
    assert rep.overall["IRIS"].ranks == [1, 1, 1]
    assert rep.by_range["IRIS"]["5-10 m"].ranks == [1, 1, 1]


def test_bundled_encoder_beats_iris_across_sessions(small_observations: Observations) -> None:
    obs = small_observations  # collect(small_dataset, workers=1)
    rs = cross_session_set(obs, "scan-pass")
    assert len(rs.db_labels) > 30 and len(rs.q_labels) > 80
    rep = evaluate_retrieval(rs, {"IRIS": "iris", "CL": Encoder.load(None)})
    cl, iris = rep.overall["CL"], rep.overall["IRIS"]
    # measured: CL R@1 0.39, MRR 0.51; IRIS R@1 0.13, MRR 0.26 (99 queries, 36 poles)
    assert cl.recall(1) >= iris.recall(1) + 0.15
    assert cl.mrr >= iris.mrr + 0.15


def test_ties_count_against_the_query() -> None:
    rng = np.random.default_rng(1)
    db = (rng.random((3, 80, 360)) < 0.03).astype(np.uint8)
    q = np.zeros((1, 80, 360), np.uint8)  # an empty image is at distance 1 from everything
    rs = RetrievalSet("t", db, np.array([1, 2, 3]), q, np.array([2]), np.full(1, 3.0, np.float32))
    assert evaluate_retrieval(rs, {"IRIS": "iris"}).overall["IRIS"].ranks == [3]
