"""/v1/scans: upload and read back scans."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, File, Form, Header, Query, UploadFile
from pydantic import BaseModel, ValidationError

from app.core.deps import MAX_ID, IdPath, RobotDep, SessionDep, StateDep
from app.core.errors import BadInputError, TooLargeError, errors_text, field_errors
from app.scans.schemas import ScanMetadata, ScanPublic
from app.scans.service import find_scans, get_scan_row, process_scan

router = APIRouter(prefix="/v1/scans", tags=["scans"])


def _inlined(schema: dict[str, Any]) -> dict[str, Any]:
    """A JSON schema with its ``$defs`` put in place of their references (the metadata's models refer to
    none of themselves), so that it stands alone inside the OpenAPI document."""
    defs = schema.pop("$defs", {})

    def walk(node: Any) -> Any:
        if isinstance(node, dict):
            ref = node.get("$ref", "")
            if ref.startswith("#/$defs/"):
                return walk(defs[ref.removeprefix("#/$defs/")])
            return {k: walk(v) for k, v in node.items()}
        if isinstance(node, list):
            return [walk(v) for v in node]
        return node

    out: dict[str, Any] = walk(schema)
    return out


# the metadata form field's own schema, for the OpenAPI document (the field is a JSON string)
METADATA_SCHEMA = _inlined(ScanMetadata.model_json_schema())


class ScanSummary(BaseModel):
    id: int
    robot: str
    session: str
    captured_at: str | None
    received_at: str
    points: int
    detections: int
    identified: int
    pose_source: str


class ScansPublic(BaseModel):
    data: list[ScanSummary]
    count: int


@router.post("", response_model=ScanPublic, status_code=201)
def upload_scan(
    state: StateDep,
    who: RobotDep,
    file: Annotated[UploadFile, File(description="the scan: KITTI .bin, .pcd, .ply, .npy, .las or .laz")],
    metadata: Annotated[
        str,
        Form(
            description="the scan's metadata as JSON (its schema: contentSchema): robot, session, frame, "
            "captured_at, pose_prior, format, sensor",
            json_schema_extra={"contentMediaType": "application/json", "contentSchema": METADATA_SCHEMA},
        ),
    ],
    idempotency_key: Annotated[str | None, Header(max_length=200)] = None,
) -> dict[str, Any]:
    """Upload one scan: detect its poles, identify them, estimate the pose, store it, propose changes."""
    try:
        meta = ScanMetadata.model_validate_json(metadata)
    except ValidationError as e:
        # where in the metadata for a person (metadata.pose_prior.x: ...), where in the request for a program
        faults = [{**f, "loc": ["metadata", *f["loc"]]} for f in field_errors(e.errors())]
        raise BadInputError(errors_text(faults), [{**f, "loc": ["body", *f["loc"]]} for f in faults]) from e
    limit = state.settings.max_upload_bytes
    raw = file.file.read(limit + 1)
    if len(raw) > limit:
        raise TooLargeError(f"scan file is over the limit of {limit} bytes")
    key = (idempotency_key or "").strip() or None  # an empty header is no key
    return process_scan(state, who, meta, metadata, raw, file.filename or "scan", key)


@router.get("", response_model=ScansPublic)
def list_scans(
    db: SessionDep,
    _who: RobotDep,
    robot: str | None = None,
    session: str | None = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Annotated[int, Query(ge=0, le=MAX_ID)] = 0,
) -> dict[str, Any]:
    """Scans, newest first, by robot and session."""
    rows, count = find_scans(db, robot, session, limit, offset)
    return {
        "data": [
            {
                "id": s.id,
                "robot": s.robot,
                "session": s.session,
                "captured_at": None if s.captured_at is None else s.captured_at.isoformat(),
                "received_at": s.received_at.isoformat(),
                "points": s.points,
                "detections": s.detections,
                "identified": s.identified,
                "pose_source": s.pose_source,
            }
            for s in rows
        ],
        "count": count,
    }


@router.get("/{scan_id}", response_model=ScanPublic)
def get_scan(db: SessionDep, _who: RobotDep, scan_id: IdPath) -> dict[str, Any]:
    """One scan as its robot was answered."""
    return get_scan_row(db, scan_id).response
