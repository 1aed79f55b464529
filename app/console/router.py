"""/console: the operator's pages. Every page reads through the same services as the API; decisions go
through the same accept and reject (one transaction, 409 when someone decided first)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any
from urllib.parse import quote

from fastapi import APIRouter, Form, Query, Request, Response
from fastapi.responses import HTMLResponse, RedirectResponse
from fastapi.templating import Jinja2Templates
from sqlalchemy.orm import Session

from app.changes.evidence import Picture, picture_png
from app.changes.service import decide as decide_changes
from app.console.auth import (
    COOKIE,
    LIFETIME_S,
    ConsoleSession,
    csrf_ok,
    make_cookie,
    same_origin,
    session_of,
)
from app.console.service import MAX_BATCH, map_of, overview_of, queue_ids, queue_of, review_of, timeline_of
from app.core.blobs import unpack_image
from app.core.deps import IdPath, LevelPath, SessionDep, StateDep, TilePath, WriteSessionDep
from app.core.errors import ForbiddenError, NotFoundError, ServiceError, UnauthorizedError
from app.core.render import pole_image_png
from app.core.security import authenticate
from app.core.state import ServiceState
from app.maps.plan import tile_png
from app.maps.service import current_state
from app.poles.pictures import ObservationPicture, observation_png

router = APIRouter(prefix="/console", include_in_schema=False)
templates = Jinja2Templates(directory=str(Path(__file__).parent / "templates"))
PNG_HEADERS = {"Cache-Control": "private, max-age=60"}


def _session(request: Request, state: ServiceState, db: Session) -> ConsoleSession:
    return session_of(request, db, state.console_secret)


def _form_session(request: Request, state: ServiceState, db: Session, csrf: str) -> ConsoleSession:
    """The session of a decision form: from the console's own page (same origin, the session's CSRF token)."""
    sess = _session(request, state, db)
    if not same_origin(request) or not csrf_ok(state.console_secret, sess.cookie, csrf):
        raise ForbiddenError("the form's CSRF token is missing or wrong: reload the page")
    return sess


def _page(request: Request, name: str, sess: ConsoleSession | None, **ctx: Any) -> HTMLResponse:
    return templates.TemplateResponse(
        request,
        name,
        {"me": None if sess is None else sess.principal, "csrf": None if sess is None else sess.csrf, **ctx},
    )


@router.get("/signin", response_class=HTMLResponse)
def signin_form(request: Request, msg: str = "") -> HTMLResponse:
    return _page(request, "signin.html", None, msg=msg)


@router.post("/signin")
def signin(request: Request, state: StateDep, db: SessionDep, key: Annotated[str, Form()] = "") -> Response:
    if not same_origin(request):
        return _page(request, "signin.html", None, msg="sign-in refused: the form came from another site")
    try:
        who = authenticate(db, key.strip())
    except UnauthorizedError:
        return _page(request, "signin.html", None, msg="that key is not valid (or was revoked)")
    if not who.allows("operator"):
        return _page(
            request,
            "signin.html",
            None,
            msg=f"key '{who.name}' has the {who.role} role: the console is for operators",
        )
    res = RedirectResponse("/console", status_code=303)
    res.set_cookie(
        COOKIE,
        make_cookie(state.console_secret, who.key_id),
        max_age=LIFETIME_S,
        httponly=True,
        samesite="strict",
    )
    return res


@router.post("/signout")
def signout() -> Response:
    res = RedirectResponse("/console/signin", status_code=303)
    res.delete_cookie(COOKIE)
    return res


@router.get("", response_class=HTMLResponse)
def overview(request: Request, state: StateDep, db: SessionDep) -> Response:
    sess = _session(request, state, db)
    return _page(request, "overview.html", sess, **overview_of(db, state.encoder.version))


@router.get("/map", response_class=HTMLResponse)
def map_page(request: Request, state: StateDep, db: SessionDep) -> Response:
    sess = _session(request, state, db)
    return _page(request, "map.html", sess, **map_of(db, state.settings.origin))


@router.get("/changes", response_class=HTMLResponse)
def queue_page(request: Request, state: StateDep, db: SessionDep, msg: str = "") -> Response:
    sess = _session(request, state, db)
    return _page(request, "changes.html", sess, **queue_of(db), msg=msg)


@router.get("/changes/{change_id}", response_class=HTMLResponse)
def review_page(
    request: Request, state: StateDep, db: SessionDep, change_id: IdPath, msg: str = ""
) -> Response:
    sess = _session(request, state, db)
    return _page(request, "review.html", sess, **review_of(db, change_id), msg=msg)


@router.post("/changes/{change_id}/decide")
def decide(
    request: Request,
    state: StateDep,
    db: WriteSessionDep,
    change_id: IdPath,
    action: Annotated[str, Form()],
    csrf: Annotated[str, Form()] = "",
    note: Annotated[str, Form(max_length=2000)] = "",
) -> Response:
    sess = _form_session(request, state, db, csrf)
    nxt = [i for i in queue_ids(db) if i > change_id]
    failed = _decide(db, state, sess, [change_id], action, note)
    if failed is not None:
        return RedirectResponse(f"/console/changes/{change_id}?msg={quote(failed)}", status_code=303)
    target = f"/console/changes/{nxt[0]}" if nxt else "/console/changes"
    return RedirectResponse(target, status_code=303)


def _decide(
    db: Session, state: ServiceState, sess: ConsoleSession, ids: list[int], action: str, note: str
) -> str | None:
    """Accept (one map version) or reject ``ids`` in one transaction; None, or what went wrong (nothing
    decided then)."""
    if action not in ("accept", "reject"):
        return f"unknown action {action!r}"
    try:
        decide_changes(
            db, ids, "accept" if action == "accept" else "reject", sess.principal, note, state.encoder
        )
    except ServiceError as e:
        return e.detail
    return None


@router.post("/changes/decide")
def decide_many(
    request: Request,
    state: StateDep,
    db: WriteSessionDep,
    action: Annotated[str, Form()],
    ids: Annotated[list[int] | None, Form()] = None,
    csrf: Annotated[str, Form()] = "",
    note: Annotated[str, Form(max_length=2000)] = "",
) -> Response:
    """The proposals ticked in the queue, accepted together (one map version) or rejected with one reason;
    all or none: when one was decided meanwhile, nothing is and the queue says which."""
    sess = _form_session(request, state, db, csrf)
    chosen = sorted(set(ids or []))
    if not chosen:
        return RedirectResponse("/console/changes?msg=" + quote("tick the proposals to decide"), 303)
    if len(chosen) > MAX_BATCH:
        return RedirectResponse("/console/changes?msg=" + quote(f"at most {MAX_BATCH} at once"), 303)
    failed = _decide(db, state, sess, chosen, action, note)
    if failed is not None:
        return RedirectResponse(f"/console/changes?msg={quote(failed)}", status_code=303)
    done = f"{len(chosen)} proposals {'accepted' if action == 'accept' else 'rejected'}"
    return RedirectResponse(f"/console/changes?msg={quote(done)}", status_code=303)


@router.get("/poles/{pole_id}", response_class=HTMLResponse)
def pole_page(
    request: Request,
    state: StateDep,
    db: SessionDep,
    pole_id: IdPath,
    page: Annotated[int, Query(ge=0, le=100_000)] = 0,
) -> Response:
    """A pole's timeline, newest first: ``TIMELINE_PAGE`` observations a page, with the map versions,
    proposals and decisions of the same span of time."""
    sess = _session(request, state, db)
    try:
        timeline = timeline_of(db, pole_id, page)
    except NotFoundError:
        return _page(request, "missing.html", sess, what=f"pole {pole_id}")
    return _page(request, "pole.html", sess, **timeline, page=page)


def error_page(request: Request, exc: ServiceError) -> HTMLResponse:
    """A console page for an error (the API answers JSON): what went wrong and the way back."""
    titles = {403: "Not allowed", 404: "Not found", 409: "Already decided", 413: "Too large"}
    return templates.TemplateResponse(
        request,
        "error.html",
        {
            "me": None,
            "csrf": None,
            "title": titles.get(exc.status_code, "Cannot do that"),
            "detail": exc.detail,
        },
        status_code=exc.status_code,
    )


# pictures, behind the console's own session (the API's need a key in a header)


@router.get("/img/changes/{change_id}/{picture}.png")
def change_picture(
    request: Request, state: StateDep, db: SessionDep, change_id: IdPath, picture: Picture
) -> Response:
    _session(request, state, db)
    return Response(picture_png(db, change_id, picture), media_type="image/png", headers=PNG_HEADERS)


@router.get("/img/observations/{observation_id}/{picture}.png")
def observation_picture(
    request: Request, state: StateDep, db: SessionDep, observation_id: IdPath, picture: ObservationPicture
) -> Response:
    _session(request, state, db)
    return Response(observation_png(db, observation_id, picture), media_type="image/png", headers=PNG_HEADERS)


@router.get("/img/plan/{level}/{tx}/{ty}.png")
def plan_picture(
    request: Request, state: StateDep, db: SessionDep, level: LevelPath, tx: TilePath, ty: TilePath
) -> Response:
    _session(request, state, db)
    return Response(tile_png(db, level, tx, ty), media_type="image/png", headers=PNG_HEADERS)


@router.get("/img/poles/{pole_id}/reference.png")
def pole_picture(request: Request, state: StateDep, db: SessionDep, pole_id: IdPath) -> Response:
    _session(request, state, db)
    st = current_state(db, pole_id)
    if st is None or st.image is None:
        return Response(status_code=404)
    return Response(pole_image_png(unpack_image(st.image)), media_type="image/png", headers=PNG_HEADERS)
