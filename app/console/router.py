"""/console: the operator's pages. Every page reads through the same services as the API; decisions go
through the same accept and reject (one transaction, 409 when someone decided first)."""

from __future__ import annotations

from collections import Counter
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any
from urllib.parse import quote

from fastapi import APIRouter, Form, Query, Request, Response
from fastapi.responses import HTMLResponse, RedirectResponse
from fastapi.templating import Jinja2Templates
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.changes.evidence import PICTURES, Picture, evidence, picture_png
from app.changes.service import decide as decide_changes
from app.changes.service import get_change
from app.console.auth import (
    COOKIE,
    LIFETIME_S,
    ConsoleSession,
    csrf_ok,
    make_cookie,
    same_origin,
    session_of,
)
from app.core.blobs import unpack_image
from app.core.deps import IdPath, LevelPath, SessionDep, StateDep, TilePath, WriteSessionDep
from app.core.errors import ForbiddenError, NotFoundError, ServiceError, UnauthorizedError
from app.core.models import Change, MapVersion, Observation, Pole, Scan
from app.core.render import pole_image_png
from app.core.security import authenticate
from app.core.state import ServiceState
from app.maps.plan import plan_level, plan_tile, tile_png, tiles_in
from app.maps.service import current_state, latest_version
from app.poles.pictures import ObservationPicture, observation_png
from app.poles.service import pole_history

router = APIRouter(prefix="/console", include_in_schema=False)
templates = Jinja2Templates(directory=str(Path(__file__).parent / "templates"))
PNG_HEADERS = {"Cache-Control": "private, max-age=60"}
STATUS_OF_KIND = {"changed": "pending", "tilted": "pending", "new": "new", "removed": "removal"}
MAX_BATCH = 500  # the queue page lists this many
TIMELINE_PAGE = 100  # observations per page of a pole's timeline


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
    poles = dict(db.execute(select(Pole.status, func.count()).group_by(Pole.status)).all())
    pending = dict(
        db.execute(
            select(Change.kind, func.count()).where(Change.status == "pending").group_by(Change.kind)
        ).all()
    )
    robots = db.execute(
        select(Scan.robot, Scan.session, func.count(), func.max(Scan.received_at))
        .group_by(Scan.robot, Scan.session)
        .order_by(func.max(Scan.received_at).desc())
        .limit(20)
    ).all()
    versions = db.scalars(select(MapVersion).order_by(MapVersion.number.desc()).limit(5)).all()
    return _page(
        request,
        "overview.html",
        sess,
        version=latest_version(db),
        poles=poles,
        pending=pending,
        robots=robots,
        versions=versions,
        calibrated=_calibrated(db, state),
    )


def _calibrated(db: Session, state: ServiceState) -> bool:
    from app.admin.service import latest_calibration

    return latest_calibration(db, state.encoder.version) is not None


@router.get("/map", response_class=HTMLResponse)
def map_page(request: Request, state: StateDep, db: SessionDep) -> Response:
    sess = _session(request, state, db)
    kinds = dict(db.execute(select(Change.pole_id, Change.kind).where(Change.status == "pending")).all())
    poles = db.scalars(select(Pole).where(Pole.status.in_(("mapped", "candidate")))).all()
    marks: list[dict[str, Any]] = []
    for p in poles:
        if p.id in kinds:
            status = STATUS_OF_KIND[kinds[p.id]]
        elif p.status == "mapped":
            status = "stable"
        else:
            status = "candidate"  # seen too few times to propose yet
        marks.append({"id": p.id, "x": p.x, "y": p.y, "status": status})
    tracks: dict[tuple[str, str], list[tuple[float, float]]] = {}
    for robot, session, pose in db.execute(
        select(Scan.robot, Scan.session, Scan.pose)
        .where(Scan.pose.is_not(None))
        .order_by(Scan.id.desc())
        .limit(3000)
    ).all():
        if pose is not None:
            tracks.setdefault((robot, session), []).append((float(pose[3]), float(pose[7])))
    xs = [float(m["x"]) for m in marks] + [x for t in tracks.values() for x, _ in t]
    ys = [float(m["y"]) for m in marks] + [y for t in tracks.values() for _, y in t]
    box = (
        min(xs, default=0) - 10,
        min(ys, default=0) - 10,
        max(xs, default=100) + 10,
        max(ys, default=100) + 10,
    )
    level = plan_level(box)
    origin = state.settings.origin
    centre = ((box[0] + box[2]) / 2, (box[1] + box[3]) / 2)
    return _page(
        request,
        "map.html",
        sess,
        plan=[plan_tile(t, "/console/img/plan") for t in tiles_in(db, level, box)],
        north_deg=None if origin is None else origin.north_deg(*centre),
        marks=marks,
        tracks=[{"robot": r, "session": s, "points": pts[::-1]} for (r, s), pts in list(tracks.items())[:12]],
        box=box,
        counts=Counter(m["status"] for m in marks),
    )


def _queue(db: Session) -> list[int]:
    q = select(Change.id).where(Change.status == "pending").order_by(Change.support.desc(), Change.id)
    return list(db.scalars(q))


@router.get("/changes", response_class=HTMLResponse)
def queue_page(request: Request, state: StateDep, db: SessionDep, msg: str = "") -> Response:
    sess = _session(request, state, db)
    pending = db.scalars(
        select(Change)
        .where(Change.status == "pending")
        .order_by(Change.support.desc(), Change.id)
        .limit(MAX_BATCH)
    ).all()
    recent = db.scalars(
        select(Change).where(Change.status != "pending").order_by(Change.decided_at.desc()).limit(20)
    ).all()
    return _page(request, "changes.html", sess, pending=pending, recent=recent, msg=msg)


@router.get("/changes/{change_id}", response_class=HTMLResponse)
def review_page(
    request: Request, state: StateDep, db: SessionDep, change_id: IdPath, msg: str = ""
) -> Response:
    sess = _session(request, state, db)
    ch = get_change(db, change_id)
    ev = evidence(db, ch)
    queue = _queue(db)
    pos = queue.index(ch.id) if ch.id in queue else None
    prev_id = queue[pos - 1] if pos else None
    next_id = (
        queue[pos + 1]
        if pos is not None and pos + 1 < len(queue)
        else (queue[0] if pos is None and queue else None)
    )
    seen_by = Counter((p["robot"], p["session"]) for p in ev["drift_series"])
    last_obs = (
        ch.observation_ids[-1]
        if ch.observation_ids
        else (ev["drift_series"][-1]["observation_id"] if ev["drift_series"] else None)
    )
    # the side view answers "is it upright?" best from the latest sighting that measured the lean
    measured = db.scalar(
        select(Observation.id)
        .where(Observation.pole_id == ch.pole_id, Observation.lean_x.is_not(None))
        .order_by(Observation.id.desc())
        .limit(1)
    )
    side_obs = measured or last_obs
    has_drift = any(p.get("drift") is not None for p in ev["drift_series"])
    pictures = [
        p
        for p in PICTURES
        if (p not in ("reference", "difference") or ch.reference_state_id is not None)
        and (p != "drift" or has_drift)
        and (p != "evidence" or ch.evidence is not None)
    ]
    return _page(
        request,
        "review.html",
        sess,
        ch=ch,
        pole=db.get(Pole, ch.pole_id),
        ev=ev,
        pictures=pictures,
        prev_id=prev_id,
        next_id=next_id,
        position=None if pos is None else pos + 1,
        queue_len=len(queue),
        seen_by=sorted(seen_by.items()),
        last_obs=last_obs,
        side_obs=side_obs,
        side_measured=measured is not None,
        msg=msg,
    )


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
    nxt = [i for i in _queue(db) if i > change_id]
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
        h = pole_history(db, pole_id, TIMELINE_PAGE, page * TIMELINE_PAGE)
    except NotFoundError:
        return _page(request, "missing.html", sess, what=f"pole {pole_id}")
    pole, obs, older = h.pole, h.observations, h.more
    newer_than = None  # the span this page covers: from its oldest observation (none: the beginning)
    if older and obs:
        newer_than = obs[-1][1].captured_at or obs[-1][1].received_at
    until = None  # to the newest observation of the page before (none: now)
    if page > 0:
        prev = db.execute(
            select(Scan)
            .join(Observation, Observation.scan_id == Scan.id)
            .where(Observation.pole_id == pole_id)
            .order_by(Observation.id.desc())
            .offset(page * TIMELINE_PAGE - 1)
            .limit(1)
        ).scalar()
        until = None if prev is None else (prev.captured_at or prev.received_at)
    events: list[dict[str, Any]] = []
    for st in h.states:
        events.append(
            {
                "at": h.published.get(st.version_from),
                "kind": "version",
                "text": f"map version {st.version_from}: {'state' if st.present else 'removed'} at "
                f"({st.x:.2f}, {st.y:.2f}), encoder {st.encoder_version}",
            }
        )
    for ch in h.changes:
        events.append(
            {
                "at": ch.created_at,
                "kind": "proposal",
                "text": f"proposed: {ch.kind} — {ch.description}",
                "link": f"/console/changes/{ch.id}",
            }
        )
        if ch.decided_at is not None:
            events.append(
                {
                    "at": ch.decided_at,
                    "kind": "decision",
                    "text": f"{ch.status} by {ch.decided_by}: {ch.decision_note or ''}",
                    "link": f"/console/changes/{ch.id}",
                }
            )
    for o, s in obs:
        drift = (
            ""
            if o.drift is None
            else f", drift {o.drift:.3f}" + ("" if o.threshold is None else f" / {o.threshold:.3f}")
        )
        events.append(
            {
                "at": s.captured_at or s.received_at,
                "kind": "observation",
                "text": f"seen by {s.robot} ({s.session}) at {o.range_m:.1f} m{drift}",
                "exceeds": bool(o.exceeds),
            }
        )

    def in_span(e: dict[str, Any]) -> bool:
        if e["kind"] == "observation" or e["at"] is None:
            return e["kind"] == "observation" or page == 0
        at = _aware(e["at"])
        return (newer_than is None or at >= _aware(newer_than)) and (until is None or at < _aware(until))

    events = [e for e in events if in_span(e)]
    events.sort(key=lambda e: (e["at"] is None, None if e["at"] is None else _aware(e["at"])))
    ref = current_state(db, pole_id)
    return _page(
        request,
        "pole.html",
        sess,
        pole=pole,
        events=events[::-1],
        has_ref=ref is not None and ref.image is not None,
        last_obs=obs[0][0].id if obs and page == 0 else None,
        page=page,
        older=older,
    )


def _aware(t: datetime) -> datetime:
    """SQLite gives naive UTC datetimes back, PostgreSQL aware ones: compare them as aware."""
    return t if t.tzinfo is not None else t.replace(tzinfo=UTC)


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
