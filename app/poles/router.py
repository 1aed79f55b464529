"""/v1/poles and /v1/observations: what the service knows of each pole, its history and its pictures."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query, Response
from sqlalchemy.orm import Session

from app.changes.schemas import PNG, public
from app.core.deps import MAX_ID, IdPath, RobotDep, SessionDep, StateDep
from app.core.errors import BadInputError
from app.core.models import Observation, Pole, PoleState, Scan
from app.core.render import pole_image_png
from app.maps.service import current_state
from app.maps.views import stands_in
from app.poles.pictures import ObservationPicture, get_observation, observation_png
from app.poles.schemas import (
    HistoryPublic,
    ObservationPublic,
    PolePublic,
    PolesPublic,
    StatePublic,
)
from app.poles.service import find_poles, get_pole, reference_image
from app.poles.service import pole_history as history_of

router = APIRouter(tags=["poles"])


def state_public(st: PoleState) -> dict[str, Any]:
    return StatePublic.model_validate(st, from_attributes=True).model_dump()


def pole_public(db: Session, pole: Pole) -> dict[str, Any]:
    st = current_state(db, pole.id)
    d = PolePublic.model_validate({**pole.__dict__, "state": None}).model_dump()
    d["state"] = None if st is None else state_public(st)
    return d


def observation_public(o: Observation, s: Scan) -> dict[str, Any]:
    return {
        "id": o.id,
        "scan_id": s.id,
        "robot": s.robot,
        "session": s.session,
        "at": s.captured_at or s.received_at,
        "pole_id": o.pole_id,
        "range_m": o.range_m,
        "world_xy": None if o.wx is None or o.wy is None else (o.wx, o.wy),
        "drift": o.drift,
        "threshold": o.threshold,
        "exceeds": o.exceeds,
        "residual_m": o.residual_m,
        "encoder_version": o.encoder_version,
    }


def parse_bbox(bbox: str | None) -> tuple[float, float, float, float] | None:
    if bbox is None:
        return None
    try:
        x0, y0, x1, y1 = (float(v) for v in bbox.split(","))
    except ValueError as e:
        raise BadInputError("bbox must be four numbers: min_x,min_y,max_x,max_y") from e
    if not (x0 <= x1 and y0 <= y1):
        raise BadInputError("bbox must have min_x <= max_x and min_y <= max_y")
    return x0, y0, x1, y1


@router.get("/v1/poles", response_model=PolesPublic)
def list_poles(
    db: SessionDep,
    _who: RobotDep,
    bbox: Annotated[str | None, Query(description="min_x,min_y,max_x,max_y (world metres)")] = None,
    status: Literal["candidate", "mapped", "removed", "rejected"] | None = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Annotated[int, Query(ge=0, le=MAX_ID)] = 0,
) -> dict[str, Any]:
    """Poles by bounding box and status, by id."""
    rows, count = find_poles(db, parse_bbox(bbox), status, limit, offset)
    return {"data": [pole_public(db, p) for p in rows], "count": count}


@router.get("/v1/poles/{pole_id}", response_model=PolePublic)
def get_pole_detail(db: SessionDep, _who: RobotDep, pole_id: IdPath) -> dict[str, Any]:
    """One pole and its current map state."""
    return pole_public(db, get_pole(db, pole_id))


@router.get("/v1/poles/{pole_id}/history", response_model=HistoryPublic)
def pole_history(
    db: SessionDep,
    state: StateDep,
    _who: RobotDep,
    pole_id: IdPath,
    limit: Annotated[int, Query(ge=1, le=5000, description="latest observations")] = 500,
) -> dict[str, Any]:
    """A pole's states by map version, its observations with their drift, and its changes with decisions."""
    h = history_of(db, pole_id, limit)
    return {
        "pole": pole_public(db, h.pole),
        "states": [state_public(s) for s in h.states],
        "observations": [observation_public(o, s) for o, s in h.observations[::-1]],
        "changes": [public(c) for c in h.changes],
        "versions": h.published,
        "views": [
            {
                "sensor": v.sensor,
                "encoder_version": v.encoder_version,
                "observations": v.observations,
                "stands_in": stands_in(h.pole, v, state.encoder.version),
                "updated_at": v.updated_at,
            }
            for v in h.views
        ],
    }


@router.get("/v1/poles/{pole_id}/image.png", responses={200: PNG}, response_class=Response)
def pole_reference_image(
    db: SessionDep,
    _who: RobotDep,
    pole_id: IdPath,
    version: Annotated[int | None, Query(ge=0, le=2**31)] = None,
) -> Response:
    """The pole's reference Pole-Image in the map now, or at ``version``."""
    return Response(pole_image_png(reference_image(db, pole_id, version)), media_type="image/png")


@router.get("/v1/observations/{observation_id}", response_model=ObservationPublic)
def get_observation_detail(db: SessionDep, _who: RobotDep, observation_id: IdPath) -> dict[str, Any]:
    """One observation of a pole."""
    return observation_public(*get_observation(db, observation_id))


@router.get("/v1/observations/{observation_id}/{picture}.png", responses={200: PNG}, response_class=Response)
def observation_picture(
    db: SessionDep, _who: RobotDep, observation_id: IdPath, picture: ObservationPicture
) -> Response:
    """The observation's Pole-Image, its local points seen from above, or from the side (is it upright?)."""
    return Response(observation_png(db, observation_id, picture), media_type="image/png")
