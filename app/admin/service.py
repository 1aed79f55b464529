"""API keys and calibration: the administration's units of work (each commits once; its helpers flush)."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from datetime import UTC, datetime
from typing import Any

import numpy as np
from sqlalchemy import Select, case, func, select
from sqlalchemy.orm import Session

from app.core.audit import audit
from app.core.blobs import pack_vector, unpack_image, unpack_vector
from app.core.errors import BadInputError
from app.core.models import (
    ApiKey,
    AuditEntry,
    Calibration,
    Change,
    EncoderVersion,
    Observation,
    Pole,
    PoleState,
    PoleView,
    Scan,
)
from app.core.paging import page
from app.core.state import ServiceState
from app.maps.service import is_current
from poleimage.change import CalibrationConfig, CalibrationError, Thresholds, calibrate
from poleimage.change.scorer import RegionScorer
from poleimage.change.tracker import TrackerConfig
from poleimage.descriptor.encoder import Encoder

logger = logging.getLogger(__name__)


def latest_calibration(db: Session, encoder_version: str) -> Calibration | None:
    return db.scalar(
        select(Calibration)
        .where(Calibration.encoder_version == encoder_version)
        .order_by(Calibration.id.desc())
        .limit(1)
    )


def latest_thresholds(db: Session, encoder_version: str) -> Thresholds | None:
    cal = latest_calibration(db, encoder_version)
    return None if cal is None else Thresholds.from_json(cal.thresholds)


def set_aside() -> Select[int]:
    """The poles a calibration leaves out: those with a pending change that passes of two sessions confirmed
    (likely real). A change one pass proposed stays in: most are false, and leaving out every pole that
    raised one calibrates on the quiet poles only. Measured offline on a tuning city (seed 21, the service's
    policy on its sessions 1-4): leaving out every proposed pole set the thresholds at 0.096 m^3 and let
    11.6-19.5 % of the next sessions' unchanged passes propose; keeping them, 0.32 m^3 and 0.7-1.7 %
    (target 1 %). Accepted changes need no rule: ``reference_until`` starts their poles afresh."""
    return select(Change.pole_id).where(
        Change.status == "pending", Change.kind != "new", Change.support >= TrackerConfig().confirm_passes
    )


def calibration_drifts(db: Session, encoder_version: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(drift, range, pole id) of the observations of mapped poles against their current reference, but
    those of poles ``set_aside`` (a change confirmed and pending). Observations that made the reference (up
    to the pole's ``reference_until``) are left out: they would match it too well. Those of a change
    withdrawn or rejected since stay in: they are the false alarms a threshold must hold."""
    rows = db.execute(
        select(Observation.descriptor, Observation.range_m, Observation.pole_id, PoleState.descriptor)
        .join(Pole, Pole.id == Observation.pole_id)
        .join(
            PoleState,
            (PoleState.pole_id == Pole.id) & is_current(),
        )
        .where(
            Pole.status == "mapped",
            Observation.encoder_version == encoder_version,
            PoleState.encoder_version == encoder_version,
            PoleState.descriptor.is_not(None),
            Pole.id.not_in(set_aside()),
            Observation.id > Pole.reference_until,
        )
    ).all()
    if not rows:
        return np.zeros(0), np.zeros(0), np.zeros(0, np.int64)
    obs = np.stack([unpack_vector(r[0]) for r in rows])
    ref = np.stack([unpack_vector(r[3] or b"") for r in rows])
    drift = np.linalg.norm(obs.astype(np.float64) - ref, axis=1)
    return drift, np.array([r[1] for r in rows]), np.array([r[2] for r in rows], np.int64)


def calibration_pass_scores(db: Session, scorer: str) -> tuple[np.ndarray, np.ndarray]:
    """(score, nearest range) of every pass (a robot's session) by a mapped pole, but poles ``set_aside``:
    the highest score the pass reached as its scans came in (the service judges the pass after each and
    proposes at the first beyond the threshold, so that is what a threshold must hold), of its
    observations from the ``min_pass_scans``-th on (before, a pass cannot propose), and the nearest it
    came. Only the scores ``scorer`` (a version) gave are read."""
    cfg = TrackerConfig()
    nth = (
        func.row_number()
        .over(partition_by=(Observation.pole_id, Scan.robot, Scan.session), order_by=Observation.id)
        .label("nth")
    )
    judged = (
        select(
            Observation.pole_id,
            Scan.robot,
            Scan.session,
            Observation.pass_score,
            Observation.range_m,
            nth,
        )
        .join(Scan, Scan.id == Observation.scan_id)
        .join(Pole, Pole.id == Observation.pole_id)
        .where(
            Pole.status == "mapped",
            Pole.id.not_in(set_aside()),
            Observation.pass_score.is_not(None),
            Observation.pass_scorer == scorer,
            Observation.id > Pole.reference_until,
        )
        .subquery()
    )
    best = func.max(case((judged.c.nth >= cfg.min_pass_scans, judged.c.pass_score)))
    rows = db.execute(
        select(best, func.min(judged.c.range_m))
        .group_by(judged.c.pole_id, judged.c.robot, judged.c.session)
        .having(best.is_not(None))
    ).all()
    return np.array([r[0] for r in rows], np.float64), np.array([r[1] for r in rows], np.float64)


def latest_evidence_thresholds(db: Session, encoder_version: str) -> Thresholds | None:
    """The change-evidence thresholds of the latest calibration, None where it had too few passes or
    calibrated another scorer's scores (the scorer's default threshold then holds until a calibration)."""
    cal = latest_calibration(db, encoder_version)
    ev = None if cal is None else cal.thresholds.get("evidence")
    if ev is None:
        return None
    if ev.get("scorer", "volume") != RegionScorer.default().version:
        logger.debug(
            "the latest calibration set thresholds on %s scores: not used", ev.get("scorer", "volume")
        )
        return None
    return Thresholds.from_json(ev)


def run_calibration(db: Session, encoder_version: str, actor: str, false_alarm_rate: float) -> Calibration:
    """Thresholds for ``encoder_version`` from the observations of unchanged mapped poles (flushed)."""
    from app.maps.service import lock_map

    lock_map(db)
    drift, rng, ids = calibration_drifts(db, encoder_version)
    cfg = CalibrationConfig(false_alarm_rate=false_alarm_rate)
    try:
        th = calibrate(drift, rng, ids, cfg)
    except CalibrationError as e:
        raise BadInputError(f"cannot calibrate: {e}") from e
    scorer = RegionScorer.default().version
    scores, nearest = calibration_pass_scores(db, scorer)
    evidence: dict[str, Any] | None = None
    try:
        evidence = {**calibrate(scores, nearest, None, cfg).to_json(), "scorer": scorer}
        note = f"change-evidence thresholds from {len(scores)} passes scored by {scorer}"
    except CalibrationError as e:
        note = f"change-evidence thresholds not calibrated ({e}): the default holds"
    cal = Calibration(
        encoder_version=encoder_version,
        created_by=actor,
        false_alarm_rate=false_alarm_rate,
        observations=th.observations,
        thresholds={**th.to_json(), "evidence": evidence, "evidence_note": note},
    )
    db.add(cal)
    db.flush()
    audit(db, actor, "calibrate", f"calibration:{cal.id}", overall=th.overall, observations=th.observations)
    logger.info(
        "calibrated %s: threshold %.4f from %d observations", encoder_version, th.overall, th.observations
    )
    return cal


def judge_pending(db: Session, thresholds: Thresholds, encoder_version: str) -> list[int]:
    """Give thresholds to the observations that had none (uploaded before this calibration) and are not yet
    judged; returns the poles whose observations got one, for the caller to propose changes on."""
    rows = db.execute(
        select(Observation, Pole)
        .join(Pole, Pole.id == Observation.pole_id)
        .where(
            Pole.status == "mapped",
            Observation.drift.is_not(None),
            Observation.threshold.is_(None),
            Observation.encoder_version == encoder_version,
            Observation.id > Pole.judged_until,
        )
    ).all()
    poles: set[int] = set()
    for obs, pole in rows:
        assert obs.drift is not None
        obs.threshold = thresholds.threshold(pole.id, obs.range_m)
        obs.exceeds = obs.drift > obs.threshold
        poles.add(pole.id)
    db.flush()
    return sorted(poles)


def reembed(db: Session, encoder: Encoder, actor: str, batch: int = 512) -> dict[str, int]:
    """Re-encode the map and every observation with ``encoder`` from their stored Pole-Images, without
    driving again. The map's states made by another encoder are replaced in one new map version (the old
    ones stay readable at the old versions); observations get new descriptors, and their drift is cleared
    until the next calibration, which must follow (thresholds belong to an encoder)."""
    from app.changes.service import reference_observations
    from app.maps.service import current_state, lock_map, open_state, publish
    from app.maps.views import rebuild_views

    lock_map(db)
    enc = encoder.version
    states = list(
        db.scalars(
            select(PoleState).where(
                is_current(),
                PoleState.image.is_not(None),
                (PoleState.encoder_version != enc) | PoleState.encoder_version.is_(None),
            )
        )
    )
    number = 0
    if states:
        number = publish(db, actor, f"re-embedded with {enc}", len(states))
        images = np.stack([unpack_image(st.image or b"") for st in states])
        desc = encoder.encode(images)
        for st, d in zip(states, desc, strict=True):
            st.version_to = number
            open_state(db, st, number, pack_vector(d), st.image, enc, st.change_id, st.votes, st.lean)
    done = 0
    while True:
        rows = list(
            db.scalars(
                select(Observation)
                .where(Observation.encoder_version != enc)
                .order_by(Observation.id)
                .limit(batch)
            )
        )
        if not rows:
            break
        desc = encoder.encode(np.stack([unpack_image(o.image) for o in rows]))  # rolls do not matter to it
        for o, d in zip(rows, desc, strict=True):
            o.descriptor = pack_vector(d)
            o.encoder_version = enc
            o.drift = o.threshold = None
            o.exceeds = None
        done += len(rows)
        db.flush()
    # each sensor's views, of the re-encoded observations of each pole's reference and since
    viewed = list(db.scalars(select(PoleView.pole_id).distinct().order_by(PoleView.pole_id)))
    now = datetime.now(UTC)
    for pole_id in viewed:
        current = current_state(db, pole_id)
        made_by = None if current is None or current.change_id is None else db.get(Change, current.change_id)
        rebuild_views(db, [pole_id], reference_observations(db, pole_id, made_by), now)
    audit(db, actor, "reembed", f"encoder:{enc}", map_version=number, states=len(states), observations=done)
    db.flush()
    return {"map_version": number, "states": len(states), "observations": done}


def calibrate_thresholds(state: ServiceState, actor: str, false_alarm_rate: float | None) -> Calibration:
    """Calibrate the thresholds of the running encoder (``run_calibration``, at the settings' false-alarm
    rate where none is given) and judge the observations uploaded before any calibration by them, in one
    transaction under the process's write lock. Proposals come from the passes' evidence as scans are
    uploaded: the new thresholds hold from the next scan."""
    far = false_alarm_rate or state.settings.false_alarm_rate
    version = state.encoder.version
    with state.write_lock, state.writes() as db:
        cal = run_calibration(db, version, actor, far)
        judge_pending(db, Thresholds.from_json(cal.thresholds), version)
        db.commit()
    return cal


def reembed_map(state: ServiceState, actor: str) -> dict[str, int]:
    """``reembed`` with the running encoder, in one transaction under the process's write lock."""
    with state.write_lock, state.writes() as db:
        done = reembed(db, state.encoder, actor)
        db.commit()
    return done


def keys_page(db: Session, limit: int, offset: int) -> tuple[Sequence[ApiKey], int]:
    """One page of the keys, oldest first, and how many there are."""
    return page(db, select(ApiKey), ApiKey.id, limit, offset)


def encoders_page(db: Session, limit: int, offset: int) -> tuple[Sequence[EncoderVersion], int]:
    """One page of the encoders that made descriptors here, oldest first, and how many there are."""
    return page(db, select(EncoderVersion), EncoderVersion.created_at, limit, offset)


def audit_page(db: Session, limit: int, offset: int) -> tuple[Sequence[AuditEntry], int]:
    """One page of the audit log, newest first, and how many entries there are."""
    return page(db, select(AuditEntry), AuditEntry.id.desc(), limit, offset)
