"""Each sensor's view of a pole: kept as scans are identified, made again with a new reference, and read by
identification in place of the reference, while drift is still measured against the reference."""

from __future__ import annotations

from datetime import UTC, datetime

import numpy as np
import pytest
from sqlalchemy import select

from app.core.blobs import pack_vector, unpack_vector
from app.core.models import Change, EncoderVersion, Observation, Pole, PoleState, PoleView
from app.maps.views import MIN_VIEW_OBSERVATIONS, add_to_views, seen_by, view_descriptors
from app.scans.service import _DbMap
from poleimage.matching import MapPoles
from tests.app.conftest import Service
from tests.conftest import Drive


def _views(service: Service) -> dict[tuple[int, str], tuple[int, np.ndarray]]:
    with service.client.app.state.service.sessions() as db:  # type: ignore[attr-defined]
        return {
            (v.pole_id, v.sensor): (v.observations, unpack_vector(v.descriptor_sum))
            for v in db.scalars(select(PoleView))
        }


def _posed_observations(service: Service) -> dict[int, list[np.ndarray]]:
    with service.client.app.state.service.sessions() as db:  # type: ignore[attr-defined]
        rows = db.scalars(
            select(Observation).where(Observation.pole_id.is_not(None), Observation.wx.is_not(None))
        )
        out: dict[int, list[np.ndarray]] = {}
        for o in rows:
            assert o.pole_id is not None
            out.setdefault(o.pole_id, []).append(unpack_vector(o.descriptor))
        return out


def test_a_sensors_view_of_a_pole_sums_its_posed_observations(service: Service, small_drive: Drive) -> None:
    for i in range(10):
        assert service.upload(small_drive.scan(0, i), small_drive.meta(0, i)).status_code == 201
    views, seen = _views(service), _posed_observations(service)
    # the town's scans are told as the HDL-64E's; every pole seen with a pose has its view, of exactly those
    assert {s for _, s in views} == {"HDL-64E"}
    assert {p for p, _ in views} == set(seen)
    for pole_id, descs in seen.items():
        n, total = views[(pole_id, "HDL-64E")]
        assert n == len(descs)
        np.testing.assert_allclose(total, np.sum(descs, axis=0), atol=1e-5)

    # the map from them; accepting makes each view again from the observations of its new reference, alike
    assert service.post("/v1/changes/accept", {"kind": "new", "note": "map drive"}).status_code == 200
    after = _views(service)
    for key, (n, total) in after.items():
        assert n == views[key][0]
        np.testing.assert_allclose(total, views[key][1], atol=1e-5)

    # a later pass with a prior (a scan of the map drive again): each pole it identifies counts once more
    res = service.upload(small_drive.scan(0, 5), {**small_drive.meta(0, 5), "session": "again"}).json()
    identified = [d for d in res["detections"] if d["status"] == "identified"]
    assert identified
    later = _views(service)
    for d in identified:
        assert later[(d["pole_id"], "HDL-64E")][0] == after[(d["pole_id"], "HDL-64E")][0] + 1
    # the history says which sensors have seen the pole, and whether their view stands in for the reference
    pole_id = identified[0]["pole_id"]
    views = service.get(f"/v1/poles/{pole_id}/history").json()["views"]
    assert [(v["sensor"], v["observations"], v["stands_in"]) for v in views] == [
        ("HDL-64E", later[(pole_id, "HDL-64E")][0], later[(pole_id, "HDL-64E")][0] >= MIN_VIEW_OBSERVATIONS)
    ]


def test_identification_reads_the_view_and_drift_the_reference(service: Service, small_drive: Drive) -> None:
    for i in range(10):
        assert service.upload(small_drive.scan(0, i), small_drive.meta(0, i)).status_code == 201
    assert service.post("/v1/changes/accept", {"kind": "new", "note": "map drive"}).status_code == 200
    state = service.client.app.state.service  # type: ignore[attr-defined]
    with state.sessions() as db:
        viewed = view_descriptors(db, "HDL-64E", state.encoder.version)
        mapped, _ = _DbMap(db, state, "HDL-64E").mapped()
        unseen, _ = _DbMap(db, state, None).mapped()
        refs = {
            st.pole_id: unpack_vector(st.descriptor)
            for st in db.scalars(select(PoleState).where(PoleState.version_to.is_(None)))
            if st.descriptor is not None
        }
    # candidates have views too (they stand in once a candidate is mapped); the mapped poles here all do
    assert set(mapped.ids.tolist()) <= set(viewed)
    for k, pole_id in enumerate(mapped.ids.tolist()):
        want = viewed.get(pole_id, refs[pole_id])
        np.testing.assert_allclose(mapped.descriptors[k], want, atol=1e-6)
        np.testing.assert_allclose(unseen.descriptors[k], refs[pole_id], atol=1e-6)  # no sensor: references
    # a view differs from the reference (single scans' mean against the pass's merged image)
    assert any(np.linalg.norm(viewed[p] - refs[p]) > 0.05 for p in refs)

    res = service.upload(small_drive.scan(0, 5), {**small_drive.meta(0, 5), "session": "again"}).json()
    drifted = [d for d in res["detections"] if d["status"] == "identified" and d["drift"] is not None]
    assert drifted
    with state.sessions() as db:
        for d in drifted:
            obs = db.get(Observation, d["observation_id"])
            assert obs is not None
            drift_want = float(np.linalg.norm(unpack_vector(obs.descriptor) - refs[d["pole_id"]]))
            assert d["drift"] == pytest.approx(drift_want, abs=1e-5)


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_a_view_stands_in_only_for_a_mapped_pole_seen_often_enough(service: Service) -> None:
    state = service.client.app.state.service  # type: ignore[attr-defined]
    enc = state.encoder.version
    now = datetime.now(UTC)
    a, b = np.eye(4, dtype=np.float32)[0], np.eye(4, dtype=np.float32)[1]
    with state.writes() as db:
        poles = [Pole(status="mapped", x=0.0, y=0.0, z=0.0, radius=0.1) for _ in range(3)]
        db.add_all(poles)
        db.flush()
        ids = [p.id for p in poles]
        for _ in range(MIN_VIEW_OBSERVATIONS):
            add_to_views(db, [(ids[0], "VLP-16", enc, 2.0 * a)], now)
        add_to_views(db, [(ids[0], "VLP-16", enc, 2.0 * b)], now)
        for _ in range(MIN_VIEW_OBSERVATIONS - 1):  # one short of standing in
            add_to_views(db, [(ids[1], "VLP-16", enc, b)], now)
        add_to_views(db, [(ids[2], "HDL-64E", enc, a)], now)
        add_to_views(db, [(ids[2], "HDL-64E", enc, a)], now)
        db.flush()
        views = view_descriptors(db, "VLP-16", enc)
        assert list(views) == [ids[0]]
        mean = (MIN_VIEW_OBSERVATIONS * a + b) / np.linalg.norm(MIN_VIEW_OBSERVATIONS * a + b)
        np.testing.assert_allclose(views[ids[0]], mean, atol=1e-6)
        assert view_descriptors(db, "VLP-16", "another-encoder") == {}
        assert pack_vector(views[ids[0]]) != pack_vector(a)
    nan = np.full(4, np.nan, np.float32)
    arrays = MapPoles(
        np.array(ids[:2], np.int64),
        np.zeros((2, 2)),
        np.zeros(2),
        np.stack([nan, nan]),
        np.array([True, False]),
    )
    swapped = seen_by(arrays, {ids[0]: views[ids[0]], ids[1]: views[ids[0]]})
    np.testing.assert_allclose(swapped.descriptors[0], views[ids[0]])
    assert np.isnan(swapped.descriptors[1]).all()  # a candidate keeps no descriptor
    assert np.isnan(arrays.descriptors).all()  # the arrays given stay as they were


def _mapped_with_observations(service: Service, small_drive: Drive) -> tuple[int, list[int]]:
    """After a map drive of ten scans and a first map: a mapped pole with four or more posed
    observations, and their ids in order."""
    for i in range(10):
        assert service.upload(small_drive.scan(0, i), small_drive.meta(0, i)).status_code == 201
    assert service.post("/v1/changes/accept", {"kind": "new", "note": "map drive"}).status_code == 200
    with service.client.app.state.service.sessions() as db:  # type: ignore[attr-defined]
        for pole in db.scalars(select(Pole).where(Pole.status == "mapped").order_by(Pole.id)):
            ids = list(
                db.scalars(
                    select(Observation.id)
                    .where(Observation.pole_id == pole.id, Observation.wx.is_not(None))
                    .order_by(Observation.id)
                )
            )
            if len(ids) >= 4:
                return pole.id, ids
    raise AssertionError("no mapped pole seen four times")


def _accept(service: Service, pole_id: int, kind: str, observation_ids: list[int]) -> None:
    """A proposal of ``kind`` for the pole from those observations on, accepted by the operator."""
    with service.client.app.state.service.writes() as db:  # type: ignore[attr-defined]
        ch = Change(pole_id=pole_id, kind=kind, status="pending", observation_ids=observation_ids)
        db.add(ch)
        db.commit()
        change_id = ch.id
    assert service.post(f"/v1/changes/{change_id}/accept", {"note": kind}).status_code == 200


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_an_accepted_change_makes_the_views_of_its_observations_only(
    service: Service, small_drive: Drive
) -> None:
    pole_id, ids = _mapped_with_observations(service, small_drive)
    state = service.client.app.state.service  # type: ignore[attr-defined]
    _accept(service, pole_id, "changed", ids[2:])
    n, total = _views(service)[(pole_id, "HDL-64E")]
    with state.sessions() as db:
        since = [unpack_vector(db.get(Observation, k).descriptor) for k in ids[2:]]
    assert n == len(ids) - 2  # the two before the change's first evidence are no longer of it
    np.testing.assert_allclose(total, np.sum(since, axis=0), atol=1e-5)
    # a removal leaves the views be; the pole is no longer mapped: its view stands in for nothing
    _accept(service, pole_id, "removed", [])
    assert _views(service)[(pole_id, "HDL-64E")][0] == len(ids) - 2
    views = service.get(f"/v1/poles/{pole_id}/history").json()["views"]
    assert [(v["sensor"], v["stands_in"]) for v in views] == [("HDL-64E", False)]
    with state.sessions() as db:
        assert view_descriptors(db, "HDL-64E", state.encoder.version, [pole_id]) == {}


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_reembedding_makes_the_views_again_of_the_new_descriptors(
    service: Service, small_drive: Drive
) -> None:
    pole_id, _ = _mapped_with_observations(service, small_drive)
    state = service.client.app.state.service  # type: ignore[attr-defined]
    before = _views(service)
    old = state.encoder.version
    # the stored observations as another encoder's: reembedding encodes them with the running one again
    with state.writes() as db:
        db.add(EncoderVersion(id="an-older-encoder", meta={}))
        db.flush()
        for o in db.scalars(select(Observation)):
            o.encoder_version = "an-older-encoder"
        for v in db.scalars(select(PoleView)):
            v.encoder_version = "an-older-encoder"
        db.commit()
    with state.sessions() as db:
        assert view_descriptors(db, "HDL-64E", old, [pole_id]) == {}  # another encoder's: not compared
    res = service.client.post("/v1/encoders/reembed", headers=service.auth(service.admin))
    assert res.status_code == 200, res.text
    after = _views(service)
    assert set(after) == set(before)
    for key, (n, total) in after.items():
        assert n == before[key][0]
        np.testing.assert_allclose(total, before[key][1], atol=1e-4)
    with state.sessions() as db:
        assert {v.encoder_version for v in db.scalars(select(PoleView))} == {old}
