"""/v1/map: the map now or as it was, its versions, diffs between them, GeoJSON."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any

from fastapi import APIRouter, Query
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from sqlalchemy import select

from app.core.deps import RobotDep, SessionDep
from app.core.models import MapVersion, PoleState
from app.maps.service import check_version, states_at

router = APIRouter(prefix="/v1/map", tags=["map"])
VersionQuery = Annotated[int | None, Query(ge=0, le=2**31, description="a map version; default: the latest")]


class MapPole(BaseModel):
    pole_id: int
    state_id: int
    x: float
    y: float
    z: float
    radius: float
    encoder_version: str | None
    since_version: int


class MapPublic(BaseModel):
    version: int
    poles: list[MapPole]
    count: int


class VersionPublic(BaseModel):
    number: int
    created_at: datetime
    author: str
    note: str
    changes: int


class DiffPublic(BaseModel):
    from_version: int
    to_version: int
    added: list[MapPole]
    removed: list[MapPole]
    changed: list[dict[str, MapPole]]


def map_pole(st: PoleState) -> dict[str, Any]:
    return {
        "pole_id": st.pole_id,
        "state_id": st.id,
        "x": st.x,
        "y": st.y,
        "z": st.z,
        "radius": st.radius,
        "encoder_version": st.encoder_version,
        "since_version": st.version_from,
    }


@router.get("", response_model=MapPublic)
def get_map(db: SessionDep, _who: RobotDep, version: VersionQuery = None) -> dict[str, Any]:
    """The map's poles now, or as they were at ``version`` (0: the empty map before the first version)."""
    v = check_version(db, version)
    poles = [map_pole(st) for st in states_at(db, v)]
    return {"version": v, "poles": poles, "count": len(poles)}


@router.get("/versions", response_model=list[VersionPublic])
def list_versions(db: SessionDep, _who: RobotDep) -> list[Any]:
    """Every published map version, oldest first."""
    return list(db.scalars(select(MapVersion).order_by(MapVersion.number)))


@router.get("/diff", response_model=DiffPublic)
def diff_versions(
    db: SessionDep,
    _who: RobotDep,
    from_version: Annotated[int, Query(alias="from", ge=0, le=2**31)],
    to_version: Annotated[int | None, Query(alias="to", ge=0, le=2**31)] = None,
) -> dict[str, Any]:
    """What differs between two map versions: poles added, removed, and with a new state."""
    a = check_version(db, from_version)
    b = check_version(db, to_version)
    sa = {st.pole_id: st for st in states_at(db, a)}
    sb = {st.pole_id: st for st in states_at(db, b)}
    return {
        "from_version": a,
        "to_version": b,
        "added": [map_pole(sb[p]) for p in sorted(sb.keys() - sa.keys())],
        "removed": [map_pole(sa[p]) for p in sorted(sa.keys() - sb.keys())],
        "changed": [
            {"from": map_pole(sa[p]), "to": map_pole(sb[p])}
            for p in sorted(sa.keys() & sb.keys())
            if sa[p].id != sb[p].id
        ],
    }


@router.get("/geojson", response_class=JSONResponse)
def map_geojson(db: SessionDep, _who: RobotDep, version: VersionQuery = None) -> JSONResponse:
    """The map as a GeoJSON FeatureCollection of points (the map's own metric frame, not WGS 84)."""
    v = check_version(db, version)
    features = [
        {
            "type": "Feature",
            "id": st.pole_id,
            "geometry": {"type": "Point", "coordinates": [st.x, st.y, st.z]},
            "properties": {k: val for k, val in map_pole(st).items() if k not in ("x", "y", "z")},
        }
        for st in states_at(db, v)
    ]
    body = {"type": "FeatureCollection", "name": f"poleimage map v{v}", "features": features}
    return JSONResponse(body, media_type="application/geo+json")
