"""What /v1/changes reads and answers: proposals, their evidence, decisions (pydantic models)."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, Field

from app.core.deps import MAX_ID
from app.core.models import Change, ChangeKind

PNG = {"content": {"image/png": {}}, "description": "a PNG picture"}


class RegionPublic(BaseModel):
    kind: str
    cells: int
    bearing_from_deg: float
    bearing_to_deg: float
    z_from_m: float
    z_to_m: float


class DriftPoint(BaseModel):
    observation_id: int
    scan_id: int
    robot: str
    session: str
    at: datetime
    drift: float | None
    threshold: float | None
    exceeds: bool | None
    evidence: bool


class EvidenceRegion(BaseModel):
    kind: Literal["added", "removed"]
    cells: int
    volume_m3: float
    z_from_m: float = Field(description="above the pole's base")
    z_to_m: float
    bearing_deg: float = Field(description="of the region's centre from the pole, counter-clockwise from +x")
    distance_m: float = Field(description="of the region's centre from the pole's axis")
    centre: list[float] = Field(description="x, y, z, map frame")
    score: float | None = Field(
        None, description="the scorer's: the probability that the region is a real change (None: before it)"
    )


class PassEvidence(BaseModel):
    """What the pass that proposed a ``changed`` proposal saw, against the pole's reference."""

    proposed_by: str = Field(description="the pass: robot/session")
    scans: int
    nearest_m: float = Field(description="the nearest the pass came to the pole")
    compared: float = Field(description="share of the pole's 3 m cylinder both the pass and reference saw")
    unknown: float = Field(description="share that either did not see (occluded or out of view)")
    foliage_changed_m3: float = Field(description="foliage grown or trimmed: listed, never proposed")
    regions: list[EvidenceRegion] = Field(description="added and removed regions, the best scored first")
    scorer: str = Field("volume", description="the scorer that scored them (its version)")
    rule: Literal["score", "plate"] = Field(
        "score",
        description="why it was proposed: its best region's score beyond the threshold, or a sign's plate "
        "gone from its post (a removed region at the pole's axis, above head height)",
    )


class TiltEvidence(BaseModel):
    """What the pass that proposed a ``tilted`` proposal saw of the pole's shaft, against its reference."""

    proposed_by: str = Field(description="the pass: robot/session")
    scans: int = Field(description="its scans that saw enough of the shaft to measure its lean")
    nearest_m: float = Field(description="the nearest the pass came to the pole")
    reference_lean: list[float] = Field(description="the map's lean of the shaft: dx/dz, dy/dz, map frame")
    pass_lean: list[float] = Field(description="the pass's (the median of its scans')")
    reference_deg: float = Field(description="the map's lean from the vertical, degrees")
    pass_deg: float = Field(description="the pass's")
    change_deg: float = Field(description="the angle between the two")
    azimuth_deg: float = Field(description="toward which the top moved, counter-clockwise from +x")


class ChangePublic(BaseModel):
    id: int
    pole_id: int
    kind: str
    status: str
    created_at: datetime
    description: str
    drift: float | None
    threshold: float | None
    observation_ids: list[int]
    decided_by: str | None
    decided_at: datetime | None
    decision_note: str | None
    map_version: int | None
    support: int = Field(description="passes that support it, the proposing one included")
    passes: dict[str, Literal["supports", "contradicts", "unseen"]] | None = Field(
        None, description="each pass (robot/session) that looked at its region since, and what it saw"
    )
    evidence: PassEvidence | TiltEvidence | None = Field(
        None, description="a changed proposal's pass and its regions; a tilted one's pass and leans"
    )


class CandidateEvidence(BaseModel):
    """What tells a real new pole from a false one, over the candidate's sightings (the latest 200)."""

    sightings: int
    passes: int = Field(description="robot/session passes that saw it")
    sessions: int
    scatter_m: float | None = Field(description="median distance of the sightings from their mean")
    height_m: float | None = Field(description="median height seen above its base")
    height_max_m: float
    radius_m: float | None
    lean_deg: float | None = Field(description="median angle of its shaft from the vertical")
    leans_measured: int = Field(description="sightings that saw enough of the shaft to measure it")
    score: float | None = Field(description="the detector's median score")
    nearest_m: float = Field(description="the nearest a sighting came")
    movable_share: float | None = Field(
        description="median share of the returns around it on vehicles/people"
    )


class ChangeDetail(ChangePublic):
    regions: list[RegionPublic]
    drift_series: list[DriftPoint]
    candidate: CandidateEvidence | None = Field(
        None, description="a new pole's sightings: what tells a real pole from a false one"
    )
    images: dict[str, str] = Field(description="URLs of the reference, observed and difference PNGs")


class ChangesPublic(BaseModel):
    data: list[ChangePublic]
    count: int


class Decision(BaseModel):
    note: str = Field("", max_length=2000)


class Rejection(BaseModel):
    reason: str = Field(min_length=1, max_length=2000)


class BatchAccept(BaseModel):
    ids: list[Annotated[int, Field(ge=0, le=MAX_ID)]] | None = Field(
        None, max_length=10_000, description="the changes to accept; or all pending of a kind"
    )
    kind: ChangeKind | None = None
    note: str = Field("", max_length=2000)


class Published(BaseModel):
    map_version: int
    accepted: list[int]


def public(ch: Change) -> dict[str, Any]:
    return ChangePublic.model_validate(ch, from_attributes=True).model_dump()
