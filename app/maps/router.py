"""/v1/map: the map now or as it was, its versions, diffs between them, GeoJSON and GeoPackage."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, Response
from fastapi.responses import JSONResponse

from app.core.deps import LevelPath, RobotDep, SessionDep, StateDep, TilePath
from app.core.errors import ConflictError
from app.core.models import PoleState
from app.core.paging import LimitQuery, OffsetQuery
from app.core.state import ServiceState
from app.maps.geo import NO_ORIGIN, MapOrigin, feature_collection, geopackage
from app.maps.plan import plan_tile, tile_png, tiles_in
from app.maps.schemas import (
    DiffPublic,
    MapPublic,
    PlanPublic,
    VersionsPublic,
)
from app.maps.service import check_version, latest_version, states_at, versions_page
from poleimage.plan import LEVELS, TILE_PX, cell_m, tile_m

router = APIRouter(prefix="/v1/map", tags=["map"])
VersionQuery = Annotated[int | None, Query(ge=0, le=2**31, description="a map version; default: the latest")]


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


@router.get("/versions", response_model=VersionsPublic)
def list_versions(
    db: SessionDep, _who: RobotDep, limit: LimitQuery = 100, offset: OffsetQuery = 0
) -> dict[str, Any]:
    """The published map versions, oldest first."""
    rows, count = versions_page(db, limit, offset)
    return {"data": rows, "count": count}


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


GEO_RESPONSES: dict[int | str, dict[str, Any]] = {
    409: {"description": "no POLEIMAGE_MAP_ORIGIN is set: the map has no place on Earth"}
}


def _origin(state: ServiceState) -> MapOrigin:
    origin = state.settings.origin
    if origin is None:
        raise ConflictError(NO_ORIGIN)
    return origin


@router.get(
    "/geojson",
    response_class=JSONResponse,
    responses={200: {"content": {"application/geo+json": {}}}, **GEO_RESPONSES},
)
def map_geojson(
    state: StateDep, db: SessionDep, _who: RobotDep, version: VersionQuery = None
) -> JSONResponse:
    """The map as an RFC 7946 GeoJSON FeatureCollection: WGS 84 longitude and latitude by the map's origin
    (``POLEIMAGE_MAP_ORIGIN``), the map frame's x, y, z in each pole's properties. 409 without an origin."""
    origin = _origin(state)
    v = check_version(db, version)
    body = feature_collection(origin, [map_pole(st) for st in states_at(db, v)], f"poleimage map v{v}")
    return JSONResponse(body, media_type="application/geo+json")


@router.get(
    "/gpkg",
    response_class=Response,
    responses={200: {"content": {"application/geopackage+sqlite3": {}}}, **GEO_RESPONSES},
)
def map_geopackage(state: StateDep, db: SessionDep, _who: RobotDep, version: VersionQuery = None) -> Response:
    """The map as a GeoPackage for GIS (one point layer ``poles`` in WGS 84, the map frame's x, y, z as
    fields). 409 without an origin."""
    origin = _origin(state)
    v = check_version(db, version)
    data = geopackage(origin, [map_pole(st) for st in states_at(db, v)], "poles")
    return Response(
        data,
        media_type="application/geopackage+sqlite3",
        headers={"Content-Disposition": f'attachment; filename="poleimage-map-v{v}.gpkg"'},
    )


@router.get("/plan", response_model=PlanPublic)
def get_plan(
    db: SessionDep,
    _who: RobotDep,
    level: Annotated[
        int, Query(ge=0, le=LEVELS - 1, description="0 has 0.5 m pixels, each level 8 times coarser")
    ] = 0,
    x0: Annotated[float, Query(ge=-1e9, le=1e9)] = -1e9,
    y0: Annotated[float, Query(ge=-1e9, le=1e9)] = -1e9,
    x1: Annotated[float, Query(ge=-1e9, le=1e9)] = 1e9,
    y1: Annotated[float, Query(ge=-1e9, le=1e9)] = 1e9,
    version: VersionQuery = None,
) -> dict[str, Any]:
    """The plan view's tiles at ``level`` that meet the box (map frame, metres): the static returns of every
    posed scan from above, as of map ``version`` (default: now, with the scans since the latest version)."""
    v = None if version is None else check_version(db, version)
    tiles = tiles_in(db, level, (min(x0, x1), min(y0, y1), max(x0, x1), max(y0, y1)), v)
    return {
        "level": level,
        "cell_m": cell_m(level),
        "tile_m": tile_m(level),
        "tile_px": TILE_PX,
        "version": latest_version(db) if v is None else v,
        "tiles": [plan_tile(t) for t in tiles],
        "count": len(tiles),
    }


@router.get(
    "/plan/{level}/{tx}/{ty}.png", response_class=Response, responses={200: {"content": {"image/png": {}}}}
)
def get_plan_tile(
    db: SessionDep, _who: RobotDep, level: LevelPath, tx: TilePath, ty: TilePath, version: VersionQuery = None
) -> Response:
    """One tile of the plan view as a PNG, north (+y) up: the ground pale, structure dark, trees green,
    transparent where no scan saw; as of map ``version`` (default: now)."""
    v = None if version is None else check_version(db, version)
    return Response(
        tile_png(db, level, tx, ty, v),
        media_type="image/png",
        headers={"Cache-Control": "private, max-age=60"},
    )
