"""A proposal's evidence as data and as pictures: what the API serves and what the console shows."""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.changes.service import get_change, world_images
from app.core.blobs import unpack_image
from app.core.errors import NotFoundError
from app.core.models import Change, Observation, PoleState, Scan
from app.core.render import drift_png, evidence_png, pole_image_png, tilt_png, with_image_axes
from poleimage.change import difference_rgb, explain
from poleimage.change.evidence import Votes
from poleimage.change.lean import lean_deg
from poleimage.change.tracker import pole_grid

Picture = Literal["evidence", "reference", "observed", "difference", "drift"]
PICTURES: tuple[Picture, ...] = ("evidence", "reference", "observed", "difference", "drift")


def evidence_rows(db: Session, ch: Change) -> tuple[PoleState | None, list[Observation], list[Any]]:
    """The reference state, the evidence observations, and the pole's observations with their scans (the
    drift series, the latest 200)."""
    ref = None if ch.reference_state_id is None else db.get(PoleState, ch.reference_state_id)
    rows = db.execute(
        select(Observation, Scan)
        .join(Scan, Scan.id == Observation.scan_id)
        .where(Observation.pole_id == ch.pole_id)
        .order_by(Observation.id.desc())
        .limit(200)
    ).all()[::-1]
    ids = set(ch.observation_ids)
    evidence = list(db.scalars(select(Observation).where(Observation.id.in_(ids)).order_by(Observation.id)))
    return ref, evidence, list(rows)


def evidence(db: Session, ch: Change) -> dict[str, Any]:
    """The regions added and removed, and the drift series of the pole's observations."""
    ref, obs, rows = evidence_rows(db, ch)
    regions: list[dict[str, Any]] = []
    if ref is not None and ref.image is not None and obs:
        imgs, bearings = world_images(obs)
        if len(imgs):
            regions = [r.__dict__ for r in explain(unpack_image(ref.image), imgs, bearings).regions]
    ids = set(ch.observation_ids)
    series = [
        {
            "observation_id": o.id,
            "scan_id": s.id,
            "robot": s.robot,
            "session": s.session,
            "at": s.captured_at or s.received_at,
            "drift": o.drift,
            "threshold": o.threshold,
            "exceeds": o.exceeds,
            "evidence": o.id in ids,
        }
        for o, s in rows
    ]
    out: dict[str, Any] = {"regions": regions, "drift_series": series}
    if ch.kind == "new":
        out["candidate"] = candidate_evidence([o for o, _ in rows], [sc for _, sc in rows])
    return out


def candidate_evidence(obs: list[Observation], scans: list[Scan]) -> dict[str, Any] | None:
    """What tells a real new pole from a false one, over its sightings (the latest 200): how many, in how
    many passes (robot/session) and sessions; how far the sightings scatter about their mean (a pole stands
    still: a few centimetres; a person or a reflection wanders); its height and thickness, how upright its
    shaft reads (the lean's angle from the vertical), the detector's score, and the share of the returns
    around it on vehicles and people."""
    if not obs:
        return None
    world = np.array([(o.wx, o.wy) for o in obs if o.wx is not None and o.wy is not None]).reshape(-1, 2)
    leans = [lean_deg(o.lean) for o in obs if o.lean is not None]
    scatter = np.linalg.norm(world - world.mean(axis=0), axis=1) if len(world) else np.zeros(0)

    def median(values: list[float]) -> float | None:
        return float(np.median(values)) if values else None

    return {
        "sightings": len(obs),
        "passes": len({f"{sc.robot}/{sc.session}" for sc in scans}),
        "sessions": len({sc.session for sc in scans}),
        "scatter_m": None if not len(scatter) else float(np.median(scatter)),
        "height_m": median([o.height for o in obs]),
        "height_max_m": float(max(o.height for o in obs)),
        "radius_m": median([o.radius for o in obs]),
        "lean_deg": median(leans),
        "leans_measured": len(leans),
        "score": median([o.score for o in obs]),
        "nearest_m": float(min(o.range_m for o in obs)),
        "movable_share": median([o.movable_share for o in obs if o.movable_share is not None]),
    }


def picture_png(db: Session, change_id: int, picture: Picture) -> bytes:
    """The reference or observed Pole-Image, their difference (green added, red removed), or the drift."""
    ch = get_change(db, change_id)
    ref, obs, rows = evidence_rows(db, ch)
    if picture == "evidence" and ch.kind == "tilted" and ch.evidence is not None:
        ev = ch.evidence
        title = (
            f"pole {ch.pole_id}: pass {ev['proposed_by']} ({ev['scans']} scans) leans "
            f"{ev['change_deg']:.1f}° off the map's axis; {ch.support} supporting pass(es)"
        )
        return tilt_png(
            [lean for o in obs if (lean := o.lean) is not None],
            (ev["reference_lean"][0], ev["reference_lean"][1]),
            (ev["pass_lean"][0], ev["pass_lean"][1]),
            float(ev["azimuth_deg"]),
            title,
        )
    if picture == "evidence":
        if ref is None or ref.votes is None or ch.evidence is None:
            raise NotFoundError(f"change {change_id} ({ch.kind}) has no evidence of a pass to draw")
        grid = pole_grid(ref.x, ref.y, ref.z)
        current = Votes.total((Votes.from_bytes(o.votes) for o in obs if o.votes is not None), grid)
        title = (
            f"pole {ch.pole_id}: pass {ch.evidence['proposed_by']} ({ch.evidence['scans']} scans) against "
            f"the map's reference; {len(ch.passes or {})} pass(es), {ch.support} supporting"
        )
        return evidence_png(
            grid,
            Votes.from_bytes(ref.votes),
            current,
            title,
            ch.evidence["region_cells"],
            float(ch.evidence.get("nearest_m", 0.0)),
        )
    if picture == "drift":
        data = [(o, s) for o, s in rows if o.drift is not None]
        return drift_png(
            [o.drift for o, _ in data],
            [o.threshold for o, _ in data],
            [f"{s.session}#{s.id}" for _, s in data],
            f"pole {ch.pole_id}: drift of its observations",
        )
    imgs, bearings = world_images(obs)
    ref_img = np.zeros((80, 360), np.uint8) if ref is None or ref.image is None else unpack_image(ref.image)
    observed = imgs.max(axis=0) if len(imgs) else np.zeros_like(ref_img)
    if picture == "reference":
        if ref is None or ref.image is None:
            raise NotFoundError(f"change {change_id} ({ch.kind}) has no reference image")
        return pole_image_png(ref_img)
    if picture == "observed":
        return pole_image_png(observed)
    ex = explain(ref_img, imgs if len(imgs) else observed[None], bearings if len(imgs) else [0.0])
    return with_image_axes(difference_rgb(ref_img, observed, ex))
