"""schemathesis against /openapi.json of a running server: inputs generated from every operation's schema
(valid ones and ones it forbids), with an admin key (every role's routes are reachable); none may answer
5xx, and every answer must be what the document says (its status declared, its body valid by the declared
schema, its content type declared). Driven through its Python API (its pytest plugin does not work with
pytest 9). The document itself must be valid OpenAPI 3.1 (openapi-spec-validator)."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis.errors import Unsatisfiable
from openapi_spec_validator import validate
from schemathesis import GenerationMode
from schemathesis.core.result import Ok
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from harness.server import LocalServer
from poleimage.client import Client
from poleimage.evaluation.priors import prior_json
from poleimage.sim import Dataset

EXAMPLES = 25
CONFORMANCE = (response_schema_conformance, status_code_conformance, content_type_conformance)
# revoking keys at random would revoke the one the test runs with: the keys routes are tested by hand
SKIP = re.compile(r"^DELETE /v1/keys/")


@pytest.fixture(scope="module")
def api(tmp_path_factory: pytest.TempPathFactory, small_dataset: Dataset) -> Iterator[LocalServer]:
    """A server with a small map (the small town's first 12 scans with priors, the new poles accepted) and a
    pending proposal or two, so that the answers hold real poles, observations, changes and times."""
    env = {"POLEIMAGE_PIPELINE_PROCESSES": "0"}
    with LocalServer(Path(tmp_path_factory.mktemp("schemathesis")), env=env) as srv:
        robot = Client(srv.url, srv.keys["robot"])
        drive = small_dataset.sessions[0]
        for i in range(12):
            meta = {
                "robot": "r1",
                "session": drive.name,
                "frame": i,
                "captured_at": "2026-12-18T10:00:00+01:00",
            }
            meta["pose_prior"] = prior_json(drive.poses[i], 0.3, 1.0, np.random.default_rng(i))
            robot.upload_file(drive.scan_path(i), meta, idempotency_key=f"s-{i}")
        Client(srv.url, srv.keys["operator"]).accept_all("new", note="a small map")
        for i in range(12, 16):  # new candidates and observations of mapped poles after the first version
            meta = {"robot": "r1", "session": "again", "frame": i}
            meta["pose_prior"] = prior_json(drive.poses[i], 0.3, 1.0, np.random.default_rng(i))
            robot.upload_file(drive.scan_path(i), meta, idempotency_key=f"t-{i}")
        yield srv


def test_the_document_is_valid_openapi_with_its_security_schemes(api: LocalServer) -> None:
    import httpx

    spec = httpx.get(f"{api.url}/openapi.json", timeout=30).json()
    validate(spec)  # raises where the document is not valid OpenAPI 3.1
    assert set(spec["components"]["securitySchemes"]) == {"bearer", "apiKey"}
    upload = spec["paths"]["/v1/scans"]["post"]
    assert upload["security"] == [{"bearer": []}, {"apiKey": []}]
    assert {"400", "401", "403", "413", "422", "503"} <= set(upload["responses"])
    assert upload["responses"]["401"]["content"]["application/json"]["schema"]["$ref"].endswith("/ErrorBody")
    # the metadata form field says its own schema (a JSON string: contentSchema)
    body = upload["requestBody"]["content"]["multipart/form-data"]["schema"]["$ref"].rsplit("/", 1)[1]
    metadata = spec["components"]["schemas"][body]["properties"]["metadata"]
    assert metadata["contentMediaType"] == "application/json"
    assert {"robot", "session", "frame", "captured_at", "pose_prior"} <= set(
        metadata["contentSchema"]["properties"]
    )


def test_no_generated_input_answers_5xx_or_beside_the_document(api: LocalServer) -> None:
    schema = schemathesis.openapi.from_url(f"{api.url}/openapi.json")
    headers = {"Authorization": f"Bearer {api.keys['admin']}"}
    tried: dict[str, int] = {}
    for result in schema.get_all_operations():
        assert isinstance(result, Ok), result
        op = result.ok()
        if SKIP.match(op.label):
            continue
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
            _fuzz(op, mode, api.url, headers, tried)
    assert len(tried) >= 25, sorted(tried)
    assert "POST /v1/scans" in tried and tried["POST /v1/scans"] >= 20
    assert sum(tried.values()) >= 20 * len(tried)


def _fuzz(
    op: schemathesis.APIOperation[Any, Any, Any, Any],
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
    def call(case: schemathesis.Case[Any]) -> None:
        res = case.call(base_url=url, headers=headers, timeout=60)
        tried[label] += 1
        assert res.status_code < 500, (
            f"{mode.value} {label} {case.formatted_path}: {res.status_code} {res.text[:500]}"
        )
        case.validate_response(res, checks=list(CONFORMANCE))

    try:
        call()
    except Unsatisfiable:  # nothing to break: an operation without parameters has no invalid inputs
        assert mode is GenerationMode.NEGATIVE, label
