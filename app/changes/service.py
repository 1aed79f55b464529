"""Proposing map updates from observations, and deciding them.

Four kinds: ``changed`` (a pass by a mapped pole added or removed static structure beyond its calibrated
threshold where both it and the pole's reference saw: ``poleimage.change.tracker`` decides, later passes
confirm or withdraw it), ``tilted`` (a pass saw the pole's shaft lean beyond ``TrackerConfig.tilt_deg``
off its reference's; confirmed and withdrawn as ``changed`` is), ``new`` (an unknown pole seen often
enough), ``removed`` (a mapped pole in view but not detected, scan after scan). Accepting publishes a map
version in the same transaction; rejecting records the reason, and the observations it judged never raise
the same proposal again.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import asdict
from datetime import UTC, datetime
from typing import Any, Literal, cast

import numpy as np
import numpy.typing as npt
from sqlalchemy import select, update
from sqlalchemy.orm import Session

from app.core.audit import audit
from app.core.blobs import pack_image, pack_vector, unpack_image
from app.core.errors import BadInputError, ConflictError, NotFoundError, ServiceError
from app.core.models import Change, Observation, Pole, PoleState, Scan
from app.core.paging import page
from app.core.security import Principal
from app.core.settings import Settings
from app.maps.service import current_state, lock_map, open_state, publish
from app.maps.views import rebuild_views
from poleimage.change import Thresholds, explain
from poleimage.change.evidence import ChangeRegion, CylinderGrid, Votes
from poleimage.change.lean import Lean, lean_deg
from poleimage.change.tracker import (
    TrackerConfig,
    Verdict,
    judge_pass,
    judge_tilt,
    pole_grid,
    reference_lean,
    region_verdict,
    standing,
    tilt_verdict,
)
from poleimage.descriptor.encoder import Encoder

logger = logging.getLogger(__name__)
PLATE_TEXT = "a sign's plate gone from its post: "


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


def _pass_observations(
    db: Session, pole: Pole, robot: str, session: str, having: Any = Observation.votes
) -> list[Observation]:
    """The observations of ``pole`` in one robot's session that were not judged yet and carry ``having``
    (votes, or a lean)."""
    return list(
        db.scalars(
            select(Observation)
            .join(Scan, Scan.id == Observation.scan_id)
            .where(
                Observation.pole_id == pole.id,
                Observation.id > pole.judged_until,
                having.is_not(None),
                Scan.robot == robot,
                Scan.session == session,
            )
            .order_by(Observation.id)
        )
    )


def judge_pass_of(
    db: Session,
    pole: Pole,
    latest: Observation,
    robot: str,
    session: str,
    thresholds: Thresholds | None,
    cfg: TrackerConfig,
) -> Change | None:
    """After ``latest`` (an observation of ``pole`` with votes): the pole's pass in this robot's session so
    far against its reference. With no change pending, a pass beyond its threshold proposes one (returned);
    with one pending from another pass, this pass's verdict on its region is recorded, and a proposal
    that as many passes contradict as support is withdrawn (``tracker.standing``)."""
    state = current_state(db, pole.id)
    if state is None or state.votes is None:
        return None
    grid = pole_grid(state.x, state.y, state.z, cfg)
    obs = _pass_observations(db, pole, robot, session)
    if not obs:  # a decision a moment ago judged them all (a tilt of this pole withdrawn by this scan)
        return None
    current = Votes.total((Votes.from_bytes(o.votes) for o in obs if o.votes is not None), grid)
    nearest = min(o.range_m for o in obs)
    judged = judge_pass(
        grid, Votes.from_bytes(state.votes), current, nearest, thresholds, cfg, radius_m=state.radius
    )
    latest.pass_score, latest.pass_threshold = judged.score, judged.threshold
    latest.pass_scorer = judged.evidence.scorer
    latest.pass_exceeds = judged.exceeds
    key = f"{robot}/{session}"
    pending = pending_change(db, pole.id)
    if pending is not None:
        if (
            pending.kind == "changed"
            and pending.evidence is not None
            and pending.evidence["proposed_by"] != key
        ):
            _vote(db, pending, pole, key, grid, current, cfg)
        return None
    if not judged.exceeds:
        return None
    region = judged.evidence.regions[0]
    return _propose_pass(
        db,
        pole,
        "changed",
        state,
        obs,
        key,
        judged.score,
        judged.threshold,
        (PLATE_TEXT if judged.rule == "plate" else "") + judged.evidence.text,
        {
            "proposed_by": key,
            "rule": judged.rule,
            "scans": judged.scans,
            "nearest_m": nearest,
            "compared": judged.evidence.compared,
            "unknown": judged.evidence.unknown,
            "foliage_changed_m3": judged.evidence.foliage_changed_m3,
            "regions": [region_json(r) for r in judged.evidence.regions],
            "scorer": judged.evidence.scorer,
            "region_cells": list(region.flat_cells),
            "grid_origin": list(grid.origin),
        },
    )


def _propose_pass(
    db: Session,
    pole: Pole,
    kind: str,
    state: PoleState,
    obs: list[Observation],
    key: str,
    score: float,
    threshold: float,
    description: str,
    evidence: dict[str, Any],
) -> Change:
    """A change one pass (``key``: robot/session) proposes against the pole's reference state: pending, the
    pass its first support; ``score`` and ``threshold`` what it went beyond."""
    change = Change(
        pole_id=pole.id,
        kind=kind,
        status="pending",
        reference_state_id=state.id,
        observation_ids=[o.id for o in obs],
        drift=score,
        threshold=threshold,
        description=description,
        evidence=evidence,
        passes={key: "supports"},
        support=1,
    )
    db.add(change)
    db.flush()
    return change


def judge_tilt_of(db: Session, pole: Pole, robot: str, session: str, cfg: TrackerConfig) -> Change | None:
    """After an observation of ``pole`` with a lean: the lean of the pole's pass in this robot's session so
    far against its reference's. With no change pending, a pass beyond ``cfg.tilt_deg`` proposes a tilt
    (returned); with a tilt pending from another pass, this pass's verdict on it is recorded."""
    state = current_state(db, pole.id)
    if state is None or state.lean is None:
        return None
    obs = _pass_observations(db, pole, robot, session, Observation.lean_x)
    leans = [o.lean for o in obs]
    key = f"{robot}/{session}"
    pending = pending_change(db, pole.id)
    if pending is not None:
        ev = pending.evidence
        if pending.kind == "tilted" and ev is not None and ev["proposed_by"] != key:
            proposed = cast(Lean, tuple(ev["pass_lean"]))
            _record_verdict(db, pending, pole, key, tilt_verdict(state.lean, proposed, leans, cfg), cfg)
        return None
    judged = judge_tilt(state.lean, leans, cfg)
    if not judged.exceeds or judged.current is None or judged.change_deg is None:
        return None
    now_deg, was_deg = lean_deg(judged.current), lean_deg(state.lean)
    return _propose_pass(
        db,
        pole,
        "tilted",
        state,
        obs,
        key,
        judged.change_deg,
        judged.threshold_deg,
        f"the pole leans {judged.change_deg:.1f}° off its reference, toward bearing "
        f"{judged.azimuth_deg:.0f}°: {now_deg:.1f}° from the vertical in {judged.leans} scans of {key}, "
        f"{was_deg:.1f}° in the map",
        {
            "proposed_by": key,
            "scans": judged.leans,
            "nearest_m": min(o.range_m for o in obs),
            "reference_lean": list(state.lean),
            "pass_lean": list(judged.current),
            "reference_deg": was_deg,
            "pass_deg": now_deg,
            "change_deg": judged.change_deg,
            "azimuth_deg": judged.azimuth_deg,
        },
    )


def region_json(r: ChangeRegion) -> dict[str, Any]:
    """A region as a proposal keeps it (its cells are kept once, beside the proposed region's; its
    features stay, so that operators' decisions can train the scorer again)."""
    return {k: v for k, v in asdict(r).items() if k != "flat_cells"}


def _vote(
    db: Session, ch: Change, pole: Pole, key: str, grid: CylinderGrid, current: Votes, cfg: TrackerConfig
) -> None:
    """Record one later pass's verdict on a pending proposal's region (its latest scan's word stands)."""
    assert ch.evidence is not None
    same_grid = tuple(ch.evidence["grid_origin"]) == grid.origin  # the pole's state is the proposal's
    kind = ch.evidence["regions"][0]["kind"]
    verdict: Verdict = "unseen"
    if same_grid:
        verdict = region_verdict(grid, kind, ch.evidence["region_cells"], current, cfg)
    _record_verdict(db, ch, pole, key, verdict, cfg)


def _record_verdict(
    db: Session, ch: Change, pole: Pole, key: str, verdict: Verdict, cfg: TrackerConfig
) -> None:
    """A later pass's verdict on a pending proposal, and the proposal withdrawn where its passes say so."""
    passes = {**(ch.passes or {}), key: verdict}
    ch.passes = passes
    ch.support = sum(v == "supports" for v in passes.values())
    if standing(cast(dict[str, Verdict], passes), cfg) != "withdrawn":
        return
    against = sum(v == "contradicts" for v in passes.values())
    why = f"{against} later pass(es) saw the region as the reference has it, {ch.support} as proposed"
    if _withdraw(db, ch, pole, why):
        pole.judged_until = _last_observation(db, pole.id)  # the passes it rested on never raise it again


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
        description=f"an unmapped pole at ({pole.x:.2f}, {pole.y:.2f}), "
        f"proposed after {len(obs_ids)} sightings",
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
    return ch if _withdraw(db, ch, pole, why) else None


def _withdraw(db: Session, ch: Change, pole: Pole, why: str) -> bool:
    """The service withdraws a pending change (recorded with the reason); False where an operator decided
    it a moment ago."""
    res = db.execute(
        update(Change)
        .where(Change.id == ch.id, Change.status == "pending")
        .values(status="withdrawn", decided_by="service", decided_at=datetime.now(UTC), decision_note=why)
        .execution_options(synchronize_session=False)
    )
    if res.rowcount != 1:  # type: ignore[attr-defined]
        return False
    db.refresh(ch)
    audit(db, "service", "withdraw", f"change:{ch.id}", kind=ch.kind, pole=pole.id, reason=why)
    return True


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


def decide(
    db: Session,
    change_ids: Sequence[int],
    action: Literal["accept", "reject"],
    who: Principal,
    note: str,
    encoder: Encoder,
) -> tuple[int | None, list[Change]]:
    """Accept ``change_ids`` as one new map version, or reject each of them with ``note`` as the reason: one
    unit of work, committed. All or none: when one cannot be decided (decided meanwhile: 409), nothing is
    (rolled back) and the error is raised. Returns the new map version (None for rejections) and the
    changes."""
    try:
        if action == "accept":
            number, changes = accept(db, change_ids, who, note, encoder)
        else:
            number, changes = None, [reject(db, cid, who, note) for cid in change_ids]
        db.commit()
    except ServiceError:
        db.rollback()
        raise
    return number, changes


def pending_ids(db: Session, ids: Sequence[int] | None, kind: str | None) -> list[int]:
    """The changes a batch decision names: ``ids`` (each must exist; NotFoundError naming the missing), or
    every pending change of ``kind``, or those of the ids that are of that kind; ascending."""
    if ids is None and kind is None:
        raise BadInputError("give 'ids' or 'kind'")
    q = select(Change.id).where(Change.status == "pending")
    if ids is not None:
        missing = set(ids) - set(db.scalars(select(Change.id).where(Change.id.in_(ids))))
        if missing:
            raise NotFoundError(f"changes {sorted(missing)} do not exist")
        q = select(Change.id).where(Change.id.in_(ids))
    if kind is not None:
        q = q.where(Change.kind == kind)
    return list(db.scalars(q.order_by(Change.id)))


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


def reference_observations(db: Session, pole_id: int, ch: Change | None) -> list[Observation]:
    """The observations a pole's reference is made of when ``ch`` is accepted (None: a pole no change
    made, a candidate): every one for a new pole; for a change, the pole as it looks since it, from the
    first evidence on."""
    q = select(Observation).where(Observation.pole_id == pole_id)
    if ch is not None and ch.kind != "new" and ch.observation_ids:
        q = q.where(Observation.id >= min(ch.observation_ids))
    return list(db.scalars(q.order_by(Observation.id)))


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
    obs = reference_observations(db, pole.id, ch)
    image, descriptor = _reference(obs, encoder)
    pole.status = "mapped"
    pole.miss_count = 0
    pole.judged_until = max((o.id for o in obs), default=pole.judged_until)
    pole.reference_until = pole.judged_until
    enc = encoder.version if descriptor is not None else None
    lean = reference_lean([o.lean for o in obs])
    open_state(db, pole, number, descriptor, image, enc, ch.id, reference_votes(pole, obs), lean)
    # each sensor's view of it, of the observations the new reference is made of
    rebuild_views(db, [pole.id], obs, datetime.now(UTC))


def reference_votes(pole: Pole, obs: Sequence[Observation], cfg: TrackerConfig | None = None) -> bytes | None:
    """A pole's static reference with visibility: the summed votes of the observations that make its
    state, in the grid at its position (None where none of them had a pose)."""
    with_votes = [Votes.from_bytes(o.votes) for o in obs if o.votes is not None]
    if not with_votes:
        return None
    grid = pole_grid(pole.x, pole.y, pole.z, cfg or TrackerConfig())
    return Votes.total(with_votes, grid).to_bytes()


def find_changes(
    db: Session, status: str | None, kind: str | None, pole_id: int | None, limit: int, offset: int
) -> tuple[Sequence[Change], int]:
    """One page of the proposals of a status, a kind and a pole (None: any), oldest first, and how many
    there are."""
    q = select(Change)
    if status:
        q = q.where(Change.status == status)
    if kind:
        q = q.where(Change.kind == kind)
    if pole_id is not None:
        q = q.where(Change.pole_id == pole_id)
    return page(db, q, Change.id, limit, offset)
