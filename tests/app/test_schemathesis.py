"""schemathesis against /openapi.json of a running server: inputs generated from every operation's schema
(valid ones and ones it forbids), with an admin key (every role's routes are reachable); none may answer
5xx. Driven through its Python API (its pytest plugin does not work with pytest 9)."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode

from poleimage.evaluation.server import LocalServer

EXAMPLES = 25
# revoking keys at random would revoke the one the test runs with: the keys routes are tested by hand
SKIP = re.compile(r"^DELETE /v1/keys/")


@pytest.fixture(scope="module")
def api(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LocalServer]:
    env = {"POLEIMAGE_PIPELINE_PROCESSES": "0"}
    with LocalServer(Path(tmp_path_factory.mktemp("schemathesis")), env=env) as srv:
        yield srv


def test_no_generated_input_answers_5xx(api: LocalServer) -> None:
    schema = schemathesis.openapi.from_url(f"{api.url}/openapi.json")
    headers = {"Authorization": f"Bearer {api.keys['admin']}"}
    tried: dict[str, int] = {}
    for result in schema.get_all_operations():
        op = result.ok()
        if SKIP.match(op.label):
            continue
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
            _fuzz(op, mode, api.url, headers, tried)
    assert len(tried) >= 25, sorted(tried)
    assert "POST /v1/scans" in tried and tried["POST /v1/scans"] >= 20
    assert sum(tried.values()) >= 20 * len(tried)


def _fuzz(
    op: schemathesis.APIOperation,
    mode: GenerationMode,
    url: str,
    headers: dict[str, str],
    tried: dict[str, int],
) -> None:
    """``EXAMPLES`` inputs for one operation: valid ones (POSITIVE) or ones its schema forbids (NEGATIVE)."""
    label = op.label
    tried.setdefault(label, 0)

    @settings(
        max_examples=EXAMPLES,
        deadline=None,
        suppress_health_check=list(HealthCheck),
        derandomize=True,
        database=None,
    )
    @given(case=op.as_strategy(mode))
    def call(case: schemathesis.Case) -> None:
        res = case.call(base_url=url, headers=headers, timeout=60)
        tried[label] += 1
        assert res.status_code < 500, (
            f"{mode.value} {label} {case.formatted_path}: {res.status_code} {res.text[:500]}"
        )

    try:
        call()
    except Unsatisfiable:  # nothing to break: an operation without parameters has no invalid inputs
        assert mode is GenerationMode.NEGATIVE, label
