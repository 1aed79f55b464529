"""Requests no row can answer: numbers out of range, malformed bodies. Each answers 4xx, never 500."""

from __future__ import annotations

import pytest

from tests.app.conftest import Service

HUGE = "99999999999999999999"  # beyond 64 bits


@pytest.mark.parametrize(
    "path",
    [
        f"/v1/poles/{HUGE}",
        "/v1/scans/9223372036854775808",
        f"/v1/changes?offset={HUGE}",
        f"/v1/map?version={HUGE}",
        f"/v1/map/diff?from=0&to={HUGE}",
        "/v1/observations/9223372036854775807/image.png",
        "/v1/poles?bbox=1,2,3",
        "/v1/poles?bbox=nan,0,1,1",
        "/v1/changes/1/elsewhere.png",
        "/v1/audit?offset=9223372036854775807",
    ],
)
def test_out_of_range_or_malformed_reads_answer_4xx(service: Service, path: str) -> None:
    res = service.client.get(path, headers=service.auth(service.admin))  # the query as written
    assert 400 <= res.status_code < 500, (path, res.status_code, res.text)
    assert "detail" in res.json()


def test_malformed_writes_answer_4xx_and_change_nothing(service: Service) -> None:
    bodies: list[dict[str, object]] = [
        {"ids": [int(HUGE)]},
        {"ids": []},
        {"kind": "new"},
        {"kind": "other"},
        {},
    ]
    for body in bodies:
        res = service.post("/v1/changes/accept", body)
        assert res.status_code == 422, (body, res.text)
    bad = service.client.post(
        "/v1/changes/accept",
        content=b"{not json",
        headers={**service.auth(service.operator), "content-type": "application/json"},
    )
    assert bad.status_code == 422
    assert service.client.delete(f"/v1/keys/{HUGE}", headers=service.auth(service.admin)).status_code == 422
    assert service.get("/v1/map/versions").json() == {"data": [], "count": 0}
