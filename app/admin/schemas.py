"""What the admin routes read and answer (pydantic models)."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, Field


class KeyCreate(BaseModel):
    name: str = Field(min_length=1, max_length=100)
    role: Literal["robot", "operator", "admin"]


class KeyPublic(BaseModel):
    id: int
    name: str
    role: str
    prefix: str
    created_at: datetime
    revoked_at: datetime | None


class KeyCreated(KeyPublic):
    key: str = Field(description="the key itself: shown this once, never stored")


class CalibrationCreate(BaseModel):
    false_alarm_rate: float | None = Field(None, gt=0.0, lt=0.5, description="default: the service's setting")


class CalibrationPublic(BaseModel):
    id: int
    encoder_version: str
    created_at: datetime
    created_by: str
    false_alarm_rate: float
    observations: int
    thresholds: dict[str, Any]


class AuditPublic(BaseModel):
    id: int
    at: datetime
    actor: str
    action: str
    target: str
    detail: dict[str, Any]


class KeysPublic(BaseModel):
    data: list[KeyPublic]
    count: int


class AuditsPublic(BaseModel):
    data: list[AuditPublic]
    count: int


class ReembedPublic(BaseModel):
    encoder_version: str
    map_version: int = Field(description="the version with the re-embedded states; 0 when none needed it")
    states: int
    observations: int


class EncoderPublic(BaseModel):
    id: str
    created_at: datetime
    meta: dict[str, Any]
    running: bool


class EncodersPublic(BaseModel):
    data: list[EncoderPublic]
    count: int
