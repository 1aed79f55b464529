"""What the poles routes read and answer (pydantic models)."""

from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel, Field, computed_field

from app.changes.schemas import ChangePublic
from app.core.schemas import XY
from poleimage.change.lean import lean_deg


class StatePublic(BaseModel):
    id: int
    version_from: int
    version_to: int | None
    present: bool
    x: float
    y: float
    z: float
    radius: float
    encoder_version: str | None
    change_id: int | None
    lean: XY | None = Field(
        None, description="the shaft's lean in the map (dx/dz, dy/dz, map frame; None: not measured)"
    )

    @computed_field  # type: ignore[prop-decorator]
    @property
    def lean_deg(self) -> float | None:
        """The shaft's lean from the vertical, degrees."""
        return None if self.lean is None else lean_deg((self.lean[0], self.lean[1]))


class PolePublic(BaseModel):
    id: int
    status: str
    x: float
    y: float
    z: float
    radius: float
    created_at: datetime
    last_seen_at: datetime | None
    observation_count: int
    state: StatePublic | None


class PolesPublic(BaseModel):
    data: list[PolePublic]
    count: int


class ObservationPublic(BaseModel):
    id: int
    scan_id: int
    robot: str
    session: str
    at: datetime
    pole_id: int | None
    range_m: float
    world_xy: XY | None
    drift: float | None
    threshold: float | None
    exceeds: bool | None
    residual_m: float | None
    encoder_version: str


class ViewPublic(BaseModel):
    sensor: str = Field(description="the sensor the scans were read as")
    encoder_version: str
    observations: int = Field(
        description="its observations of the pole (a mapped pole's: those of its reference and since)"
    )
    stands_in: bool = Field(
        description="identification compares that sensor's scans with this view instead of the reference "
        "(a mapped pole's view by the running encoder, of two observations or more)"
    )
    updated_at: datetime


class HistoryPublic(BaseModel):
    pole: PolePublic
    states: list[StatePublic]
    observations: list[ObservationPublic]
    changes: list[ChangePublic]
    versions: dict[int, datetime]
    views: list[ViewPublic] = Field(description="each sensor's view of the pole, by sensor")
