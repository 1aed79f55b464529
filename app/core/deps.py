"""Typed dependencies: the database session, the caller's key by role, the scan pipeline."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Annotated

from fastapi import Depends, Header, Path, Request, Security
from fastapi.security import APIKeyHeader, HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from app.core.security import Principal, authenticate, require_role
from app.core.state import ServiceState
from poleimage.plan import LEVELS

MAX_ID = 2**53  # ids and offsets beyond this are no row's: refused as input, before any query
IdPath = Annotated[int, Path(ge=0, le=MAX_ID)]
# a tile of the plan view (``poleimage.plan``): its level and its index along x or y
LevelPath = Annotated[int, Path(ge=0, le=LEVELS - 1, description="the plan level: 0 has 0.5 m pixels")]
TilePath = Annotated[int, Path(ge=-(2**28), le=2**28, description="the tile's index along the axis")]


def get_state(request: Request) -> ServiceState:
    state: ServiceState = request.app.state.service
    return state


StateDep = Annotated[ServiceState, Depends(get_state)]


def get_db(state: StateDep) -> Iterator[Session]:
    with state.sessions() as db:
        yield db


SessionDep = Annotated[Session, Depends(get_db)]


def get_write_db(state: StateDep) -> Iterator[Session]:
    with state.writes() as db:
        yield db


WriteSessionDep = Annotated[Session, Depends(get_write_db)]


# the two ways to send a key, as the OpenAPI document's security schemes (its Authorize button)
BEARER = HTTPBearer(auto_error=False, scheme_name="bearer", description="Authorization: Bearer <key>")
API_KEY = APIKeyHeader(
    name="X-API-Key", auto_error=False, scheme_name="apiKey", description="X-API-Key: <key>"
)


def _principal(role: str) -> Callable[..., Principal]:
    def dep(
        db: SessionDep,
        bearer: Annotated[HTTPAuthorizationCredentials | None, Security(BEARER)],
        x_api_key: Annotated[str | None, Security(API_KEY)],
        authorization: Annotated[str | None, Header(include_in_schema=False)] = None,
    ) -> Principal:
        key = x_api_key
        if authorization:  # another scheme than Bearer is no key, whatever X-API-Key says
            key = bearer.credentials.strip() if bearer is not None else None
        return require_role(authenticate(db, key), role)

    return dep


RobotDep = Annotated[Principal, Depends(_principal("robot"))]
OperatorDep = Annotated[Principal, Depends(_principal("operator"))]
AdminDep = Annotated[Principal, Depends(_principal("admin"))]
