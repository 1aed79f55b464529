"""One uploaded scan, end to end: validate, detect and encode (outside any transaction), then identify and
store everything in one transaction: the scan, its observations, pole updates and change proposals."""

from __future__ import annotations

import hashlib
import logging
import math
from collections.abc import Sequence
from datetime import UTC, datetime
from typing import Any

import numpy as np
import numpy.typing as npt
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.admin.service import latest_evidence_thresholds, latest_thresholds
from app.changes.service import (
    judge_pass_of,
    judge_tilt_of,
    propose_new,
    propose_removed,
    withdraw_removal,
)
from app.core.blobs import pack_image, pack_labels, pack_points, pack_vector
from app.core.errors import BadInputError, ConflictError, NotFoundError, TooLargeError
from app.core.models import Change, Observation, Pole, Scan
from app.core.paging import page
from app.core.security import Principal
from app.core.state import ServiceState
from app.maps.plan import add_scan
from app.maps.service import latest_version, lock_map, map_poles
from app.maps.views import Seen, add_to_views, seen_by, view_descriptors
from app.scans.schemas import ScanMetadata, ScanPublic
from app.scans.window import Taken
from poleimage.change import line_of_sight
from poleimage.change.tracker import TrackerConfig, pole_grid
from poleimage.errors import ScanFormatError
from poleimage.io.formats import read_scan_bytes, sniff_format
from poleimage.matching import MapPoles, PairIndex, yaw_of
from poleimage.matching.localise import TRACK_SCANS, Localised, PosePrior, Stamp, TrackPoint, localise
from poleimage.pipeline import ScanPoles, roll_to_world
from poleimage.sensors import SensorMismatchError, SensorReading, read_sensor

logger = logging.getLogger(__name__)
F64 = npt.NDArray[np.float64]
REGION_STATUSES = ("mapped", "candidate", "rejected")
IDEMPOTENCY_REUSED = "Idempotency-Key {key!r} was used before for a different scan"


def request_digest(raw: bytes, metadata_json: str) -> str:
    h = hashlib.sha256(raw)
    h.update(b"\0")
    h.update(metadata_json.encode())
    return h.hexdigest()


def replay(db: Session, who: Principal, key: str | None, digest: str) -> dict[str, Any] | None:
    """The stored answer of an earlier upload with this Idempotency-Key, or None; 409 for another scan."""
    if key is None:
        return None
    row = db.scalar(select(Scan).where(Scan.api_key_id == who.key_id, Scan.idempotency_key == key))
    if row is None:
        return None
    if row.request_sha256 != digest:
        raise ConflictError(IDEMPOTENCY_REUSED.format(key=key))
    return {**row.response, "replayed": True}


def parse_points(
    state: ServiceState, raw: bytes, filename: str, meta: ScanMetadata
) -> tuple[npt.NDArray[np.float32], SensorReading]:
    """The scan's points (N, 4) and the sensor they are read as (``SensorReading.name``): the one the
    metadata names, where the scan agrees with its profile, else the one told from the scan (None: too few
    returns to tell), with what the scan was told as. BadInputError for a file that cannot be read, a scan
    that contradicts its sensor or fits none; TooLargeError."""
    s = state.settings
    if len(raw) > s.max_upload_bytes:
        raise TooLargeError(f"scan file is {len(raw)} bytes; the limit is {s.max_upload_bytes}")
    try:
        points = read_scan_bytes(raw, filename, meta.format)
    except ScanFormatError as e:
        raise BadInputError(str(e)) from e
    if len(points) < s.min_points:
        raise BadInputError(f"scan holds {len(points)} points; at least {s.min_points} are needed")
    if len(points) > s.max_points:
        raise TooLargeError(f"scan holds {len(points)} points; the limit is {s.max_points}")
    try:
        reading = read_sensor(points, meta.sensor)
    except SensorMismatchError as e:
        raise BadInputError(str(e)) from e
    return points, reading


def process_scan(
    state: ServiceState,
    who: Principal,
    meta: ScanMetadata,
    metadata_json: str,
    raw: bytes,
    filename: str,
    idempotency_key: str | None,
) -> dict[str, Any]:
    """Everything ``POST /v1/scans`` does; returns the ScanPublic JSON (the same again for a retried key)."""
    digest = request_digest(raw, metadata_json)
    with state.sessions() as db:
        earlier = replay(db, who, idempotency_key, digest)
    if earlier is not None:
        return earlier
    points, reading = parse_points(state, raw, filename, meta)
    sensor = reading.name
    fmt = meta.format or sniff_format(raw, filename)
    odometry = meta.odometry_matrix()
    taken = None  # a sparse sensor's scan with its odometry: found in a window of the scans before it
    if odometry is not None and sensor is not None and state.pipeline.config.window_size(sensor) > 1:
        taken = Taken(meta.robot, meta.session, sensor, odometry, meta.frame, meta.captured_at)
    window = None if taken is None else state.recent.window(taken)
    # the CPU work, before any lock or transaction
    # the reading handed on: the pipeline's segmenter does not tell the scan's sensor again
    result = state.pipeline.process(points, sensor, window, reading)
    for stage, sec in result.seconds.items():
        state.metrics.stage.labels(stage).observe(sec)
    with state.write_lock, state.writes() as db:
        earlier = replay(db, who, idempotency_key, digest)
        if earlier is not None:
            return earlier
        try:
            response = _store(state, db, who, meta, result, points, digest, filename, fmt, idempotency_key)
            db.commit()
        except IntegrityError:  # another worker stored this Idempotency-Key first
            db.rollback()
            earlier = replay(db, who, idempotency_key, digest)
            if earlier is None:
                raise
            return earlier
    if taken is not None:  # stored: the scans after it may find their poles in it too
        state.recent.add(taken, points, result.drawn)
    state.metrics.scans.labels("stored").inc()
    state.metrics.poles.inc(len(result.poles))
    for ch in response["changes_proposed"]:
        state.metrics.proposals.labels(ch["kind"]).inc()
    return response


class _DbMap:
    """The map as localisation reads it (``poleimage.matching.localise.PoleMap``), from the database, as
    ``sensor`` sees it: each mapped pole's descriptor is that sensor's view of it where it has one
    (``app.maps.views``), its reference elsewhere. The mapped poles' pair index is built once per map
    version and kept in the service's state. ``references`` keeps the references of the poles handed out:
    drift is measured against those, as its thresholds were calibrated."""

    def __init__(self, db: Session, state: ServiceState, sensor: str | None) -> None:
        self.db, self.state, self.sensor = db, state, sensor
        self.dim, self.encoder = state.encoder.config.dim, state.encoder.version
        self.references: dict[int, npt.NDArray[np.float32]] = {}
        # the sensor's views of the whole map, once read (the search of the whole map reads them all; the
        # questions after it ask for some of them again): views do not change while a scan is identified
        self._every_view: dict[int, npt.NDArray[np.float32]] | None = None

    def _seen(self, poles: MapPoles, everywhere: bool = False) -> MapPoles:
        for pole_id, ref in zip(poles.ids.tolist(), poles.descriptors, strict=True):
            self.references[int(pole_id)] = ref
        if self.sensor is None:
            return poles
        if everywhere and self._every_view is None:
            self._every_view = view_descriptors(self.db, self.sensor, self.encoder)
        views = self._every_view
        if views is None:
            views = view_descriptors(self.db, self.sensor, self.encoder, poles.ids.tolist())
        return seen_by(poles, views)

    def near(self, centre: tuple[float, float], radius_m: float) -> tuple[MapPoles, list[Pole]]:
        poles, rows = map_poles(self.db, REGION_STATUSES, centre, radius_m, self.dim, self.encoder)
        return self._seen(poles), rows

    def mapped(self) -> tuple[MapPoles, PairIndex]:
        version = latest_version(self.db)
        cached = self.state.constellation
        if cached is None or cached[0] != version:
            # the map only changes when a version is published: its pole pairs are built once per version
            mapped, _ = map_poles(self.db, ("mapped",), dim=self.dim, encoder_version=self.encoder)
            cached = (version, mapped, PairIndex.build(mapped))
            self.state.constellation = cached
        return self._seen(cached[1], everywhere=True), cached[2]

    def mapped_near(self, centre: tuple[float, float], radius_m: float) -> MapPoles:
        return self._seen(map_poles(self.db, ("mapped",), centre, radius_m, self.dim, self.encoder)[0])


def _stamp(captured_at: datetime | None, frame: int | None) -> Stamp:
    return Stamp(None if captured_at is None else captured_at.timestamp(), frame)


def _recent_scans(db: Session, robot: str, session: str) -> list[TrackPoint]:
    """The robot's last ``TRACK_SCANS`` scans of the session (newest upload first): poses and stamps."""
    recent = db.execute(
        select(Scan.pose, Scan.captured_at, Scan.frame)
        .where(Scan.robot == robot, Scan.session == session)
        .order_by(Scan.id.desc())
        .limit(TRACK_SCANS)
    ).all()
    return [
        TrackPoint(None if p is None else np.array(p, dtype=np.float64).reshape(4, 4), _stamp(t, f))
        for p, t, f in recent
    ]


def _identify(
    db: Session, state: ServiceState, meta: ScanMetadata, result: ScanPoles, sensor: str | None
) -> tuple[Localised[Pole], _DbMap]:
    """The identification, the poles it matched against and their arrays (``match`` indexes both), and the
    map as ``sensor`` sees it that it read them from."""
    prior = meta.pose_prior
    pole_map = _DbMap(db, state, sensor)
    return localise(
        result.xy,
        result.z,
        result.descriptors,
        pole_map,
        prior=None if prior is None else PosePrior(prior.as_matrix(), prior.sigma_xy_m, prior.sigma_yaw_deg),
        recent=lambda: _recent_scans(db, meta.robot, meta.session),
        stamp=_stamp(meta.captured_at, meta.frame),
        max_range_m=state.pipeline.config.max_range_m,
    ), pole_map


def _store(
    state: ServiceState,
    db: Session,
    who: Principal,
    meta: ScanMetadata,
    result: ScanPoles,
    points: npt.NDArray[np.float32],
    digest: str,
    filename: str,
    fmt: str,
    idempotency_key: str | None,
) -> dict[str, Any]:
    s = state.settings
    n_points = len(points)
    enc = state.encoder.version
    lock_map(db)
    sensor = None if result.segmentation is None else result.segmentation.sensor  # None: too few returns
    found, pole_map = _identify(db, state, meta, result, sensor)
    ident, region = found.identification, found.rows
    pose = ident.pose
    scan = Scan(
        robot=meta.robot,
        session=meta.session,
        captured_at=meta.captured_at,
        frame=meta.frame,
        api_key_id=who.key_id,
        idempotency_key=idempotency_key,
        request_sha256=digest,
        file_name=filename[:255],
        file_format=fmt,
        points=n_points,
        pose=None if pose is None else [float(v) for v in pose.ravel()],
        pose_source=ident.source,
        pose_prior=None if meta.pose_prior is None else meta.pose_prior.model_dump(),
        detections=len(result.poles),
        identified=0,
        encoder_version=enc,
        segmentation=_segmentation_json(result),
        response={},
    )
    db.add(scan)
    db.flush()  # the Idempotency-Key's unique constraint speaks here
    thresholds = latest_thresholds(db, enc)
    tracker = TrackerConfig(threshold=s.change_threshold)
    if s.tilt_deg is not None:
        tracker = tracker.model_copy(update={"tilt_deg": s.tilt_deg})
    now = datetime.now(UTC)
    if pose is not None and result.plan is not None:
        add_scan(db, result.plan.to_world(pose), result.plan.kind, now)
    touched: dict[int, Pole] = {}
    voted: dict[int, Observation] = {}  # pole id -> its observation with votes in this scan
    leaning: set[int] = set()  # the mapped poles whose lean this scan measured
    images = result.images if pose is None else roll_to_world(result.images, yaw_of(pose))
    detections: list[dict[str, Any]] = []
    seen: list[Seen] = []  # each posed observation of a pole, for its sensor's view of it
    for i, det in enumerate(result.poles):
        world = None if pose is None else pose[:3, :3] @ np.array([det.x, det.y, det.z]) + pose[:3, 3]
        pole: Pole | None = None
        movable = result.movable(i)
        if ident.match[i] >= 0:
            pole = region[int(ident.match[i])]  # match indexes the map poles, in the order of ``region``
            if movable and pole.status == "candidate":
                pole = None  # a person or a vehicle where a candidate stands is no sighting of it
        elif world is not None and not movable:
            pole = Pole(
                status="candidate", x=float(world[0]), y=float(world[1]), z=float(world[2]), radius=det.radius
            )
            db.add(pole)
            db.flush()
        local = result.local[i]
        if pose is not None:
            local = local @ pose[:3, :3].T.astype(np.float32)
        drift = threshold = None
        exceeds = None
        if pole is not None and pole.status == "mapped":
            # the reference as identification loaded it: NaN where there is none by the running encoder
            ref = pole_map.references[pole.id].astype(np.float64)
            if not np.isnan(ref).any():
                drift = float(np.linalg.norm(result.descriptors[i].astype(np.float64) - ref))
                if thresholds is not None:
                    threshold = thresholds.threshold(pole.id, det.range_m)
                    exceeds = drift > threshold
        votes = None
        if pole is not None and pose is not None and result.sight is not None:
            # this scan's votes in the pole's evidence grid: what it saw occupied and seen through there
            votes = result.votes(i, pole_grid(pole.x, pole.y, pole.z, tracker), pose).to_bytes()
        movable_share, foliage_share = result.shares(i)
        world_lean = result.world_lean_of(i, pose)
        bearing = None
        if world is not None and pose is not None:
            bearing = math.degrees(math.atan2(pose[1, 3] - world[1], pose[0, 3] - world[0])) % 360.0
        obs = Observation(
            scan_id=scan.id,
            pole_id=None if pole is None else pole.id,
            detection=i,
            sx=det.x,
            sy=det.y,
            sz=det.z,
            wx=None if world is None else float(world[0]),
            wy=None if world is None else float(world[1]),
            wz=None if world is None else float(world[2]),
            range_m=det.range_m,
            radius=det.radius,
            height=det.height,
            score=det.score,
            descriptor=pack_vector(result.descriptors[i]),
            encoder_version=enc,
            image=pack_image(images[i]),
            image_frame="sensor" if pose is None else "world",
            sensor_bearing_deg=bearing,
            local_points=pack_points(local),
            local_labels=pack_labels(result.labels[i]) if result.labels else None,
            movable_share=movable_share,
            foliage_share=foliage_share,
            residual_m=None if math.isnan(ident.residual_m[i]) else float(ident.residual_m[i]),
            drift=drift,
            threshold=threshold,
            exceeds=exceeds,
            votes=votes,
            lean_x=None if world_lean is None else world_lean[0],
            lean_y=None if world_lean is None else world_lean[1],
        )
        db.add(obs)
        db.flush()
        if votes is not None and pole is not None and pole.status == "mapped":
            voted[pole.id] = obs
        if world_lean is not None and pole is not None and pole.status == "mapped":
            leaning.add(pole.id)
        if pole is not None and world is not None and sensor is not None:
            seen.append((pole.id, sensor, enc, result.descriptors[i]))
        if pole is not None:
            pole.observation_count += 1
            pole.last_seen_at = now
            if pole.status == "candidate" and world is not None:
                # a candidate's position is the running mean of its sightings
                k = pole.observation_count
                pole.x += (float(world[0]) - pole.x) / k
                pole.y += (float(world[1]) - pole.y) / k
                pole.z += (float(world[2]) - pole.z) / k
            if pole.status == "mapped":
                pole.miss_count = 0
                withdraw_removal(db, pole, f"detected again in scan {scan.id}")
            touched[pole.id] = pole
        described = result.describe(i)  # what `poleimage detect` prints of it too
        del described["movable"]  # said by the status
        detections.append(
            {
                **described,
                "world_xy": None if world is None else [float(world[0]), float(world[1])],
                "status": _status(pole, ident.match[i] >= 0, movable),
                "pole_id": None if pole is None else pole.id,
                "observation_id": obs.id,
                "drift": drift,
                "threshold": threshold,
                "movable_share": movable_share,
                "foliage_share": foliage_share,
            }
        )
    add_to_views(db, seen, now)
    missed, present = (
        ([], []) if pose is None else _count_misses(db, region, touched, pose, points, s.removal_range_m)
    )
    for pole in present:
        withdraw_removal(db, pole, f"returns at its place in scan {scan.id}")
    proposed: list[Change] = []
    ev_thresholds = latest_evidence_thresholds(db, enc) if voted else None
    by_observation = {d["observation_id"]: d for d in detections}
    for pole in touched.values():
        # a tilt first: a leaning shaft can leave a region behind, but the tilt is what changed
        tilted = judge_tilt_of(db, pole, meta.robot, meta.session, tracker) if pole.id in leaning else None
        changed = None
        if pole.id in voted:
            obs = voted[pole.id]
            changed = judge_pass_of(db, pole, obs, meta.robot, meta.session, ev_thresholds, tracker)
            by_observation[obs.id].update(change_score=obs.pass_score, change_threshold=obs.pass_threshold)
        for ch in (tilted, changed, propose_new(db, pole, s)):
            if ch is not None:
                proposed.append(ch)
    for pole in missed:
        ch = propose_removed(db, pole, s)
        if ch is not None:
            proposed.append(ch)
    scan.identified = int(sum(1 for d in detections if d["status"] == "identified"))
    read_as = sensor
    response = ScanPublic(
        id=scan.id,
        robot=scan.robot,
        session=scan.session,
        captured_at=meta.captured_at,
        frame=meta.frame,
        points=n_points,
        format=fmt,
        sensor=read_as,
        sensor_source=None if read_as is None else ("named" if meta.sensor else "told"),
        encoder_version=enc,
        map_version=latest_version(db),
        pose={
            "source": ident.source,
            "matrix": scan.pose,
            "x": None if pose is None else float(pose[0, 3]),
            "y": None if pose is None else float(pose[1, 3]),
            "yaw_deg": None if pose is None else math.degrees(yaw_of(pose)),
            "matched_poles": ident.matched,
        },
        segmentation=scan.segmentation,
        window_scans=result.window_scans,
        detections=detections,
        changes_proposed=[{"id": c.id, "kind": c.kind, "pole_id": c.pole_id} for c in proposed],
    ).model_dump(mode="json")
    scan.response = response
    db.flush()
    return response


def _segmentation_json(result: ScanPoles) -> dict[str, Any]:
    seg = result.segmentation
    if seg is None:  # pragma: no cover - the pipeline always segments
        return {"segmenter": "", "sensor": None, "judged": False, "note": "not segmented", "returns": {}}
    return {
        "segmenter": seg.segmenter,
        "sensor": seg.sensor,
        "judged": seg.judged,
        "note": seg.note,
        "returns": seg.counts,
    }


def _status(pole: Pole | None, matched: bool, movable: bool) -> str:
    if pole is None:
        return "movable" if movable else "unidentified"
    if pole.status == "mapped" and matched:
        return "identified"
    if pole.status == "rejected":
        return "rejected"
    return "candidate"


def _count_misses(
    db: Session,
    region: Sequence[Pole],
    seen: dict[int, Pole],
    pose: F64,
    points: npt.NDArray[np.float32],
    reach_m: float,
) -> tuple[list[Pole], list[Pole]]:
    """Mapped poles within reach that this scan did not detect: one miss more where the sensor saw through
    their place (below the highest any observation saw of it), none where something hid it, and a clean
    slate where returns stand at their place. Returns (missed, present)."""
    cand = [
        p
        for p in region
        if p.status == "mapped"
        and p.id not in seen
        and math.hypot(p.x - pose[0, 3], p.y - pose[1, 3]) <= reach_m
    ]
    if not cand:
        return [], []
    world = np.array([(p.x, p.y, p.z) for p in cand])
    local = (world - pose[:3, 3]) @ pose[:3, :3]  # world -> sensor frame
    seen_to = dict(
        db.execute(
            select(Observation.pole_id, func.max(Observation.height))
            .where(Observation.pole_id.in_([p.id for p in cand]))
            .group_by(Observation.pole_id)
        ).all()
    )
    # a pole no observation measured (a map imported without them): the whole band
    tops = [math.inf if seen_to.get(p.id) is None else float(seen_to[p.id]) for p in cand]
    missed, present = [], []
    for p, sight in zip(cand, line_of_sight(points, local, tops_m=tops), strict=True):
        if sight == "seen_through":
            p.miss_count += 1
            missed.append(p)
        elif sight == "present":
            p.miss_count = 0
            present.append(p)
    return missed, present


def find_scans(
    db: Session, robot: str | None, session: str | None, limit: int, offset: int
) -> tuple[Sequence[Scan], int]:
    """One page of the scans of a robot and a session (None: any), newest first, and how many there are."""
    q = select(Scan)
    if robot:
        q = q.where(Scan.robot == robot)
    if session:
        q = q.where(Scan.session == session)
    return page(db, q, Scan.id.desc(), limit, offset)


def get_scan_row(db: Session, scan_id: int) -> Scan:
    """The scan ``scan_id``; NotFoundError for no such scan."""
    row = db.get(Scan, scan_id)
    if row is None:
        raise NotFoundError(f"scan {scan_id} does not exist")
    return row
