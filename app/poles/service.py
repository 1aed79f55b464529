"""What the service knows of a pole: the pole itself and its history (states by map version, observations,
proposals and decisions), for the API and the console alike. Reads only."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime

import numpy as np
import numpy.typing as npt
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.core.blobs import unpack_image
from app.core.errors import NotFoundError
from app.core.models import Change, MapVersion, Observation, Pole, PoleState, PoleView, Scan
from app.core.paging import page
from app.maps.service import check_version, valid_at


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
    views: Sequence[PoleView]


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
    views = db.scalars(
        select(PoleView).where(PoleView.pole_id == pole_id).order_by(PoleView.sensor, PoleView.id)
    ).all()
    return History(pole, states, obs, len(rows) > limit, changes, published, views)


def find_poles(
    db: Session, box: tuple[float, float, float, float] | None, status: str | None, limit: int, offset: int
) -> tuple[Sequence[Pole], int]:
    """One page of the poles in ``box`` (min_x, min_y, max_x, max_y, world metres) of a status (None: any),
    by id, and how many there are."""
    q = select(Pole)
    if box is not None:
        q = q.where(Pole.x.between(box[0], box[2]), Pole.y.between(box[1], box[3]))
    if status:
        q = q.where(Pole.status == status)
    return page(db, q, Pole.id, limit, offset)


def reference_image(db: Session, pole_id: int, version: int | None) -> npt.NDArray[np.uint8]:
    """The pole's reference Pole-Image (80, 360) in map ``version`` (None: now); NotFoundError for no such
    pole or none in that version, ConflictError for a version not published."""
    get_pole(db, pole_id)
    v = check_version(db, version)
    st = db.scalar(
        select(PoleState).where(PoleState.pole_id == pole_id, valid_at(v), PoleState.present.is_(True))
    )
    if st is None or st.image is None:
        raise NotFoundError(f"pole {pole_id} has no reference image in map version {v}")
    return unpack_image(st.image)
