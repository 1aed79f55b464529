"""What the service knows of a pole: the pole itself and its history (states by map version, observations,
proposals and decisions), for the API and the console alike. Reads only."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.core.errors import NotFoundError
from app.core.models import Change, MapVersion, Observation, Pole, PoleState, Scan


def get_pole(db: Session, pole_id: int) -> Pole:
    """The pole; NotFoundError when there is none."""
    pole = db.get(Pole, pole_id)
    if pole is None:
        raise NotFoundError(f"pole {pole_id} does not exist")
    return pole


@dataclass(frozen=True)
class History:
    """A pole's history: its states, oldest first; a page of its observations with their scans, newest
    first (``more``: older ones follow); its proposals, oldest first; and when each map version its states
    name was published."""

    pole: Pole
    states: Sequence[PoleState]
    observations: list[tuple[Observation, Scan]]
    more: bool
    changes: Sequence[Change]
    published: dict[int, datetime]


def pole_history(db: Session, pole_id: int, limit: int, offset: int = 0) -> History:
    """The history of ``pole_id`` with ``limit`` observations, newest first after skipping ``offset``;
    NotFoundError for no such pole."""
    pole = get_pole(db, pole_id)
    states = db.scalars(select(PoleState).where(PoleState.pole_id == pole_id).order_by(PoleState.id)).all()
    rows = db.execute(
        select(Observation, Scan)
        .join(Scan, Scan.id == Observation.scan_id)
        .where(Observation.pole_id == pole_id)
        .order_by(Observation.id.desc())
        .offset(offset)
        .limit(limit + 1)
    ).all()
    changes = db.scalars(select(Change).where(Change.pole_id == pole_id).order_by(Change.id)).all()
    numbers = {st.version_from for st in states} | {st.version_to for st in states if st.version_to}
    published = {
        v.number: v.created_at for v in db.scalars(select(MapVersion).where(MapVersion.number.in_(numbers)))
    }
    obs = [(o, s) for o, s in rows[:limit]]
    return History(pole, states, obs, len(rows) > limit, changes, published)
