"""/healthz, /readyz, /metrics, /favicon.ico."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, Response
from fastapi.responses import FileResponse, JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

import poleimage
from app.core.db import database_trouble
from app.core.deps import StateDep

router = APIRouter(tags=["ops"])


@router.get("/healthz")
def healthz() -> dict[str, str]:
    """Liveness: the process answers."""
    return {"status": "ok", "version": poleimage.__version__}


@router.get("/readyz")
def readyz(state: StateDep) -> JSONResponse:
    """Readiness: the database answers a query and the encoder is loaded."""
    trouble = database_trouble(state.engine)
    if trouble is not None:
        return JSONResponse({"status": "unavailable", "detail": f"database: {trouble}"}, 503)
    return JSONResponse({"status": "ok", "encoder": state.encoder.version})


@router.get("/metrics", response_class=Response)
def metrics(state: StateDep) -> Response:
    """Prometheus metrics of this worker."""
    return Response(generate_latest(state.metrics.registry), media_type=CONTENT_TYPE_LATEST)


FAVICON = Path(__file__).resolve().parents[1] / "console" / "static" / "favicon.ico"


@router.get("/favicon.ico", include_in_schema=False)
def favicon() -> FileResponse:
    """The service's icon (browsers ask for it on every page)."""
    return FileResponse(
        FAVICON, media_type="image/x-icon", headers={"Cache-Control": "public, max-age=86400"}
    )
