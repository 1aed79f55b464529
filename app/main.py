"""The FastAPI app factory. Nothing happens at import: the engine and the encoder are made in the lifespan."""

from __future__ import annotations

import logging
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI, Request, Response
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles
from sqlalchemy.exc import DataError, OperationalError
from sqlalchemy.orm import sessionmaker
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

import poleimage
from app.admin.router import router as admin_router
from app.changes.router import router as changes_router
from app.console.auth import SignInRequiredError
from app.console.router import error_page as console_error_page
from app.console.router import router as console_router
from app.core.db import make_engine, upgrade
from app.core.errors import (
    ERROR_RESPONSES,
    HTTP_CODES,
    BadInputError,
    ServiceError,
    error_response,
    errors_text,
    field_errors,
    service_error_handler,
)
from app.core.models import EncoderVersion
from app.core.settings import Settings, get_settings
from app.core.state import ServiceState
from app.maps.router import router as maps_router
from app.ops.router import router as ops_router
from app.poles.router import router as poles_router
from app.scans.router import router as scans_router
from poleimage.pipeline import PipelinePool, PipelineUnavailableError, ScanCrashedError

logger = logging.getLogger(__name__)
VENDOR = "/console/static/vendor"  # the documentation pages' own scripts and styles


def _open(cfg: Settings) -> ServiceState:
    import torch

    from poleimage.descriptor.encoder import Encoder
    from poleimage.pipeline import PipelineConfig, ScanPipeline
    from poleimage.segmentation import SegmentationConfig

    if cfg.database_url is None:
        cfg.data_dir.mkdir(parents=True, exist_ok=True)
    url = cfg.resolved_database_url
    engine = make_engine(url)
    write_engine = make_engine(url, immediate=True) if url.startswith("sqlite") else engine
    if cfg.migrate_on_start:
        try:
            upgrade(write_engine)
        except OperationalError as e:  # the database may come up later; /readyz says so meanwhile
            logger.warning("database not reachable at start, not migrated (%s)", type(e).__name__)
    torch.set_num_threads(cfg.torch_threads)
    encoder = Encoder.load(cfg.model_path)
    processes = cfg.resolved_pipeline_processes
    seg_path = None if cfg.segmenter_path is None else str(cfg.segmenter_path)
    pipe_cfg = PipelineConfig(
        segmentation=SegmentationConfig(model_path=seg_path), window_scans=cfg.window_scans
    )
    pipeline: ScanPipeline | PipelinePool
    if processes:
        pipeline = PipelinePool(
            encoder, cfg.model_path, pipe_cfg, processes=processes, torch_threads=cfg.torch_threads
        )
        pipeline.start()
        logger.info("scan pipeline in %d worker processes", processes)
    else:
        pipeline = ScanPipeline(encoder, pipe_cfg)
    state = ServiceState(
        settings=cfg,
        engine=engine,
        sessions=sessionmaker(engine, expire_on_commit=False),
        writes=sessionmaker(write_engine, expire_on_commit=False),
        encoder=encoder,
        pipeline=pipeline,
        # console sessions are signed with this (the setting's, or the one kept in the data dir)
        console_secret=cfg.resolved_console_secret(),
    )
    try:
        with state.writes() as db:
            if db.get(EncoderVersion, encoder.version) is None:
                meta = {k: v for k, v in encoder.meta.items() if isinstance(v, str | int | float)}
                db.add(EncoderVersion(id=encoder.version, meta=meta))
                db.commit()
    except OperationalError as e:
        logger.warning("database not reachable at start (%s); /readyz reports it", type(e).__name__)
    return state


def _console_page(request: Request) -> bool:
    """A console page (HTML errors); its pictures and the API answer JSON."""
    path = request.url.path
    return path.startswith("/console") and not path.startswith(("/console/img/", "/console/static/"))


def _plain_route(request: Request, path: str, root_path: str) -> str | None:
    """The template of the plain route a request took where the scope names none (the mounted static files
    put none there), matched on its path as it came in (``path``, ``root_path``: a mount rewrites them);
    None where none matches."""
    scope = {**request.scope, "path": path, "root_path": root_path}
    for candidate in request.app.router.routes:
        template = getattr(candidate, "path", None)
        if template is not None and candidate.matches(scope)[0] == Match.FULL:
            return str(template)
    return None


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the service. ``settings`` default to the ``POLEIMAGE_*`` environment."""
    cfg = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        state = _open(cfg)
        app.state.service = state
        try:
            yield
        finally:
            state.engine.dispose()
            state.writes.kw["bind"].dispose()
            if isinstance(state.pipeline, PipelinePool):
                state.pipeline.close()

    app = FastAPI(
        title="poleimage",
        version=poleimage.__version__,
        summary="Map maintenance for LiDAR robot fleets with Pole-Image descriptors.",
        description="Robots upload scans (`POST /v1/scans`); the service detects and identifies poles, "
        "proposes map updates where their surroundings changed, and operators decide them. "
        "Authenticate with `Authorization: Bearer <key>` (roles: robot, operator, admin).",
        lifespan=lifespan,
        docs_url=None,  # served below from the package's own assets: no CDN, so they render offline
        redoc_url=None,
    )

    @app.get("/docs", include_in_schema=False)
    def _docs() -> HTMLResponse:
        return get_swagger_ui_html(
            openapi_url="/openapi.json",
            title="poleimage API",
            swagger_js_url=f"{VENDOR}/swagger-ui-bundle.js",
            swagger_css_url=f"{VENDOR}/swagger-ui.css",
            swagger_favicon_url="/favicon.ico",
            oauth2_redirect_url=None,
        )

    @app.get("/redoc", include_in_schema=False)
    def _redoc() -> HTMLResponse:
        return get_redoc_html(
            openapi_url="/openapi.json",
            title="poleimage API",
            redoc_js_url=f"{VENDOR}/redoc.standalone.js",
            redoc_favicon_url="/favicon.ico",
            with_google_fonts=False,
        )

    @app.exception_handler(ServiceError)
    async def _service_error(request: Request, exc: ServiceError) -> Response:
        if _console_page(request):
            return console_error_page(request, exc)
        return await service_error_handler(request, exc)

    @app.exception_handler(SignInRequiredError)
    async def _sign_in(_request: Request, _exc: SignInRequiredError) -> RedirectResponse:
        return RedirectResponse("/console/signin", status_code=303)

    @app.get("/", include_in_schema=False)
    def _root() -> RedirectResponse:
        return RedirectResponse("/console")

    app.mount(
        "/console/static", StaticFiles(directory=Path(__file__).parent / "console" / "static"), name="static"
    )

    @app.exception_handler(OperationalError)
    async def _db_busy(_request: Request, exc: OperationalError) -> JSONResponse:
        logger.warning("database error: %s", exc.orig)
        return error_response(
            503, "the database is busy or unreachable; retry", "unavailable", headers={"Retry-After": "1"}
        )

    @app.exception_handler(PipelineUnavailableError)
    async def _pipeline_down(_request: Request, exc: PipelineUnavailableError) -> JSONResponse:
        logger.error("%s", exc)
        return error_response(
            503, "the scan pipeline is restarting; retry", "unavailable", headers={"Retry-After": "2"}
        )

    @app.exception_handler(ScanCrashedError)
    async def _scan_crashed(_request: Request, exc: ScanCrashedError) -> JSONResponse:
        logger.error("%s", exc)
        return error_response(422, str(exc), "scan_crashed")

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError) -> Response:
        if _console_page(request):  # a console page: a page that says what was wrong
            first = field_errors(exc.errors()[:1])
            return console_error_page(request, BadInputError(errors_text(first) or "invalid input"))
        errors = field_errors(exc.errors())
        return error_response(422, errors_text(errors) or "invalid input", "invalid", errors)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> Response:
        if _console_page(request):
            err = ServiceError(str(exc.detail))
            err.status_code = exc.status_code
            return console_error_page(request, err)
        headers = None if exc.headers is None else dict(exc.headers)
        return error_response(
            exc.status_code, str(exc.detail), HTTP_CODES.get(exc.status_code, "error"), headers=headers
        )

    @app.exception_handler(OverflowError)
    async def _overflow(_request: Request, exc: OverflowError) -> JSONResponse:
        return error_response(422, f"a number is out of range: {exc}", "invalid")

    @app.exception_handler(DataError)
    async def _data_error(_request: Request, exc: DataError) -> JSONResponse:
        return error_response(422, f"a value does not fit the database: {exc.orig}", "invalid")

    @app.middleware("http")
    async def _limits_and_metrics(
        request: Request, call_next: Callable[[Request], Awaitable[Response]]
    ) -> Response:
        length = request.headers.get("content-length")
        if length is not None and length.isdigit() and int(length) > cfg.max_upload_bytes + 1_048_576:
            return error_response(
                413,
                f"request body of {length} bytes is over the limit of {cfg.max_upload_bytes}",
                "too_large",
            )
        t0 = time.perf_counter()
        came = request.scope["path"], request.scope.get("root_path", "")
        response = await call_next(request)
        route = request.scope.get("route")
        path = getattr(route, "path", None) or _plain_route(request, *came) or "unmatched"
        state: ServiceState | None = getattr(request.app.state, "service", None)
        if state is not None:
            state.metrics.requests.labels(request.method, path, str(response.status_code)).inc()
            state.metrics.latency.labels(path).observe(time.perf_counter() - t0)
        return response

    app.include_router(ops_router)
    for r in (scans_router, poles_router, changes_router, maps_router, admin_router):
        app.include_router(r, responses=ERROR_RESPONSES)  # every API route's error answers, one shape
    app.include_router(console_router)
    return app
