"""Proposing map updates from observations, and deciding them.

Three kinds: ``changed`` (a mapped pole's descriptor drifted beyond its calibrated threshold in k of its last
n observations), ``new`` (an unknown pole seen often enough), ``removed`` (a mapped pole in view but not
detected, scan after scan). Accepting publishes a map version in the same transaction; rejecting records the
reason, and the observations it judged never raise the same proposal again.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from datetime import UTC, datetime

import numpy as np
import numpy.typing as npt
from sqlalchemy import select, update
from sqlalchemy.orm import Session

from app.admin.service import audit
from app.core.blobs import pack_image, pack_vector, unpack_image
from app.core.errors import BadInputError, ConflictError, NotFoundError
from app.core.models import Change, Observation, Pole, PoleState
from app.core.security import Principal
from app.core.settings import Settings
from app.maps.service import current_state, lock_map, open_state, publish
from poleimage.change import CalibrationConfig, Thresholds, explain, persists
from poleimage.descriptor.encoder import Encoder

logger = logging.getLogger(__name__)


def pending_change(db: Session, pole_id: int) -> Change | None:
    return db.scalar(select(Change).where(Change.pole_id == pole_id, Change.status == "pending"))


def world_images(obs: Sequence[Observation]) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.float64]]:
    """The world-bearing Pole-Images of observations and the bearing from the pole toward each sensor."""
    world = [o for o in obs if o.image_frame == "world"]
    if not world:
        return np.zeros((0, 80, 360), np.uint8), np.zeros(0)
    imgs = np.stack([unpack_image(o.image) for o in world])
    return imgs, np.array([o.sensor_bearing_deg or 0.0 for o in world], dtype=np.float64)


def describe_change(reference: PoleState, obs: Sequence[Observation]) -> str:
    if reference.image is None:
        return "the pole's surroundings drifted from its reference"
    imgs, bearings = world_images(obs)
    if len(imgs) == 0:
        return "the pole's surroundings drifted from its reference (observations without a pose)"
    return explain(unpack_image(reference.image), imgs, bearings).text


def propose_changed(
    db: Session, pole: Pole, thresholds: Thresholds | None, cfg: CalibrationConfig
) -> Change | None:
    """A ``changed`` proposal when drift persists in the pole's recent, not yet judged observations."""
    if thresholds is None or pending_change(db, pole.id) is not None:
        return None
    state = current_state(db, pole.id)
    if state is None:
        return None
    recent = list(
        db.scalars(
            select(Observation)
            .where(
                Observation.pole_id == pole.id,
                Observation.id > pole.judged_until,
                Observation.exceeds.is_not(None),
            )
            .order_by(Observation.id.desc())
            .limit(cfg.persist_n)
        )
    )[::-1]
    if not persists([bool(o.exceeds) for o in recent], cfg.persist_k, cfg.persist_n):
        return None
    evidence = [o for o in recent if o.exceeds]
    change = Change(
        pole_id=pole.id,
        kind="changed",
        status="pending",
        reference_state_id=state.id,
        observation_ids=[o.id for o in evidence],
        drift=float(np.median([o.drift for o in evidence if o.drift is not None])),
        threshold=evidence[-1].threshold,
        description=describe_change(state, evidence),
    )
    db.add(change)
    db.flush()
    return change


def propose_new(db: Session, pole: Pole, settings: Settings) -> Change | None:
    if pole.status != "candidate" or pole.observation_count < settings.new_pole_observations:
        return None
    if db.scalar(select(Change.id).where(Change.pole_id == pole.id, Change.kind == "new")) is not None:
        return None
    obs_ids = list(
        db.scalars(select(Observation.id).where(Observation.pole_id == pole.id).order_by(Observation.id))
    )
    change = Change(
        pole_id=pole.id,
        kind="new",
        status="pending",
        observation_ids=obs_ids,
        description=f"an unmapped pole seen in {len(obs_ids)} scans at ({pole.x:.2f}, {pole.y:.2f})",
    )
    db.add(change)
    db.flush()
    return change


def propose_removed(db: Session, pole: Pole, settings: Settings) -> Change | None:
    if pole.status != "mapped" or pole.miss_count < settings.removal_misses:
        return None
    if pending_change(db, pole.id) is not None:
        return None
    state = current_state(db, pole.id)
    change = Change(
        pole_id=pole.id,
        kind="removed",
        status="pending",
        reference_state_id=None if state is None else state.id,
        observation_ids=[],
        description=f"not detected in the last {pole.miss_count} scans that had it within "
        f"{settings.removal_range_m:.0f} m",
    )
    db.add(change)
    db.flush()
    return change


def withdraw_removal(db: Session, pole: Pole, why: str) -> Change | None:
    """A pending removal of a pole that is seen again is withdrawn by the service itself (recorded as such,
    with the reason): the evidence it rested on no longer holds."""
    ch = pending_change(db, pole.id)
    if ch is None or ch.kind != "removed":
        return None
    res = db.execute(
        update(Change)
        .where(Change.id == ch.id, Change.status == "pending")
        .values(status="withdrawn", decided_by="service", decided_at=datetime.now(UTC), decision_note=why)
        .execution_options(synchronize_session=False)
    )
    if res.rowcount != 1:  # type: ignore[attr-defined]
        return None  # an operator decided it a moment ago
    db.refresh(ch)
    audit(db, "service", "withdraw", f"change:{ch.id}", kind=ch.kind, pole=pole.id, reason=why)
    return ch


# ---------------------------------------------------------------------------------------------------------
# Decisions.


def get_change(db: Session, change_id: int) -> Change:
    change = db.get(Change, change_id)
    if change is None:
        raise NotFoundError(f"change {change_id} does not exist")
    return change


def _claim(db: Session, change_ids: Sequence[int], status: str, who: Principal, note: str) -> list[Change]:
    """Move pending changes to ``status``, atomically: a change someone else decided first answers 409."""
    now = datetime.now(UTC)
    out = []
    for cid in change_ids:
        res = db.execute(
            update(Change)
            .where(Change.id == cid, Change.status == "pending")
            .values(status=status, decided_by=who.name, decided_at=now, decision_note=note)
            .execution_options(synchronize_session=False)
        )
        if res.rowcount != 1:  # type: ignore[attr-defined]
            ch = get_change(db, cid)
            raise ConflictError(
                f"change {cid} is already {ch.status} (by {ch.decided_by} at {ch.decided_at})"
            )
        ch = get_change(db, cid)
        db.refresh(ch)
        out.append(ch)
    return out


def accept(
    db: Session, change_ids: Sequence[int], who: Principal, note: str, encoder: Encoder
) -> tuple[int, list[Change]]:
    """Accept pending changes and publish them as one new map version (flushed; the caller commits)."""
    if not change_ids:
        raise BadInputError("no changes to accept")
    lock_map(db)  # before any row lock: scans take the map lock first, so must everyone
    changes = _claim(db, change_ids, "accepted", who, note)
    number = publish(db, who.name, note, len(changes))
    for ch in changes:
        _apply(db, ch, number, encoder)
        ch.map_version = number
        audit(
            db,
            who.name,
            "accept",
            f"change:{ch.id}",
            kind=ch.kind,
            pole=ch.pole_id,
            map_version=number,
            note=note,
        )
    db.flush()
    return number, changes


def reject(db: Session, change_id: int, who: Principal, reason: str) -> Change:
    if not reason.strip():
        raise BadInputError("a rejection needs a reason")
    lock_map(db)
    (ch,) = _claim(db, [change_id], "rejected", who, reason)
    pole = db.get(Pole, ch.pole_id)
    assert pole is not None
    if ch.kind == "new":
        pole.status = "rejected"  # later sightings match it and raise nothing
    elif ch.kind == "removed":
        pole.miss_count = 0
    pole.judged_until = _last_observation(db, pole.id)
    audit(db, who.name, "reject", f"change:{ch.id}", kind=ch.kind, pole=ch.pole_id, reason=reason)
    db.flush()
    return ch


def _last_observation(db: Session, pole_id: int) -> int:
    last = db.scalar(
        select(Observation.id).where(Observation.pole_id == pole_id).order_by(Observation.id.desc()).limit(1)
    )
    return int(last or 0)


def _reference(obs: Sequence[Observation], encoder: Encoder) -> tuple[bytes | None, bytes | None]:
    """A reference Pole-Image (the union of world-bearing observations: the pass view) and its descriptor."""
    imgs, _ = world_images(obs)
    if len(imgs) == 0:
        return None, None
    ref = imgs.max(axis=0)
    return pack_image(ref), pack_vector(encoder.encode(ref[None])[0])


def _apply(db: Session, ch: Change, number: int, encoder: Encoder) -> None:
    pole = db.get(Pole, ch.pole_id)
    assert pole is not None
    state = current_state(db, pole.id)
    if state is not None:
        state.version_to = number
    if ch.kind == "removed":
        pole.status = "removed"
        pole.judged_until = _last_observation(db, pole.id)
        return
    if ch.kind == "new":
        obs = list(
            db.scalars(select(Observation).where(Observation.pole_id == pole.id).order_by(Observation.id))
        )
    else:
        # the new reference: the pole as it looks since the change, from the first evidence on
        first = min(ch.observation_ids) if ch.observation_ids else 0
        obs = list(
            db.scalars(
                select(Observation)
                .where(Observation.pole_id == pole.id, Observation.id >= first)
                .order_by(Observation.id)
            )
        )
    image, descriptor = _reference(obs, encoder)
    pole.status = "mapped"
    pole.miss_count = 0
    pole.judged_until = max((o.id for o in obs), default=pole.judged_until)
    open_state(
        db, pole, number, descriptor, image, encoder.version if descriptor is not None else None, ch.id
    )
