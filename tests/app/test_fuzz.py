"""Broken scan files of every kind and format (``harness.fuzz``): each answers a 4xx with a
message and stores nothing, or is stored as a scan; nothing answers 5xx."""

from __future__ import annotations

from collections import Counter

import pytest

from harness.fuzz import fuzz_cases
from poleimage.sim import Dataset
from tests.app.conftest import Service

CASES = 300


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_broken_scan_files_answer_4xx_and_store_nothing(service: Service, small_dataset: Dataset) -> None:
    points = small_dataset.sessions[0].scan(0).points
    meta = {"robot": "fuzz", "session": "fuzz"}
    stored, outcomes = 0, Counter[tuple[str, int]]()
    for case in fuzz_cases(points, CASES, seed=5):
        res = service.upload(case.content, meta, filename=case.filename)
        outcomes[(case.kind.split(" ")[0], res.status_code)] += 1
        assert res.status_code < 500, (case.kind, res.status_code, res.text)
        if res.status_code == 201:
            stored += 1
        else:
            assert 400 <= res.status_code < 500, (case.kind, res.status_code)
            assert res.json()["detail"], case.kind  # says what is wrong
        assert service.count("/v1/scans") == stored, case.kind
    # most of them are refused; the few stored are files still whole (a flipped byte in a float, say)
    refused = sum(n for (_, status), n in outcomes.items() if status != 201)
    assert refused >= 0.8 * CASES, outcomes
