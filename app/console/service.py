"""What the console's pages show, read from the store: each function gives one page's template context.
The pages read through the same services as the API (evidence, pole history, plan tiles); only what a page
alone needs is queried here."""

from __future__ import annotations

from collections import Counter
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.admin.service import latest_calibration
from app.changes.evidence import PICTURES, evidence
from app.changes.service import get_change
from app.core.models import Change, MapVersion, Observation, Pole, Scan
from app.maps.geo import MapOrigin
from app.maps.plan import plan_level, plan_tile, tiles_in
from app.maps.service import current_state, latest_version
from app.poles.service import pole_history

STATUS_OF_KIND = {"changed": "pending", "tilted": "pending", "new": "new", "removed": "removal"}
MAX_BATCH = 500  # the queue page lists this many
TIMELINE_PAGE = 100  # observations per page of a pole's timeline
PLAN_TILES = "/console/img/plan"  # where the map page's plan tiles are served


def overview_of(db: Session, encoder_version: str) -> dict[str, Any]:
    """The overview: poles by status, pending proposals by kind, the robots' recent sessions, the latest map
    versions, and whether the running encoder is calibrated."""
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
    return {
        "version": latest_version(db),
        "poles": poles,
        "pending": pending,
        "robots": robots,
        "versions": versions,
        "calibrated": latest_calibration(db, encoder_version) is not None,
    }


def map_of(db: Session, origin: MapOrigin | None) -> dict[str, Any]:
    """The map page: every mapped or candidate pole marked by what is pending on it, the robots' latest
    tracks (12 at most, from the last 3,000 posed scans), the plan tiles under them, north."""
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
    centre = ((box[0] + box[2]) / 2, (box[1] + box[3]) / 2)
    return {
        "plan": [plan_tile(t, PLAN_TILES) for t in tiles_in(db, plan_level(box), box)],
        "north_deg": None if origin is None else origin.north_deg(*centre),
        "marks": marks,
        "tracks": [
            {"robot": r, "session": s, "points": pts[::-1]} for (r, s), pts in list(tracks.items())[:12]
        ],
        "box": box,
        "counts": Counter(m["status"] for m in marks),
    }


def queue_ids(db: Session) -> list[int]:
    """The pending proposals in the order an operator reviews them: best supported first."""
    q = select(Change.id).where(Change.status == "pending").order_by(Change.support.desc(), Change.id)
    return list(db.scalars(q))


def queue_of(db: Session) -> dict[str, Any]:
    """The queue page: the pending proposals (``MAX_BATCH`` at most) and the 20 decided last."""
    pending = db.scalars(
        select(Change)
        .where(Change.status == "pending")
        .order_by(Change.support.desc(), Change.id)
        .limit(MAX_BATCH)
    ).all()
    recent = db.scalars(
        select(Change).where(Change.status != "pending").order_by(Change.decided_at.desc()).limit(20)
    ).all()
    return {"pending": pending, "recent": recent}


def review_of(db: Session, change_id: int) -> dict[str, Any]:
    """The review page of one proposal: its evidence, the pictures it has, its place in the queue (the
    previous and next proposal), who saw it, and the sightings its top and side views come from."""
    ch = get_change(db, change_id)
    ev = evidence(db, ch)
    queue = queue_ids(db)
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
    has_drift = any(p.get("drift") is not None for p in ev["drift_series"])
    pictures = [
        p
        for p in PICTURES
        if (p not in ("reference", "difference") or ch.reference_state_id is not None)
        and (p != "drift" or has_drift)
        and (p != "evidence" or ch.evidence is not None)
    ]
    return {
        "ch": ch,
        "pole": db.get(Pole, ch.pole_id),
        "ev": ev,
        "pictures": pictures,
        "prev_id": prev_id,
        "next_id": next_id,
        "position": None if pos is None else pos + 1,
        "queue_len": len(queue),
        "seen_by": sorted(seen_by.items()),
        "last_obs": last_obs,
        "side_obs": measured or last_obs,
        "side_measured": measured is not None,
    }


def timeline_of(db: Session, pole_id: int, page: int) -> dict[str, Any]:
    """A pole's timeline, newest first: ``TIMELINE_PAGE`` observations a page, with the map versions,
    proposals and decisions of the same span of time; NotFoundError for no such pole."""
    h = pole_history(db, pole_id, TIMELINE_PAGE, page * TIMELINE_PAGE)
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
    return {
        "pole": pole,
        "events": events[::-1],
        "has_ref": ref is not None and ref.image is not None,
        "last_obs": obs[0][0].id if obs and page == 0 else None,
        "older": older,
    }


def _aware(t: datetime) -> datetime:
    """SQLite gives naive UTC datetimes back, PostgreSQL aware ones: compare them as aware."""
    return t if t.tzinfo is not None else t.replace(tzinfo=UTC)
