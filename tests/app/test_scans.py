"""POST /v1/scans: a good scan is processed and stored once; bad input answers 4xx and stores nothing."""

from __future__ import annotations

import io
import json
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.scans.service import IDEMPOTENCY_REUSED
from poleimage.segmentation import PERSON, Segmentation, Segmenter
from poleimage.sensors import SensorReading
from poleimage.sim import Dataset
from tests.app.conftest import Service
from tests.conftest import Drive, rings


def test_upload_detects_poles_and_stores_the_scan(
    service: Service, small_dataset: Dataset, small_drive: Drive
) -> None:
    res = service.upload(small_drive.scan(0, 0), small_drive.meta(0, 0))
    assert res.status_code == 201, res.text
    body = res.json()
    assert body["format"] == "kitti" and body["points"] == len(small_dataset.sessions[0].scan(0))
    assert body["pose"]["source"] in ("prior", "refined")
    assert len(body["detections"]) >= 1
    # an empty map: every pole seen is a candidate at its world position
    for d in body["detections"]:
        assert d["status"] == "candidate" and d["pole_id"] is not None and d["world_xy"] is not None
    assert service.count("/v1/scans") == 1
    assert service.get(f"/v1/scans/{body['id']}").json() == body
    obs = service.get(f"/v1/observations/{body['detections'][0]['observation_id']}")
    assert obs.status_code == 200 and obs.json()["scan_id"] == body["id"]
    png = service.get(f"/v1/observations/{body['detections'][0]['observation_id']}/image.png")
    assert png.status_code == 200 and png.content[:8] == b"\x89PNG\r\n\x1a\n"


class _AllPeople(Segmenter):
    """Calls every return a person's (no network: the service's wiring)."""

    def __init__(self) -> None:
        self.version = "all-people"

    def segment(
        self, points: np.ndarray, sensor: str | None = None, reading: SensorReading | None = None
    ) -> Segmentation:
        return Segmentation(np.full(len(points), PERSON, np.uint8), sensor or "HDL-64E", True)


def _upload_seen_as_people(service: Service, drive: Drive, i: int) -> dict[str, Any]:
    pipeline = service.client.app.state.service.pipeline  # type: ignore[attr-defined]
    segmenter, pipeline.segmenter = pipeline.segmenter, _AllPeople()
    try:
        res = service.upload(drive.scan(0, i), drive.meta(0, i))
    finally:
        pipeline.segmenter = segmenter
    assert res.status_code == 201, res.text
    body: dict[str, Any] = res.json()
    return body


def test_people_where_the_map_has_nothing_are_no_candidate_and_no_sighting_of_one(
    service: Service, small_drive: Drive
) -> None:
    people = _upload_seen_as_people(service, small_drive, 0)
    assert people["detections"]
    for d in people["detections"]:
        assert d["status"] == "movable" and d["pole_id"] is None and d["own_movable_share"] == 1.0
    assert service.count("/v1/poles") == 0
    seen = service.upload(small_drive.scan(0, 1), small_drive.meta(0, 1)).json()
    ids = {d["pole_id"] for d in seen["detections"] if d["status"] == "candidate"}
    assert ids and service.count("/v1/poles") == len(ids)
    counts = {i: service.get(f"/v1/poles/{i}").json()["observation_count"] for i in ids}
    # the same poles again, each of its own returns a person's: no sighting of the candidates
    again = _upload_seen_as_people(service, small_drive, 2)
    assert again["detections"] and all(d["status"] == "movable" for d in again["detections"])
    assert {i: service.get(f"/v1/poles/{i}").json()["observation_count"] for i in ids} == counts
    assert service.count("/v1/poles") == len(ids)


def test_retried_idempotency_key_returns_the_first_answer_and_stores_once(
    service: Service, small_drive: Drive
) -> None:
    raw, meta = small_drive.scan(0, 1), small_drive.meta(0, 1)
    first = service.upload(raw, meta, idempotency_key="scan-0001")
    again = service.upload(raw, meta, idempotency_key="scan-0001")
    assert first.status_code == 201 and again.status_code == 201
    assert again.json() == {**first.json(), "replayed": True}
    assert service.count("/v1/scans") == 1
    other = service.upload(small_drive.scan(0, 2), meta, idempotency_key="scan-0001")
    assert other.status_code == 409
    assert other.json()["detail"] == IDEMPOTENCY_REUSED.format(key="scan-0001")
    assert service.count("/v1/scans") == 1


def _npy(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr)
    return buf.getvalue()


def _bad_points(kind: str) -> bytes:
    pts = np.random.default_rng(0).uniform(-20, 20, (5000, 4)).astype(np.float32)
    if kind == "nan":
        pts[17, 1] = np.nan
    if kind == "inf":
        pts[3, 0] = np.inf
    if kind == "huge":
        pts[5, 2] = 3e7
    return pts.tobytes()


BAD_INPUTS = [
    ("truncated .bin", b"\x00" * 1000 + b"\x01\x02\x03", "000001.bin", 422, "16-byte points"),
    ("empty file", b"", "000001.bin", 422, "empty"),
    ("random bytes as .pcd", bytes(range(256)) * 8, "scan.pcd", 422, ".pcd"),
    ("unknown extension", b"hello world, not a scan", "scan.txt", 422, "unknown scan format"),
    ("NaN coordinates", _bad_points("nan"), "000001.bin", 422, "NaN"),
    ("infinite coordinates", _bad_points("inf"), "000001.bin", 422, "NaN or infinite"),
    ("huge coordinates", _bad_points("huge"), "000001.bin", 422, "1e+06 m"),
    ("zero points", _npy(np.zeros((0, 4), np.float32)), "s.npy", 422, "at least"),
    ("too few points", np.zeros((10, 4), np.float32).tobytes(), "000001.bin", 422, "at least 1000"),
    ("wrong dtype", _npy(np.array(["a", "b"])), "s.npy", 422, "numeric"),
    (
        "pickled object",
        b"\x93NUMPY\x01\x00v\x00{'descr': '|O', 'fortran_order': False, 'shape': (2,), }" + b" " * 50,
        "s.npy",
        422,
        "npy",
    ),
]


@pytest.mark.parametrize(
    ("content", "filename", "status", "says"), [b[1:] for b in BAD_INPUTS], ids=[b[0] for b in BAD_INPUTS]
)
def test_bad_scan_files_are_refused_and_nothing_is_stored(
    service: Service, content: bytes, filename: str, status: int, says: str
) -> None:
    res = service.upload(content, {"robot": "r1", "session": "s1"}, filename=filename)
    assert res.status_code == status, res.text
    assert says in res.json()["detail"]
    assert service.count("/v1/scans") == 0
    assert service.count("/v1/poles") == 0


BAD_METADATA: list[tuple[str, str, str]] = [
    ("malformed JSON", '{"robot": "r1", "session": ', "metadata"),
    ("missing robot", json.dumps({"session": "s1"}), "robot"),
    ("bad robot name", json.dumps({"robot": "r 1/..", "session": "s1"}), "robot"),
    ("unknown field", json.dumps({"robot": "r1", "session": "s1", "colour": "red"}), "colour"),
    (
        "non-orthonormal rotation",
        json.dumps(
            {
                "robot": "r1",
                "session": "s1",
                "pose_prior": {"matrix": [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]},
            }
        ),
        "orthonormal",
    ),
    (
        "pose matrix not 4x4",
        json.dumps({"robot": "r1", "session": "s1", "pose_prior": {"matrix": [[1, 0], [0, 1]]}}),
        "4x4",
    ),
    (
        "position beyond the world",
        json.dumps({"robot": "r1", "session": "s1", "pose_prior": {"x": 1e9, "y": 0, "yaw_deg": 0}}),
        "beyond",
    ),
    (
        "negative uncertainty",
        json.dumps(
            {"robot": "r1", "session": "s1", "pose_prior": {"x": 1, "y": 0, "yaw_deg": 0, "sigma_xy_m": -1}}
        ),
        "sigma_xy_m",
    ),
    ("half a pose", json.dumps({"robot": "r1", "session": "s1", "pose_prior": {"x": 1}}), "go together"),
    (
        "NaN in the pose",
        '{"robot": "r1", "session": "s1", "pose_prior": {"x": NaN, "y": 0, "yaw_deg": 0}}',
        "metadata",
    ),
    (
        "time without zone",
        json.dumps({"robot": "r1", "session": "s1", "captured_at": "2026-01-01T10:00:00"}),
        "timezone",
    ),
]


@pytest.mark.parametrize(
    ("metadata", "says"), [b[1:] for b in BAD_METADATA], ids=[b[0] for b in BAD_METADATA]
)
def test_bad_metadata_is_refused_and_nothing_is_stored(
    service: Service, small_drive: Drive, metadata: str, says: str
) -> None:
    res = service.upload(small_drive.scan(0, 0), metadata)
    assert res.status_code == 422, res.text
    body = res.json()
    assert says in body["detail"] and "metadata: metadata" not in body["detail"]
    # one shape for every error: the text, a machine code, the fields at fault
    assert body["code"] == "invalid" and body["errors"]
    assert all(e["loc"][:2] == ["body", "metadata"] and e["msg"] and e["type"] for e in body["errors"])
    assert service.count("/v1/scans") == 0


def test_scan_over_the_size_limit_answers_413(database_url: str, tmp_path: Any, small_drive: Drive) -> None:
    from tests.app.conftest import make_service

    for svc in make_service(database_url, tmp_path, max_upload_bytes=100_000):
        res = svc.upload(small_drive.scan(0, 0), small_drive.meta(0, 0))
        assert res.status_code == 413 and "limit" in res.json()["detail"]
        assert svc.count("/v1/scans") == 0


def test_unknown_ids_answer_404(service: Service) -> None:
    for path in (
        "/v1/scans/99",
        "/v1/poles/99",
        "/v1/poles/99/history",
        "/v1/changes/99",
        "/v1/observations/99",
    ):
        res = service.get(path)
        assert res.status_code == 404 and "does not exist" in res.json()["detail"], path
    assert service.get("/v1/map", version=3).status_code == 404
    assert service.post("/v1/changes/99/accept", {"note": ""}).status_code == 404


def test_upload_answers_the_segmentation_and_stores_the_labels(service: Service, small_drive: Drive) -> None:
    from app.core.blobs import unpack_labels, unpack_points
    from app.core.models import Observation

    res = service.upload(small_drive.scan(0, 2), small_drive.meta(0, 2, sensor="HDL-64E"))
    assert res.status_code == 201, res.text
    body = res.json()
    seg = body["segmentation"]
    assert (seg["sensor"], seg["judged"], seg["note"]) == ("HDL-64E", True, "")
    assert seg["segmenter"].startswith("segmenter-")
    assert sum(seg["returns"].values()) == body["points"]
    det = body["detections"][0]
    with service.client.app.state.service.sessions() as db:  # type: ignore[attr-defined]
        o = db.get(Observation, det["observation_id"])
        labels = unpack_labels(o.local_labels, 0)
        assert len(labels) == len(unpack_points(o.local_points)) > 0
        movable = float(np.isin(labels, (1, 2)).mean())
        assert o.movable_share == pytest.approx(movable) == pytest.approx(det["movable_share"])
        assert o.foliage_share == pytest.approx(float((labels == 3).mean()))


def test_upload_refuses_an_unknown_sensor_name(service: Service, small_drive: Drive) -> None:
    res = service.upload(small_drive.scan(0, 2), small_drive.meta(0, 2, sensor="HDL-16"))
    assert res.status_code == 422
    known = "'HDL-64E', 'HDL-32E', 'VLP-16', 'VLP-32C', 'VLS-128', 'OS1-64', 'OS1-128' or 'XT32'"
    assert res.json()["detail"] == f"metadata.sensor: Input should be {known}"
    assert service.count("/v1/scans") == 0


def test_upload_refuses_a_scan_of_another_sensor_than_it_names(service: Service, small_drive: Drive) -> None:
    res = service.upload(small_drive.scan(0, 2), small_drive.meta(0, 2, sensor="VLP-16"))
    assert res.status_code == 422
    assert res.json()["detail"] == (
        "the metadata names VLP-16: lasers from +15.0 to -15.0 degrees, but the scan has returns from +2.0 "
        "to -24.9 degrees (it looks like HDL-64E)"
    )
    assert service.count("/v1/scans") == 0


def test_upload_says_which_sensor_it_read_the_scan_as(service: Service, small_drive: Drive) -> None:
    told = service.upload(small_drive.scan(0, 2), small_drive.meta(0, 2)).json()
    named = service.upload(small_drive.scan(0, 3), small_drive.meta(0, 3, sensor="HDL-64E")).json()
    assert (told["sensor"], told["sensor_source"]) == ("HDL-64E", "told")
    assert (named["sensor"], named["sensor_source"]) == ("HDL-64E", "named")
    assert told["segmentation"]["sensor"] == "HDL-64E"


def test_upload_refuses_a_scan_of_no_known_sensor(service: Service) -> None:
    pts = rings(tuple(np.linspace(30.0, -10.0, 40)))
    res = service.upload(pts.tobytes(), {"robot": "r1", "session": "s"})
    assert res.status_code == 422
    assert res.json()["detail"].startswith(
        "the scan fits no known sensor: returns from +30.0 to -10.0 degrees; known: HDL-64E +2.0 to -24.9; "
    )
    assert service.count("/v1/scans") == 0


def test_an_answer_stored_before_segmentation_reads_back(service: Service, small_drive: Drive) -> None:
    from app.core.models import Scan

    body = service.upload(small_drive.scan(0, 3), small_drive.meta(0, 3)).json()
    old = {k: v for k, v in body.items() if k != "segmentation"}
    old["detections"] = [
        {k: v for k, v in d.items() if k not in ("movable_share", "foliage_share")}
        for d in body["detections"]
    ]
    with service.client.app.state.service.writes() as db:  # type: ignore[attr-defined]
        db.get(Scan, body["id"]).response = old
        db.commit()
    again = service.get(f"/v1/scans/{body['id']}")
    assert again.status_code == 200, again.text
    assert again.json()["segmentation"] is None
    assert again.json()["detections"][0]["movable_share"] is None


def _aware(text: str) -> datetime:
    t = datetime.fromisoformat(text)
    assert t.tzinfo is not None, f"{text}: a time without a zone"
    return t


def test_every_time_is_answered_with_its_zone_and_the_frame_as_sent(
    service: Service, small_drive: Drive
) -> None:
    taken = "2026-05-04T10:20:30.250000+02:00"
    meta = small_drive.meta(0, 0, captured_at=taken, frame=17)
    body = service.upload(small_drive.scan(0, 0), meta).json()
    assert body["frame"] == 17 and _aware(body["captured_at"]) == datetime.fromisoformat(taken)
    listed = service.get("/v1/scans").json()["data"][0]
    # the same instant in the list as in the answer (the database keeps UTC; SQLite keeps no offset)
    assert _aware(listed["captured_at"]) == datetime.fromisoformat(taken)
    assert _aware(listed["received_at"]) <= datetime.now(UTC)
    pole = body["detections"][0]["pole_id"]
    detail = service.get(f"/v1/poles/{pole}").json()
    assert _aware(detail["created_at"]) <= datetime.now(UTC) and _aware(detail["last_seen_at"])
    keys = service.get("/v1/keys", key=service.admin).json()["data"]
    assert all(_aware(k["created_at"]) for k in keys)


def test_poleimage_detect_reads_what_the_service_reads_and_answers_the_same(
    service: Service, small_dataset: Dataset, small_drive: Drive, tmp_path: Path
) -> None:
    from typer.testing import CliRunner

    from poleimage.cli import app
    from poleimage.io.writers import write_pcd

    pcd = tmp_path / "scan.pcd"  # a PCD as Open3D writes them, not only KITTI .bin
    pcd.write_bytes(write_pcd(small_dataset.sessions[0].scan(3).points))
    res = CliRunner().invoke(app, ["detect", str(pcd), "--json", str(tmp_path / "poles.json")])
    assert res.exit_code == 0, res.output
    printed = json.loads((tmp_path / "poles.json").read_text())[str(pcd)]
    answer = service.upload(pcd.read_bytes(), small_drive.meta(0, 3), filename="scan.pcd").json()
    assert len(printed) == len(answer["detections"]) >= 1
    for mine, theirs in zip(printed, answer["detections"], strict=True):
        for key in ("index", "x", "y", "z", "range_m", "radius_m", "height_m", "score", "lean_deg"):
            assert mine[key] == theirs[key], key
        assert mine["movable"] == (theirs["status"] == "movable")
