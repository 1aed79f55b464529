"""The FastAPI app factory. Nothing happens at import: the engine is built in the lifespan."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from sqlalchemy import text

import poleimage
from app.core.db import make_engine
from app.core.settings import Settings, get_settings


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the service. ``settings`` default to the ``POLEIMAGE_*`` environment."""
    cfg = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if cfg.database_url is None:
            cfg.data_dir.mkdir(parents=True, exist_ok=True)
        engine = make_engine(cfg.resolved_database_url)
        app.state.engine = engine
        try:
            yield
        finally:
            engine.dispose()

    app = FastAPI(
        title="poleimage",
        version=poleimage.__version__,
        summary="Map maintenance for LiDAR robot fleets with Pole-Image descriptors.",
        lifespan=lifespan,
    )

    @app.get("/healthz", tags=["ops"])
    def healthz() -> dict[str, str]:
        """Liveness: the process answers."""
        return {"status": "ok", "version": poleimage.__version__}

    @app.get("/readyz", tags=["ops"])
    def readyz(request: Request) -> JSONResponse:
        """Readiness: the database answers a query."""
        try:
            with request.app.state.engine.connect() as conn:
                conn.execute(text("SELECT 1"))
        except Exception as exc:  # any driver error means not ready
            return JSONResponse({"status": "unavailable", "detail": f"database: {type(exc).__name__}"}, 503)
        return JSONResponse({"status": "ok"})

    return app
