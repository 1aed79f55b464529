"""What the maps routes read and answer (pydantic models)."""

from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel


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


class VersionsPublic(BaseModel):
    data: list[VersionPublic]
    count: int


class PlanTilePublic(BaseModel):
    tx: int
    ty: int
    bounds: tuple[float, float, float, float]  # x0, y0, x1, y1, map frame, metres
    version: int
    scans: int
    updated_at: datetime
    href: str


class PlanPublic(BaseModel):
    level: int
    cell_m: float
    tile_m: float
    tile_px: int
    version: int
    tiles: list[PlanTilePublic]
    count: int
