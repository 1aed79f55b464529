"""Reading and publishing map versions. Helpers flush; the caller's service function commits."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from sqlalchemy import ColumnElement, and_, func, or_, select, text
from sqlalchemy.orm import Session

from app.core.blobs import unpack_vector
from app.core.errors import ConflictError, NotFoundError
from app.core.models import MapVersion, Pole, PoleState
from app.core.paging import page
from poleimage.matching import MapPoles


def latest_version(db: Session) -> int:
    return int(db.scalar(select(func.max(MapVersion.number))) or 0)


def check_version(db: Session, version: int | None) -> int:
    """``version`` when it exists (0 is the empty map before the first), the latest when None."""
    latest = latest_version(db)
    if version is None:
        return latest
    if version < 0 or version > latest:
        raise NotFoundError(f"map version {version} does not exist (versions 0-{latest})")
    return version


def valid_at(version: int) -> ColumnElement[bool]:
    """The condition on PoleState for the states valid at ``version``."""
    return and_(
        PoleState.version_from <= version,
        or_(PoleState.version_to.is_(None), PoleState.version_to > version),
    )


def is_current() -> ColumnElement[bool]:
    """The condition on PoleState for a pole's state in the map now."""
    return and_(PoleState.version_to.is_(None), PoleState.present.is_(True))


def states_at(db: Session, version: int, present_only: bool = True) -> Sequence[PoleState]:
    q = select(PoleState).where(valid_at(version)).order_by(PoleState.pole_id)
    if present_only:
        q = q.where(PoleState.present.is_(True))
    return db.scalars(q).all()


def current_state(db: Session, pole_id: int) -> PoleState | None:
    return db.scalar(select(PoleState).where(PoleState.pole_id == pole_id, is_current()))


MAP_LOCK = 7_312_001  # PostgreSQL advisory lock: one writer of the map at a time across workers


def lock_map(db: Session) -> None:
    """Serialise map writers for the rest of the transaction (PostgreSQL; SQLite's BEGIN IMMEDIATE already
    does, and its one process holds a lock of its own)."""
    if db.get_bind().dialect.name == "postgresql":
        db.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": MAP_LOCK})


def publish(db: Session, author: str, note: str, changes: int) -> int:
    """A new map version, numbered after the latest; two publishers at once cannot both take a number."""
    lock_map(db)
    number = latest_version(db) + 1
    db.add(MapVersion(number=number, author=author, note=note, changes=changes))
    try:
        db.flush()
    except Exception as e:  # the primary key refused a second version with this number
        raise ConflictError(f"map version {number} was published at the same moment; retry") from e
    return number


def open_state(
    db: Session,
    place: Pole | PoleState,
    number: int,
    descriptor: bytes | None,
    image: bytes | None,
    encoder_version: str | None,
    change_id: int | None,
    votes: bytes | None = None,
    lean: tuple[float, float] | None = None,
) -> PoleState:
    """A pole's new present state from map version ``number`` on, at the position of ``place`` (the pole, or
    the state it follows), with its reference (descriptor, Pole-Image, change-evidence votes, lean); the
    caller closes the state before it."""
    st = PoleState(
        pole_id=place.id if isinstance(place, Pole) else place.pole_id,
        version_from=number,
        present=True,
        x=place.x,
        y=place.y,
        z=place.z,
        radius=place.radius,
        descriptor=descriptor,
        image=image,
        encoder_version=encoder_version,
        change_id=change_id,
        votes=votes,
        lean_x=None if lean is None else lean[0],
        lean_y=None if lean is None else lean[1],
    )
    db.add(st)
    return st


def map_poles(
    db: Session,
    statuses: Sequence[str],
    centre: tuple[float, float] | None = None,
    radius_m: float = 0.0,
    dim: int = 128,
    encoder_version: str | None = None,
) -> tuple[MapPoles, list[Pole]]:
    """Poles of the given statuses (within ``radius_m`` of ``centre`` when given) as arrays for matching;
    mapped poles carry their current reference descriptor (if made by ``encoder_version``, when given: two
    encoders' descriptors cannot be compared), the others NaN."""
    q = (
        select(Pole, PoleState)
        .outerjoin(
            PoleState,
            and_(PoleState.pole_id == Pole.id, is_current()),
        )
        .where(Pole.status.in_(statuses))
    )
    if centre is not None:
        cx, cy = centre
        q = q.where(
            Pole.x.between(cx - radius_m, cx + radius_m), Pole.y.between(cy - radius_m, cy + radius_m)
        )
    rows = db.execute(q.order_by(Pole.id)).all()
    poles = [p for p, _ in rows]
    desc = np.full((len(rows), dim), np.nan, np.float32)
    for i, (_, st) in enumerate(rows):
        same_encoder = encoder_version is None or (st is not None and st.encoder_version == encoder_version)
        if st is not None and st.descriptor is not None and same_encoder:
            v = unpack_vector(st.descriptor)
            if len(v) == dim:
                desc[i] = v
    xy = np.array([(p.x, p.y) for p in poles], dtype=np.float64).reshape(-1, 2)
    return MapPoles(
        np.array([p.id for p in poles], np.int64),
        xy,
        np.array([p.z for p in poles]),
        desc,
        np.array([p.status == "mapped" for p in poles], np.bool_),
    ), poles


def versions_page(db: Session, limit: int, offset: int) -> tuple[Sequence[MapVersion], int]:
    """One page of the published map versions, oldest first, and how many there are."""
    return page(db, select(MapVersion), MapVersion.number, limit, offset)
