"""The map's plan view over HTTP: posed scans counted into tiles per map version, listed and drawn."""

from __future__ import annotations

import io
import math
from typing import Any

from PIL import Image

from poleimage.plan import tile_m
from poleimage.sim import Dataset
from tests.app.conftest import Service
from tests.conftest import Drive


def _tile_of(x: float, y: float, level: int) -> tuple[int, int]:
    return math.floor(x / tile_m(level)), math.floor(y / tile_m(level))


def test_posed_scans_draw_the_plan_view_kept_per_map_version(
    service: Service, small_dataset: Dataset, small_drive: Drive
) -> None:
    poses = small_dataset.sessions[0].poses
    for i in range(6):
        assert service.upload(small_drive.scan(0, i), small_drive.meta(0, i)).status_code == 201
    home = _tile_of(float(poses[0][0, 3]), float(poses[0][1, 3]), 0)

    def listed(**params: Any) -> dict[tuple[int, int], dict[str, Any]]:
        res = service.get("/v1/map/plan", **params)
        assert res.status_code == 200, res.text
        body = res.json()
        assert body["count"] == len(body["tiles"])
        return {(t["tx"], t["ty"]): t for t in body["tiles"]}

    before = listed()
    assert before[home]["scans"] == 6 and before[home]["version"] == 1  # the version to come
    x0, y0 = home[0] * 128.0, home[1] * 128.0
    assert before[home]["bounds"] == [x0, y0, x0 + 128.0, y0 + 128.0]
    # every level counts every scan; at 8 km a tile holds the whole drive
    assert [t["scans"] for t in listed(level=2).values()] == [6]

    # a map version, then two scans more: version 1's plan keeps the six
    new = service.get("/v1/changes", status="pending", kind="new").json()["data"]
    assert service.post(f"/v1/changes/{new[0]['id']}/accept", {}).status_code == 200
    for i in (6, 7):
        assert service.upload(small_drive.scan(0, i), small_drive.meta(0, i)).status_code == 201
    now, then = listed(), listed(version=1)
    assert now[home]["scans"] == 8 and now[home]["version"] == 2
    assert then[home]["scans"] == 6 and then[home]["version"] == 1
    assert listed(version=0) == {}  # before the first version: nothing had been published yet

    png = service.get(f"/v1/map/plan/0/{home[0]}/{home[1]}.png")
    assert png.status_code == 200 and png.headers["content-type"] == "image/png"
    img = Image.open(io.BytesIO(png.content))
    assert img.size == (256, 256) and img.mode == "RGBA"
    alpha = img.getchannel("A")
    assert alpha.getextrema() == (0, 255)  # some of it unseen, some of it walls or trees
    older = service.get(f"/v1/map/plan/0/{home[0]}/{home[1]}.png", version=1).content
    assert older != png.content  # two scans more darkened what they saw again

    far = service.get("/v1/map/plan/0/9999/9999.png")
    assert (
        far.status_code == 404 and "no scan has drawn plan tile 9999,9999 of level 0" in far.json()["detail"]
    )
    assert service.get("/v1/map/plan/3/0/0.png").status_code == 422
    assert service.get("/v1/map/plan", level=3).status_code == 422
    assert service.get("/v1/map/plan", version=9).status_code == 404
    box = listed(x0=x0 + 1, y0=y0 + 1, x1=x0 + 2, y1=y0 + 2)
    assert list(box) == [home]


def test_an_unreadable_plan_tile_is_drawn_again_and_refuses_no_scan(
    service: Service, small_dataset: Dataset, small_drive: Drive
) -> None:
    from sqlalchemy import update

    from app.core.models import PlanTile

    assert service.upload(small_drive.scan(0, 0), small_drive.meta(0, 0)).status_code == 201
    with service.client.app.state.service.writes() as db:  # type: ignore[attr-defined]
        db.execute(update(PlanTile).values(counts=b"not a tile"))
        db.commit()
    res = service.upload(small_drive.scan(0, 1), small_drive.meta(0, 1))
    assert res.status_code == 201, res.text
    pose = small_dataset.sessions[0].poses[1]
    tx, ty = _tile_of(float(pose[0, 3]), float(pose[1, 3]), 0)
    png = service.get(f"/v1/map/plan/0/{tx}/{ty}.png")
    assert (
        png.status_code == 200 and Image.open(io.BytesIO(png.content)).getchannel("A").getextrema()[1] == 255
    )
