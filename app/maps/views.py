"""Each sensor's view of a pole (``app.core.models.PoleView``): the running sum of the descriptors of the
pole's observations by that sensor, kept as scans are identified, and read by identification in place of
the map's reference for scans of that sensor.

Why: a pole's reference is its Pole-Image from the drive that mapped it. A 16-laser sensor sees the 3 m
around a pole with a few rings, a 64-laser one with dozens, so the VLP-16's Pole-Image of a pole mapped by
an HDL-64E agrees with the map's no better than chance (README, "Every common LiDAR"), and a scan is only
placed where its descriptors agree with the map's. Once a sensor has been identified at a pole (with a pose
prior, or tracked), its later scans are compared with what that sensor saw there. The mean of single-scan
descriptors also describes a pole better than the descriptor of the pass's merged image does for the
sensor that mapped it (seed-107 town, HDL-64E: Recall@1 0.67 against 0.54).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import replace
from datetime import datetime

import numpy as np
import numpy.typing as npt
from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from app.core.blobs import pack_vector, unpack_vector
from app.core.models import Observation, Pole, PoleView, Scan
from poleimage.matching import MapPoles

F32 = npt.NDArray[np.float32]
MIN_VIEW_OBSERVATIONS = 2  # a view stands in for the reference once this many observations made it


Seen = tuple[int, str, str, F32]  # (pole id, sensor, encoder version, descriptor): one observation


def add_to_views(db: Session, seen: Iterable[Seen], now: datetime) -> None:
    """More observations of poles, each added to its sensor's view of its pole by its encoder (the caller
    holds the map's write lock): one read of the views they touch, then one write of each."""
    sums: dict[tuple[int, str, str], tuple[int, F32]] = {}
    for pole_id, sensor, encoder_version, descriptor in seen:
        key = (pole_id, sensor, encoder_version)
        d = np.asarray(descriptor, np.float32)
        n, total = sums.get(key, (0, d))
        sums[key] = (n + 1, d if n == 0 else total + d)
    if not sums:
        return
    existing = {
        (v.pole_id, v.sensor, v.encoder_version): v
        for v in db.scalars(select(PoleView).where(PoleView.pole_id.in_({k[0] for k in sums})))
    }
    for key, (n, total) in sorted(sums.items(), key=lambda kv: kv[0]):
        view = existing.get(key)
        if view is None:
            pole_id, sensor, encoder_version = key
            db.add(
                PoleView(
                    pole_id=pole_id,
                    sensor=sensor,
                    encoder_version=encoder_version,
                    observations=n,
                    descriptor_sum=pack_vector(total),
                    updated_at=now,
                )
            )
            continue
        before = unpack_vector(view.descriptor_sum)
        assert len(before) == len(total), "one encoder version gives descriptors of one dimension"
        view.descriptor_sum = pack_vector(before + total)
        view.observations += n
        view.updated_at = now
    db.flush()


def stands_in(pole: Pole, view: PoleView, encoder_version: str) -> bool:
    """Whether identification compares scans of the view's sensor with ``view`` instead of the pole's
    reference (as ``view_descriptors`` reads them for the running encoder)."""
    return (
        pole.status == "mapped"
        and view.encoder_version == encoder_version
        and view.observations >= MIN_VIEW_OBSERVATIONS
    )


def view_descriptors(
    db: Session, sensor: str, encoder_version: str, pole_ids: Sequence[int] | None = None
) -> dict[int, F32]:
    """Per mapped pole (of ``pole_ids``, or all), the unit mean of ``sensor``'s view by ``encoder_version``,
    where at least ``MIN_VIEW_OBSERVATIONS`` observations made it (the views that stand in for the
    references)."""
    q = (
        select(PoleView.pole_id, PoleView.descriptor_sum)
        .join(Pole, Pole.id == PoleView.pole_id)
        .where(
            Pole.status == "mapped",
            PoleView.sensor == sensor,
            PoleView.encoder_version == encoder_version,
            PoleView.observations >= MIN_VIEW_OBSERVATIONS,
        )
    )
    if pole_ids is not None:
        q = q.where(PoleView.pole_id.in_(list(pole_ids)))
    out: dict[int, F32] = {}
    for pole_id, raw in db.execute(q):
        v = unpack_vector(raw)
        n = float(np.linalg.norm(v))
        if n > 0:
            out[int(pole_id)] = (v / n).astype(np.float32)
    return out


VIEWED = 1  # MapPoles.described of a row whose descriptor is the scan's own sensor's view (0: the reference)


def seen_by(poles: MapPoles, views: dict[int, F32]) -> MapPoles:
    """``poles`` with each mapped pole's descriptor replaced by its view where ``views`` has one, and which
    rows were (``described``: ``VIEWED``, else 0)."""
    desc = poles.descriptors.copy()
    described = np.zeros(len(poles), np.int64)
    mapped = np.ones(len(poles), bool) if poles.surveyed is None else poles.surveyed
    for k, pole_id in enumerate(poles.ids.tolist()):
        v = views.get(int(pole_id))
        if v is not None and mapped[k] and len(v) == desc.shape[1]:
            desc[k] = v
            described[k] = VIEWED
    return replace(poles, descriptors=desc, described=described)


def rebuild_views(
    db: Session, pole_ids: Iterable[int], observations: Sequence[Observation], now: datetime
) -> None:
    """The views of ``pole_ids`` made again from ``observations`` alone (those of a new reference: the pole
    as it looks since a change; or re-encoded ones), each counted under its scan's sensor and its encoder;
    observations of no pose or no known sensor count in none."""
    ids = sorted(set(pole_ids))
    db.execute(delete(PoleView).where(PoleView.pole_id.in_(ids)))
    posed = [o for o in observations if o.pole_id in ids and o.wx is not None]
    if not posed:
        return
    segmentation = dict(
        db.execute(select(Scan.id, Scan.segmentation).where(Scan.id.in_({o.scan_id for o in posed}))).all()
    )
    sensors = {o.id: (segmentation.get(o.scan_id) or {}).get("sensor") for o in posed}
    add_to_views(
        db,
        (
            (o.pole_id, str(sensors[o.id]), o.encoder_version, unpack_vector(o.descriptor))
            for o in posed
            if sensors[o.id] and o.pole_id is not None
        ),
        now,
    )
