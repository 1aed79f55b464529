"""The service's tables (SQLAlchemy 2.0 typed models). The migrations in migrations/ create them; the app
never calls create_all.

A pole's state (position, reference descriptor and Pole-Image, encoder) is valid from the map version that
made it (``version_from``) until the one that replaced it (``version_to``, NULL while current); the map as of
version N is every present state with version_from <= N < version_to.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any, Literal, get_args

from sqlalchemy import (
    JSON,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    Text,
    UniqueConstraint,
    func,
)
from sqlalchemy.engine import Dialect
from sqlalchemy.orm import Mapped, mapped_column
from sqlalchemy.types import TypeDecorator

from app.core.db import Base

ROLES = ("robot", "operator", "admin")
POLE_STATUSES = ("candidate", "mapped", "removed", "rejected")
ChangeKind = Literal["changed", "tilted", "new", "removed"]
CHANGE_KINDS: tuple[ChangeKind, ...] = get_args(ChangeKind)
CHANGE_STATUSES = ("pending", "accepted", "rejected", "withdrawn")


class UtcDateTime(TypeDecorator[datetime]):
    """An instant, stored in UTC and read back aware from every database (SQLite keeps no offset: a naive
    time read from it is UTC), so that every answer gives its times with a zone."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            value = value.replace(tzinfo=UTC)  # the service's own naive times are UTC
        value = value.astimezone(UTC)
        return value.replace(tzinfo=None) if dialect.name == "sqlite" else value

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


def _now() -> Mapped[datetime]:
    return mapped_column(UtcDateTime(), server_default=func.now(), nullable=False)


class ApiKey(Base):
    """An API key: only its SHA-256 is stored; ``prefix`` (not secret) finds the row."""

    __tablename__ = "api_keys"
    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(100))
    role: Mapped[str] = mapped_column(String(16))
    prefix: Mapped[str] = mapped_column(String(16), unique=True)
    key_hash: Mapped[str] = mapped_column(String(64))
    created_at: Mapped[datetime] = _now()
    revoked_at: Mapped[datetime | None] = mapped_column(UtcDateTime())


class EncoderVersion(Base):
    """An encoder that made descriptors: its version string and checkpoint metadata."""

    __tablename__ = "encoder_versions"
    id: Mapped[str] = mapped_column(String(100), primary_key=True)
    meta: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    created_at: Mapped[datetime] = _now()


class MapVersion(Base):
    """One published map: version 1 is the first accepted set of poles."""

    __tablename__ = "map_versions"
    number: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=False)
    created_at: Mapped[datetime] = _now()
    author: Mapped[str] = mapped_column(String(100))
    note: Mapped[str] = mapped_column(Text, default="")
    changes: Mapped[int] = mapped_column(Integer, default=0)


class Pole(Base):
    """A pole the service knows: a candidate (seen, not yet in the map), mapped, removed or rejected."""

    __tablename__ = "poles"
    id: Mapped[int] = mapped_column(primary_key=True)
    status: Mapped[str] = mapped_column(String(16), index=True)
    x: Mapped[float] = mapped_column(Float)
    y: Mapped[float] = mapped_column(Float)
    z: Mapped[float] = mapped_column(Float)
    radius: Mapped[float] = mapped_column(Float)
    created_at: Mapped[datetime] = _now()
    last_seen_at: Mapped[datetime | None] = mapped_column(UtcDateTime())
    observation_count: Mapped[int] = mapped_column(Integer, default=0)
    miss_count: Mapped[int] = mapped_column(Integer, default=0)
    # observations up to this id were judged by a decision already: they never raise a change again
    judged_until: Mapped[int] = mapped_column(Integer, default=0)
    # observations up to this id made the pole's current reference: a calibration leaves them out (they would
    # match it too well), but not the passes of a change withdrawn or rejected since (the false alarms it
    # must hold)
    reference_until: Mapped[int] = mapped_column(Integer, default=0, server_default="0")

    __table_args__ = (Index("ix_poles_xy", "x", "y"),)


class PoleState(Base):
    """A pole's accepted state between two map versions."""

    __tablename__ = "pole_states"
    id: Mapped[int] = mapped_column(primary_key=True)
    pole_id: Mapped[int] = mapped_column(ForeignKey("poles.id"), index=True)
    version_from: Mapped[int] = mapped_column(ForeignKey("map_versions.number"), index=True)
    version_to: Mapped[int | None] = mapped_column(ForeignKey("map_versions.number"), index=True)
    present: Mapped[bool] = mapped_column(Boolean, default=True)
    x: Mapped[float] = mapped_column(Float)
    y: Mapped[float] = mapped_column(Float)
    z: Mapped[float] = mapped_column(Float)
    radius: Mapped[float] = mapped_column(Float)
    descriptor: Mapped[bytes | None] = mapped_column(LargeBinary)
    image: Mapped[bytes | None] = mapped_column(LargeBinary)
    encoder_version: Mapped[str | None] = mapped_column(ForeignKey("encoder_versions.id"))
    change_id: Mapped[int | None] = mapped_column(ForeignKey("changes.id"))
    # the static reference with visibility: the summed votes of the observations that made this state
    # (poleimage.change.evidence.Votes.to_bytes; None: made before the service kept votes, or no posed one)
    votes: Mapped[bytes | None] = mapped_column(LargeBinary)
    # the reference's lean (dx/dz, dy/dz, world frame): the median of those observations' (None: unknown)
    lean_x: Mapped[float | None] = mapped_column(Float)
    lean_y: Mapped[float | None] = mapped_column(Float)

    @property
    def lean(self) -> tuple[float, float] | None:
        return None if self.lean_x is None or self.lean_y is None else (self.lean_x, self.lean_y)


class PoleView(Base):
    """How one sensor sees one pole: the sum of the descriptors of its posed observations by that sensor (by
    one encoder): of a candidate, all of them; of a mapped pole, those its reference was made of and every
    one since (``app.maps.views``). Identification compares a scan's poles with the mean of
    its own sensor's view where it has one (a 16-laser sensor's Pole-Image of a pole mapped with a 64-laser
    one is nothing like the map's), and with the map's reference elsewhere."""

    __tablename__ = "pole_views"
    __table_args__ = (UniqueConstraint("pole_id", "sensor", "encoder_version", name="uq_pole_view"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    pole_id: Mapped[int] = mapped_column(ForeignKey("poles.id"), index=True)
    sensor: Mapped[str] = mapped_column(String(32))
    encoder_version: Mapped[str] = mapped_column(ForeignKey("encoder_versions.id"))
    observations: Mapped[int] = mapped_column(Integer)
    descriptor_sum: Mapped[bytes] = mapped_column(LargeBinary)  # float32 (D,): app.core.blobs.pack_vector
    updated_at: Mapped[datetime] = mapped_column(UtcDateTime(), nullable=False)


class Scan(Base):
    """One uploaded scan; ``response`` is what the robot was told, replayed for a retried Idempotency-Key."""

    __tablename__ = "scans"
    id: Mapped[int] = mapped_column(primary_key=True)
    robot: Mapped[str] = mapped_column(String(64), index=True)
    session: Mapped[str] = mapped_column(String(64), index=True)
    captured_at: Mapped[datetime | None] = mapped_column(UtcDateTime())
    # the robot's number of the scan in its session (every scan its sensor took counted; None: not said)
    frame: Mapped[int | None] = mapped_column(Integer)
    received_at: Mapped[datetime] = _now()
    api_key_id: Mapped[int] = mapped_column(ForeignKey("api_keys.id"))
    idempotency_key: Mapped[str | None] = mapped_column(String(200))
    request_sha256: Mapped[str] = mapped_column(String(64))
    file_name: Mapped[str] = mapped_column(String(255))
    file_format: Mapped[str] = mapped_column(String(16))
    points: Mapped[int] = mapped_column(Integer)
    pose: Mapped[list[float] | None] = mapped_column(JSON)
    pose_source: Mapped[str] = mapped_column(String(16))
    pose_prior: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    detections: Mapped[int] = mapped_column(Integer)
    identified: Mapped[int] = mapped_column(Integer)
    encoder_version: Mapped[str] = mapped_column(ForeignKey("encoder_versions.id"))
    # what the segmenter made of the scan: sensor, judged, note, returns per class (None: stored before)
    segmentation: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    response: Mapped[dict[str, Any]] = mapped_column(JSON)

    __table_args__ = (UniqueConstraint("api_key_id", "idempotency_key", name="uq_scans_idempotency"),)


class Observation(Base):
    """One detected pole in one scan: where, its descriptor, its Pole-Image and the points around it."""

    __tablename__ = "observations"
    id: Mapped[int] = mapped_column(primary_key=True)
    scan_id: Mapped[int] = mapped_column(ForeignKey("scans.id"), index=True)
    pole_id: Mapped[int | None] = mapped_column(ForeignKey("poles.id"), index=True)
    detection: Mapped[int] = mapped_column(Integer)
    sx: Mapped[float] = mapped_column(Float)
    sy: Mapped[float] = mapped_column(Float)
    sz: Mapped[float] = mapped_column(Float)
    wx: Mapped[float | None] = mapped_column(Float)
    wy: Mapped[float | None] = mapped_column(Float)
    wz: Mapped[float | None] = mapped_column(Float)
    range_m: Mapped[float] = mapped_column(Float)
    radius: Mapped[float] = mapped_column(Float)
    height: Mapped[float] = mapped_column(Float)
    score: Mapped[float] = mapped_column(Float)
    descriptor: Mapped[bytes] = mapped_column(LargeBinary)
    encoder_version: Mapped[str] = mapped_column(ForeignKey("encoder_versions.id"))
    image: Mapped[bytes] = mapped_column(LargeBinary)
    # "world": columns are world bearings (the scan had a pose); "sensor": the sensor's own bearings
    image_frame: Mapped[str] = mapped_column(String(8))
    sensor_bearing_deg: Mapped[float | None] = mapped_column(Float)
    local_points: Mapped[bytes] = mapped_column(LargeBinary)
    # the segmenter's class of each local point (uint8: static, vehicle, person, foliage); None: stored
    # before the service segmented scans
    local_labels: Mapped[bytes | None] = mapped_column(LargeBinary)
    movable_share: Mapped[float | None] = mapped_column(Float)  # of the local points: vehicles and people
    foliage_share: Mapped[float | None] = mapped_column(Float)
    residual_m: Mapped[float | None] = mapped_column(Float)
    drift: Mapped[float | None] = mapped_column(Float)
    threshold: Mapped[float | None] = mapped_column(Float)
    exceeds: Mapped[bool | None] = mapped_column(Boolean)
    # this scan's votes in the pole's evidence grid (None: no pose, or not a known pole), and the pass's
    # score against the pole's reference as of this scan, its threshold and whether it exceeded it
    votes: Mapped[bytes | None] = mapped_column(LargeBinary)
    pass_score: Mapped[float | None] = mapped_column(Float)
    pass_threshold: Mapped[float | None] = mapped_column(Float)
    pass_scorer: Mapped[str | None] = mapped_column(String(64))  # the scorer's version (scorer.Scorer)
    pass_exceeds: Mapped[bool | None] = mapped_column(Boolean)
    # the shaft's lean (dx/dz, dy/dz, world frame; None: no pose, or too little of the shaft seen)
    lean_x: Mapped[float | None] = mapped_column(Float)
    lean_y: Mapped[float | None] = mapped_column(Float)
    created_at: Mapped[datetime] = _now()

    @property
    def lean(self) -> tuple[float, float] | None:
        return None if self.lean_x is None or self.lean_y is None else (self.lean_x, self.lean_y)


class Change(Base):
    """A proposed map update and, once decided, the decision."""

    __tablename__ = "changes"
    id: Mapped[int] = mapped_column(primary_key=True)
    pole_id: Mapped[int] = mapped_column(ForeignKey("poles.id"), index=True)
    kind: Mapped[str] = mapped_column(String(16), index=True)
    status: Mapped[str] = mapped_column(String(16), index=True)
    created_at: Mapped[datetime] = _now()
    reference_state_id: Mapped[int | None] = mapped_column(
        Integer
    )  # pole_states.id; no FK: states point here
    observation_ids: Mapped[list[int]] = mapped_column(JSON)
    drift: Mapped[float | None] = mapped_column(Float)
    threshold: Mapped[float | None] = mapped_column(Float)
    description: Mapped[str] = mapped_column(Text, default="")
    decided_by: Mapped[str | None] = mapped_column(String(100))
    decided_at: Mapped[datetime | None] = mapped_column(UtcDateTime())
    decision_note: Mapped[str | None] = mapped_column(Text)
    map_version: Mapped[int | None] = mapped_column(ForeignKey("map_versions.number"))
    # a "changed" proposal's evidence: the pass that raised it, its regions, the proposed region's cells (a
    # "tilted" one's: the pass, the reference's lean and the pass's);
    # passes: "robot/session" -> supports, contradicts or unseen; support: the passes that support it
    evidence: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    passes: Mapped[dict[str, str] | None] = mapped_column(JSON)
    support: Mapped[int] = mapped_column(Integer, default=0, server_default="0")


class Calibration(Base):
    """Drift thresholds for one encoder, computed from observations of unchanged poles."""

    __tablename__ = "calibrations"
    id: Mapped[int] = mapped_column(primary_key=True)
    encoder_version: Mapped[str] = mapped_column(ForeignKey("encoder_versions.id"), index=True)
    created_at: Mapped[datetime] = _now()
    created_by: Mapped[str] = mapped_column(String(100))
    false_alarm_rate: Mapped[float] = mapped_column(Float)
    observations: Mapped[int] = mapped_column(Integer)
    thresholds: Mapped[dict[str, Any]] = mapped_column(JSON)


class AuditEntry(Base):
    """Who did what to what, and when: decisions, calibrations, keys."""

    __tablename__ = "audit_log"
    id: Mapped[int] = mapped_column(primary_key=True)
    at: Mapped[datetime] = _now()
    actor: Mapped[str] = mapped_column(String(100))
    action: Mapped[str] = mapped_column(String(32), index=True)
    target: Mapped[str] = mapped_column(String(64))
    detail: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)


class PlanTile(Base):
    """One tile of the plan view (``poleimage.plan``): how many posed scans saw the ground, structure and
    trees in each of its pixels. A tile is kept per map version: the row of version N counts every scan
    received before version N was published (the scans since the latest version count in the row of
    latest + 1), so the plan as of version N is the newest row of each tile with ``version`` <= N."""

    __tablename__ = "plan_tiles"
    __table_args__ = (UniqueConstraint("level", "tx", "ty", "version", name="uq_plan_tile"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    level: Mapped[int] = mapped_column(Integer)
    tx: Mapped[int] = mapped_column(Integer)
    ty: Mapped[int] = mapped_column(Integer)
    version: Mapped[int] = mapped_column(Integer)
    counts: Mapped[bytes] = mapped_column(LargeBinary)  # poleimage.plan.pack_tile
    scans: Mapped[int] = mapped_column(Integer, default=0)
    updated_at: Mapped[datetime] = mapped_column(UtcDateTime(), nullable=False)
