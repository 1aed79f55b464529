"""Positive pairs without labels: each pole tracked across the consecutive scans of one session.

The robot's poses put every scan's detections into one frame; a detection continues the track whose axis is
nearest (within a gate, one-to-one by the Hungarian method), or starts a new one. Every observation keeps
its single-scan Pole-Image, drawn with bearings in the world frame (so that the observations of one track
line up; the encoder does not rely on it); the OR of a track's images is its pass image, the denser view
after driving past the pole. Track identities, not the simulator's pole ids, are what training uses; the
ground-truth id of each track (nearest ground-truth pole) is kept for evaluation only.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field

from poleimage.descriptor.image import PoleImageConfig, pole_images
from poleimage.detection.poles import DetectionConfig, detect_poles
from poleimage.errors import DatasetError
from poleimage.matching.identify import assign_within
from poleimage.segmentation import SegmentationConfig, image_mask, load_segmenter
from poleimage.sim.dataset import Dataset, SessionData

log = logging.getLogger(__name__)

FORMAT_VERSION = 1


class TrackingConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    max_range_m: float = Field(20.0, gt=0.0, description="detections farther from the sensor are not used")
    gate_m: float = Field(0.7, gt=0.0, description="a detection continues a track whose axis is this close")
    max_gap_scans: int = Field(10, ge=1, description="a track unseen for this many scans ends")
    gt_match_m: float = Field(0.7, gt=0.0, description="a track is ground-truth pole k within this distance")
    detection: DetectionConfig = DetectionConfig()
    image: PoleImageConfig = PoleImageConfig()
    segmented: bool = Field(True, description="draw the Pole-Images from the static returns, as the service")
    segmentation: SegmentationConfig = SegmentationConfig()
    foliage_in_image: bool = Field(False, description="with segmented: foliage drawn too")


@dataclass
class Observations:
    """Pole observations of one or more sessions, with their tracks.

    Per observation (N): track, session index, scan index, range from the sensor (m), world axis (N, 2) and
    the single-scan Pole-Image (N, rows, cols) uint8. Per track (T): session index, world axis (T, 2),
    number of observations, the pass image (T, rows, cols) uint8, and the ground-truth pole id (-1: none).
    """

    sessions: list[str]
    obs_track: npt.NDArray[np.int64]
    obs_session: npt.NDArray[np.int64]
    obs_scan: npt.NDArray[np.int64]
    obs_range: npt.NDArray[np.float32]
    obs_xy: npt.NDArray[np.float64]
    obs_images: npt.NDArray[np.uint8]
    track_session: npt.NDArray[np.int64]
    track_xy: npt.NDArray[np.float64]
    track_count: npt.NDArray[np.int64]
    track_images: npt.NDArray[np.uint8]
    track_gt: npt.NDArray[np.int64]
    source: str = ""

    def __len__(self) -> int:
        return len(self.obs_track)

    @property
    def n_tracks(self) -> int:
        return len(self.track_session)

    @cached_property
    def by_track(self) -> list[npt.NDArray[np.int64]]:
        """Per track, the indices of its observations, ascending."""
        order = np.argsort(self.obs_track, kind="stable")
        starts = np.searchsorted(self.obs_track[order], np.arange(self.n_tracks + 1))
        return [order[starts[t] : starts[t + 1]] for t in range(self.n_tracks)]

    @classmethod
    def concat(cls, parts: list[Observations], same_world: bool = False) -> Observations:
        """One set from several (cities or drives): track and session indices renumbered, sessions named
        ``source:session``, and each part's world moved 100 km from the previous one, so that places of
        different parts never coincide. ``same_world``: the parts are one world seen by different sensors
        on the same drives (one simulation rendered per sensor), kept where they are."""
        if not parts:
            raise DatasetError("nothing to concatenate")
        if same_world and len({p.source for p in parts}) < len(parts):
            raise DatasetError("one world seen by several sensors: each part must come from its own data set")
        shift = 0.0 if same_world else 1e5
        t_off = np.cumsum([0] + [p.n_tracks for p in parts])[:-1]
        s_off = np.cumsum([0] + [len(p.sessions) for p in parts])[:-1]
        return cls(
            sessions=[f"{p.source}:{s}" for p in parts for s in p.sessions],
            obs_track=np.concatenate([p.obs_track + o for p, o in zip(parts, t_off, strict=True)]),
            obs_session=np.concatenate([p.obs_session + o for p, o in zip(parts, s_off, strict=True)]),
            obs_scan=np.concatenate([p.obs_scan for p in parts]),
            obs_range=np.concatenate([p.obs_range for p in parts]),
            obs_xy=np.concatenate([p.obs_xy + shift * k for k, p in enumerate(parts)]),
            obs_images=np.concatenate([p.obs_images for p in parts]),
            track_session=np.concatenate([p.track_session + o for p, o in zip(parts, s_off, strict=True)]),
            track_xy=np.concatenate([p.track_xy + shift * k for k, p in enumerate(parts)]),
            track_count=np.concatenate([p.track_count for p in parts]),
            track_images=np.concatenate([p.track_images for p in parts]),
            track_gt=np.concatenate([p.track_gt for p in parts]),
            source=" + ".join(p.source for p in parts),
        )

    def with_map_from(self, other: Observations) -> Observations:
        """This set with its first session's observations and tracks replaced by ``other``'s first session
        (the same streets seen by another sensor): what a map made with one sensor and queried with
        another is. Track ground-truth ids must name the same poles in both."""
        mine, theirs = self.obs_session > 0, other.obs_session == 0
        keep_t, take_t = self.track_session > 0, other.track_session == 0
        new_id = np.full(self.n_tracks, -1, np.int64)
        new_id[keep_t] = np.arange(int(keep_t.sum())) + int(take_t.sum())
        their_id = np.full(other.n_tracks, -1, np.int64)
        their_id[take_t] = np.arange(int(take_t.sum()))
        return Observations(
            sessions=[f"{other.source}:{other.sessions[0]}", *self.sessions[1:]],
            obs_track=np.concatenate([their_id[other.obs_track[theirs]], new_id[self.obs_track[mine]]]),
            obs_session=np.concatenate([other.obs_session[theirs], self.obs_session[mine]]),
            obs_scan=np.concatenate([other.obs_scan[theirs], self.obs_scan[mine]]),
            obs_range=np.concatenate([other.obs_range[theirs], self.obs_range[mine]]),
            obs_xy=np.concatenate([other.obs_xy[theirs], self.obs_xy[mine]]),
            obs_images=np.concatenate([other.obs_images[theirs], self.obs_images[mine]]),
            track_session=np.concatenate([other.track_session[take_t], self.track_session[keep_t]]),
            track_xy=np.concatenate([other.track_xy[take_t], self.track_xy[keep_t]]),
            track_count=np.concatenate([other.track_count[take_t], self.track_count[keep_t]]),
            track_images=np.concatenate([other.track_images[take_t], self.track_images[keep_t]]),
            track_gt=np.concatenate([other.track_gt[take_t], self.track_gt[keep_t]]),
            source=f"{other.source} map, {self.source} queries",
        )

    def save(self, path: str | Path) -> None:
        """Write as a compressed .npz (images bit-packed)."""
        np.savez_compressed(
            path,
            format_version=FORMAT_VERSION,
            sessions=np.array(self.sessions),
            source=np.array(self.source),
            image_shape=np.array(self.obs_images.shape[1:]),
            obs_track=self.obs_track,
            obs_session=self.obs_session,
            obs_scan=self.obs_scan,
            obs_range=self.obs_range,
            obs_xy=self.obs_xy,
            obs_images=np.packbits(self.obs_images.reshape(len(self.obs_images), -1), axis=1),
            track_session=self.track_session,
            track_xy=self.track_xy,
            track_count=self.track_count,
            track_images=np.packbits(self.track_images.reshape(len(self.track_images), -1), axis=1),
            track_gt=self.track_gt,
        )

    @classmethod
    def load(cls, path: str | Path) -> Observations:
        try:
            z = np.load(path)
        except (OSError, ValueError) as e:
            raise DatasetError(f"{path}: not an observations file ({e})") from e
        if "format_version" not in z or int(z["format_version"]) != FORMAT_VERSION:
            raise DatasetError(f"{path}: not an observations file of format {FORMAT_VERSION}")
        shape = tuple(int(v) for v in z["image_shape"])
        n_px = shape[0] * shape[1]

        def unpack(a: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
            return np.unpackbits(a, axis=1, count=n_px).reshape(len(a), *shape)

        return cls(
            sessions=[str(s) for s in z["sessions"]],
            obs_track=z["obs_track"],
            obs_session=z["obs_session"],
            obs_scan=z["obs_scan"],
            obs_range=z["obs_range"],
            obs_xy=z["obs_xy"],
            obs_images=unpack(z["obs_images"]),
            track_session=z["track_session"],
            track_xy=z["track_xy"],
            track_count=z["track_count"],
            track_images=unpack(z["track_images"]),
            track_gt=z["track_gt"],
            source=str(z["source"]),
        )


@dataclass
class _ScanPoles:
    xy: npt.NDArray[np.float64]  # (P, 2) world axes
    range_m: npt.NDArray[np.float32]  # (P,)
    images: npt.NDArray[np.uint8]  # (P, rows, cols)


def observe_scan(
    points: npt.NDArray[np.float32],
    pose: npt.NDArray[np.float64],
    cfg: TrackingConfig,
    sensor: str | None = None,
) -> _ScanPoles:
    """Detect the poles of one scan and draw their Pole-Images with world bearings."""
    read_as = cfg.segmentation.sensor or sensor  # the config's, where it names one, over the data set's
    poles = [p for p in detect_poles(points, cfg.detection, sensor=read_as) if p.range_m <= cfg.max_range_m]
    rot = pose[:3, :3]
    drawn = points
    if cfg.segmented and poles:
        seg = load_segmenter(cfg.segmentation.model_path).segment(points, read_as)
        drawn = points[image_mask(seg.labels, cfg.foliage_in_image)]
    images = pole_images(drawn, poles, cfg.image, rotation=rot)  # bearings in the world frame
    xy = np.array([(rot @ np.array([p.x, p.y, p.z]) + pose[:3, 3])[:2] for p in poles]).reshape(-1, 2)
    return _ScanPoles(xy, np.array([p.range_m for p in poles], np.float32), images)


def _one_thread() -> None:
    # each worker segments on one thread: two workers of two threads each on two cores wait on each other
    import torch

    torch.set_num_threads(1)


def _observe_job(args: tuple[SessionData, list[int], TrackingConfig]) -> list[_ScanPoles]:
    session, scans, cfg = args
    return [observe_scan(session.scan(i).points, session.poses[i], cfg, session.sensor) for i in scans]


def collect(
    ds: Dataset,
    config: TrackingConfig | None = None,
    sessions: list[int] | None = None,
    every: int = 1,
    workers: int = 2,
    progress: Callable[[int, int], None] | None = None,
) -> Observations:
    """Track the poles of the chosen sessions (all by default) of a data set, every ``every``-th scan."""
    cfg = config or TrackingConfig()
    chosen = list(range(len(ds.sessions))) if sessions is None else sessions
    jobs = []
    for si in chosen:
        s = ds.sessions[si]
        idx = list(range(0, len(s), every))
        for k in range(0, len(idx), 16):
            jobs.append((si, idx[k : k + 16]))
    total = sum(len(j[1]) for j in jobs)
    per_scan: dict[tuple[int, int], _ScanPoles] = {}
    done = 0

    def record(job: tuple[int, list[int]], result: list[_ScanPoles]) -> None:
        nonlocal done
        for i, r in zip(job[1], result, strict=True):
            per_scan[(job[0], i)] = r
        done += len(job[1])
        if progress is not None:
            progress(done, total)

    if workers > 1:
        with ProcessPoolExecutor(workers, initializer=_one_thread) as pool:
            futures = [pool.submit(_observe_job, (ds.sessions[si], scans, cfg)) for si, scans in jobs]
            for job, fut in zip(jobs, futures, strict=True):
                record(job, fut.result())
    else:
        for si, scans in jobs:
            record((si, scans), _observe_job((ds.sessions[si], scans, cfg)))
    return _associate(ds, chosen, per_scan, cfg)


def continued(
    xy: npt.NDArray[np.float64], centres: npt.NDArray[np.float64], gate_m: float
) -> npt.NDArray[np.int64]:
    """Which track each detection continues: (N,) the index into ``centres`` (K, 2) of the track, -1 for
    none. One-to-one, within ``gate_m`` only (``assign_within``): as many detections continue tracks as
    can, and of those assignments the one of least total distance; a detection far from every track
    cannot pull a near one onto another track."""
    out = np.full(len(xy), -1, np.int64)
    if len(xy) == 0 or len(centres) == 0:
        return out
    dist = np.linalg.norm(xy[:, None] - centres[None], axis=2)
    rows, cols = assign_within(dist, dist < gate_m)
    out[rows] = cols
    return out


def _associate(
    ds: Dataset, chosen: list[int], per_scan: dict[tuple[int, int], _ScanPoles], cfg: TrackingConfig
) -> Observations:
    o_track: list[int] = []
    o_sess: list[int] = []
    o_scan: list[int] = []
    o_range: list[float] = []
    o_xy: list[npt.NDArray[np.float64]] = []
    o_img: list[npt.NDArray[np.uint8]] = []
    t_sess: list[int] = []
    t_sum: list[npt.NDArray[np.float64]] = []
    t_count: list[int] = []
    t_last: list[int] = []
    for out_si, si in enumerate(chosen):
        active: list[int] = []
        scans = sorted(i for s, i in per_scan if s == si)
        for step, i in enumerate(scans):
            r = per_scan[(si, i)]
            active = [t for t in active if step - t_last[t] <= cfg.max_gap_scans]
            assigned = np.full(len(r.xy), -1)
            if active and len(r.xy):
                centres = np.array([t_sum[t] / t_count[t] for t in active])
                of = continued(r.xy, centres, cfg.gate_m)
                assigned[of >= 0] = np.asarray(active)[of[of >= 0]]
            for k in range(len(r.xy)):
                t = int(assigned[k])
                if t < 0:
                    t = len(t_sess)
                    t_sess.append(out_si)
                    t_sum.append(np.zeros(2))
                    t_count.append(0)
                    t_last.append(step)
                    active.append(t)
                t_sum[t] = t_sum[t] + r.xy[k]
                t_count[t] += 1
                t_last[t] = step
                o_track.append(t)
                o_sess.append(out_si)
                o_scan.append(i)
                o_range.append(float(r.range_m[k]))
                o_xy.append(r.xy[k])
                o_img.append(r.images[k])
    rows_, cols_ = cfg.image.rows, cfg.image.cols
    images = np.array(o_img, np.uint8).reshape(-1, rows_, cols_)
    track = np.array(o_track, np.int64)
    n_t = len(t_sess)
    track_images = np.zeros((n_t, rows_, cols_), np.uint8)
    np.maximum.at(track_images, track, images)  # the pass image: every cell any observation saw
    track_xy = np.array(t_sum).reshape(-1, 2) / np.maximum(np.array(t_count), 1)[:, None]
    track_gt = np.full(n_t, -1, np.int64)
    for t in range(n_t):
        poles = ds.sessions[chosen[t_sess[t]]].poles
        if poles:
            gxy = np.array([[p.x, p.y] for p in poles])
            d = np.hypot(*(gxy - track_xy[t]).T)
            k = int(np.argmin(d))
            if d[k] < cfg.gt_match_m:
                track_gt[t] = poles[k].id
    return Observations(
        sessions=[ds.sessions[si].name for si in chosen],
        obs_track=track,
        obs_session=np.array(o_sess, np.int64),
        obs_scan=np.array(o_scan, np.int64),
        obs_range=np.array(o_range, np.float32),
        obs_xy=np.array(o_xy).reshape(-1, 2),
        obs_images=images,
        track_session=np.array(t_sess, np.int64),
        track_xy=track_xy,
        track_count=np.array(t_count, np.int64),
        track_images=track_images,
        track_gt=track_gt,
        source=str(ds.root),
    )


def track_gallery(
    obs: Observations, n_poles: int = 4, seed: int = 0
) -> list[tuple[str, list[tuple[str, npt.NDArray[np.uint8]]]]]:
    """For ``n_poles`` ground-truth poles seen in two sessions: one single-scan image and the pass image of
    each session (the rows of ``poleimage.descriptor.figures.draw_pole_images``)."""
    rng = np.random.default_rng(seed)
    by_pole: dict[int, dict[int, int]] = {}
    for t in range(obs.n_tracks):
        g, s = int(obs.track_gt[t]), int(obs.track_session[t])
        if g >= 0 and obs.track_count[t] >= 3:
            by_pole.setdefault(g, {}).setdefault(s, t)
    poles = [g for g, ss in by_pole.items() if len(ss) >= 2]
    rows = []
    for g in rng.permutation(poles)[:n_poles]:
        (s_a, t_a), (s_b, t_b) = sorted(by_pole[int(g)].items())[:2]
        panels = []
        for s, t in ((s_a, t_a), (s_b, t_b)):
            o = obs.by_track[t]
            k = int(o[np.argmin(np.abs(obs.obs_range[o] - 8.0))])
            name = obs.sessions[s]
            panels.append((f"{name}, one scan at {obs.obs_range[k]:.0f} m", obs.obs_images[k]))
            panels.append((f"{name}, pass ({obs.track_count[t]} scans)", obs.track_images[t]))
        rows.append((f"pole {int(g)}", panels))
    return rows
