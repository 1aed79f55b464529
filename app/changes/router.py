"""/v1/changes: proposed map updates, their evidence, and decisions."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Body, Query, Response

from app.changes.evidence import PICTURES, Picture, evidence, picture_png
from app.changes.schemas import (
    PNG,
    BatchAccept,
    ChangeDetail,
    ChangePublic,
    ChangesPublic,
    Decision,
    Published,
    Rejection,
    public,
)
from app.changes.service import decide, find_changes, get_change, pending_ids
from app.core.deps import MAX_ID, IdPath, OperatorDep, RobotDep, SessionDep, StateDep, WriteSessionDep
from app.core.models import ChangeKind

router = APIRouter(prefix="/v1/changes", tags=["changes"])


@router.get("", response_model=ChangesPublic)
def list_changes(
    db: SessionDep,
    _who: RobotDep,
    status: Literal["pending", "accepted", "rejected", "withdrawn"] | None = None,
    kind: ChangeKind | None = None,
    pole_id: Annotated[int | None, Query(ge=0, le=MAX_ID)] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Annotated[int, Query(ge=0, le=MAX_ID)] = 0,
) -> dict[str, Any]:
    """Proposed map updates, oldest first, by status and kind."""
    rows, count = find_changes(db, status, kind, pole_id, limit, offset)
    return {"data": [public(c) for c in rows], "count": count}


@router.get("/{change_id}", response_model=ChangeDetail)
def get_change_detail(db: SessionDep, _who: RobotDep, change_id: IdPath) -> dict[str, Any]:
    """A proposal with its evidence: drift series against the threshold, what changed where, the pictures."""
    ch = get_change(db, change_id)
    base = f"/v1/changes/{ch.id}"
    return {**public(ch), **evidence(db, ch), "images": {k: f"{base}/{k}.png" for k in PICTURES}}


@router.get("/{change_id}/{picture}.png", responses={200: PNG}, response_class=Response)
def change_picture(db: SessionDep, _who: RobotDep, change_id: IdPath, picture: Picture) -> Response:
    """The reference or observed Pole-Image, their difference (green added, red removed), or the drift."""
    return Response(picture_png(db, change_id, picture), media_type="image/png")


@router.post("/accept", response_model=Published)
def accept_many(state: StateDep, db: WriteSessionDep, who: OperatorDep, body: BatchAccept) -> dict[str, Any]:
    """Accept several pending changes (by ids, or all of a kind) as one new map version."""
    ids = pending_ids(db, body.ids, body.kind)
    number, changes = decide(db, ids, "accept", who, body.note, state.encoder)
    return {"map_version": number, "accepted": [c.id for c in changes]}


@router.post("/{change_id}/accept", response_model=ChangePublic)
def accept_one(
    state: StateDep,
    db: WriteSessionDep,
    who: OperatorDep,
    change_id: IdPath,
    body: Annotated[Decision | None, Body()] = None,
) -> dict[str, Any]:
    """Accept a pending change: a new map version with the pole's new state. 409 if already decided. The
    body (a note) may be left out."""
    get_change(db, change_id)
    _, (ch,) = decide(db, [change_id], "accept", who, "" if body is None else body.note, state.encoder)
    return public(ch)


@router.post("/{change_id}/reject", response_model=ChangePublic)
def reject_one(
    state: StateDep, db: WriteSessionDep, who: OperatorDep, change_id: IdPath, body: Rejection
) -> dict[str, Any]:
    """Reject a pending change with a reason; the map stays. 409 if already decided."""
    get_change(db, change_id)
    _, (ch,) = decide(db, [change_id], "reject", who, body.reason, state.encoder)
    return public(ch)
