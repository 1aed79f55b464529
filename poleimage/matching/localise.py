"""Where a scan was taken and which known pole each of its detections is: the service's one policy, over
any map that answers ``PoleMap``'s three questions (the service's database, or arrays in memory).

With a pose prior, the detections are matched among the poles near it (``identify_with_prior``). Without
one, the constellation of the scan's poles is looked up in the whole mapped map (``identify_without_prior``);
where no place is unique, the robot is tracked from its last posed scans of the session (the motion between
the last two carried on for the time, or the frames, since: a scan that says neither is never tracked), and
its detections matched within a few metres of the prediction: two poles or more right after a posed scan,
three elsewhere, explaining a quarter of the detections (a pose from the whole map: a half); one pole fixes
the pose only right after a posed scan whose motion is known, where no other map pole stands near it and
it is a quarter of the detections or more.
Once a pose is found, every detection is matched again among all the poles near it, candidates included.
No pose rather than a wrong one: every step that cannot tell answers none.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar

import numpy as np
import numpy.typing as npt

from poleimage.matching.identify import (
    Identification,
    MapPoles,
    MatchConfig,
    PairIndex,
    hold_out,
    identify_with_prior,
    identify_without_prior,
    pose_from_xyyaw,
)

F64 = npt.NDArray[np.float64]
F32 = npt.NDArray[np.float32]
Row = TypeVar("Row", covariant=True)

TRACK_SCANS = 12  # a robot is tracked from its posed scans among its last few of the session
# how far from the predicted pose the robot may be. Right tracked poses lay within 1.04 m of the prediction
# in 99 % of the scans of a simulated city (seed 33), and a radius of 10 m let a street's next stretch match
# instead (poses 4-9 m off); 4 m was chosen on the city of seed 7, where a radius growing by a metre a step
# since the last posed scan identified fewer (README, "No pose rather than a wrong one")
TRACK_RADIUS_M = 4.0
# The robot may be further from the prediction than that: with no motion known (one posed scan before),
# or a motion carried on from two posed scans frames apart, through a turn. A place found within the radius
# must stand out among those this far away too. Without, an XT32's scan 4 m on from its last posed one
# (no motion known) matched its two poles to the pair one spacing behind, 3.4 m off; and an HDL-32E that
# turned a corner between its posed scans 7 frames apart was predicted 6 m and 13 degrees off and took the
# pair of streetlights behind, 7.2 m off (README, "Every common LiDAR")
TRACK_ALIASES_M = 8.0
# ... and only on the scan right after its last posed one, about one step on: nine frames after its one
# posed scan, a VLP-16 was 72 m on and took a look-alike place by its last pose (README, "Every common
# LiDAR")
UNKNOWN_MOTION_STEPS = 1.25
# Where the motion is carried on over 1 +- this of the span it was measured over, right after the last
# posed scan (the robot's last two posed scans and this one a step apart each, none unposed between), the
# prediction holds, and the places within the radius are all that compete (README, "Every common LiDAR")
STEADY_STEPS = 0.25
# A tracked pose must explain this share of the detections (a pose from the whole map: the config's
# min_explained, a half). Sparse sensors see many poles the map lacks and false ones (an OS1-64's scan
# right after a posed one explained 4 of its 13 detections, and was left unposed); the prediction has
# narrowed the place down already (README, "Every common LiDAR")
TRACK_EXPLAINED = 0.25
# ... and stand on three poles at least, unless the robot's scan right before this one was posed (two
# scans since then: a VLP-16 took a pair of poles for another pair, 2.5 m off)
TRACK_MIN_POLES = 3
TRACK_YAW_DEG = 30.0
TRACK_MAX_FRAMES = 12  # the most frames since the last posed scan that a robot is tracked over
TRACK_MAX_GAP_S = 3.0  # ... or seconds
TRACK_STEP_S = 0.5  # without a known motion, the yaw window widens by a step per this many seconds
ONE_POLE_NEAR_M = 1.5  # one pole fixes a pose when the prediction puts it this near a map pole
ONE_POLE_ALONE_M = 4.0  # ... and no other map pole stands this near it
ONE_POLE_STEPS = 1.25  # ... and it comes about one step after a posed scan, the robot's scan just before
# it (at an unposed one between, the robot may have turned: one pole cannot see its heading, and two scans
# of the town of seed 107 were posed 26 degrees off at a corner, README "Every common LiDAR")
# how far a pose found without a prior may be off (metres, degrees) when everything near it is matched again
FOUND_SIGMA = (0.2, 0.5)


class PoleMap(Protocol[Row]):
    """What localisation reads of a map. ``Row`` is the map's own record of a pole (the service's database
    row); ``near``'s rows come in the order of its arrays."""

    def near(self, centre: tuple[float, float], radius_m: float) -> tuple[MapPoles, Sequence[Row]]:
        """Every pole a detection may be within ``radius_m`` of ``centre``: mapped ones, candidates, and
        rejected ones (which keep taking their detections, so that they make no new candidate)."""
        ...

    def mapped(self) -> tuple[MapPoles, PairIndex]:
        """Every mapped pole and the index of their pairs (built once per map version by the caller)."""
        ...

    def mapped_near(self, centre: tuple[float, float], radius_m: float) -> MapPoles:
        """The mapped poles within ``radius_m`` of ``centre``."""
        ...


@dataclass(frozen=True)
class PosePrior:
    """A 4x4 pose and how far it may be off (1 sigma)."""

    matrix: F64
    sigma_xy_m: float
    sigma_yaw_deg: float


@dataclass(frozen=True)
class Localised(Generic[Row]):
    """The identification, and the poles its ``match`` indexes: their arrays and the map's rows for them."""

    identification: Identification
    rows: Sequence[Row]
    poles: MapPoles


@dataclass(frozen=True)
class Stamp:
    """When a scan was taken in its session, as the robot said it: its capture time (seconds on any one
    clock) and its frame number (every scan the sensor took counted, as a KITTI file is numbered); None
    where it did not say."""

    time_s: float | None = None
    frame: int | None = None


@dataclass(frozen=True)
class TrackPoint:
    """One of the robot's earlier scans of the session: its pose (None: not posed) and its stamp."""

    pose: F64 | None
    stamp: Stamp


@dataclass(frozen=True)
class Prediction:
    """Where the robot's earlier scans put it now: the pose, how many of the last motion's steps it was
    carried on (1.0: one scan after the last posed one, at the pace between the last two), whether a
    motion was known (two posed scans before this one), and whether the robot's scan just before this one
    is the posed one it starts from (not an unposed one, in which the robot may have turned)."""

    pose: F64
    steps: float
    moving: bool
    right_after: bool = True


def _on(clock: str, stamp: Stamp) -> float | None:
    if clock == "time":
        return stamp.time_s
    return None if stamp.frame is None else float(stamp.frame)


def predicted_pose(recent: Sequence[TrackPoint], now: Stamp) -> Prediction | None:
    """Where the robot is at ``now`` by its earlier scans of the session (any order): the last posed one
    before ``now`` moved on as the robot moved between it and the posed one before it, for the time since.
    The clock: capture times where this scan and earlier posed ones have them (a folder's start time given
    to all its scans says nothing), else frame numbers. None where it cannot say how far the robot went:
    no posed scan earlier on the clock ``now`` has, or the last one more than ``TRACK_MAX_GAP_S`` seconds
    or ``TRACK_MAX_FRAMES`` frames before (a scan that says neither is never tracked: a robot's scans 100
    frames apart, uploaded one after the other, were posed 58 m off when their order stood for their
    timing)."""
    posed = [p for p in recent if p.pose is not None]
    limits = {"time": (TRACK_MAX_GAP_S, TRACK_STEP_S), "frame": (float(TRACK_MAX_FRAMES), 1.0)}
    before: list[tuple[float, TrackPoint]] = []
    for clock in limits:
        at = _on(clock, now)
        if at is not None:
            before = sorted(
                ((at - t, p) for p in posed if (t := _on(clock, p.stamp)) is not None and t < at),
                key=lambda b: b[0],
            )
        if before:
            break
    else:
        return None
    limit, step = limits[clock]
    gap, last = before[0]
    assert last.pose is not None
    if gap > limit:
        return None
    assert at is not None
    since = [(at - t, p) for p in recent if (t := _on(clock, p.stamp)) is not None and t < at]
    right_after = min(since, key=lambda e: e[0])[1] is last
    older = [(g, p) for g, p in before[1:] if g > gap]
    if not older:
        # no motion known: the yaw window widens with the frames (or the half seconds) since
        return Prediction(last.pose, max(1.0, gap / step), False, right_after)
    g_prev, prev = older[0]
    assert prev.pose is not None
    steps = gap / (g_prev - gap)  # the motion prev -> last took (g_prev - gap); carry it on over gap
    if steps > TRACK_MAX_FRAMES:
        return None  # a motion over a short while carried on over a long one
    delta = np.linalg.inv(prev.pose) @ last.pose  # in the robot's frame
    yaw = math.atan2(delta[1, 0], delta[0, 0]) * steps
    move = delta[:2, 3] * steps
    out: F64 = last.pose @ pose_from_xyyaw(float(move[0]), float(move[1]), 0.0, yaw)
    return Prediction(out, steps, True, right_after)


def one_pole_fix(
    xy: F64, z: F64, desc: F32, local: MapPoles, guess: F64, config: MatchConfig
) -> Identification | None:
    """Right after a posed scan, with the robot's motion known, one detected pole may fix the pose: when
    the prediction puts it within ``ONE_POLE_NEAR_M`` of a map pole and no other map pole stands within
    ``ONE_POLE_ALONE_M`` of it (a looser rule matched the nearest mapped pole where the map is incomplete:
    precision 0.74)."""
    found = identify_with_prior(xy, z, desc, local, guess, 0.7, 2.0, config)
    if found.matched != 1 or len(local) == 0:
        return None
    i = int(np.flatnonzero(found.match >= 0)[0])
    w = xy[i] @ guess[:2, :2].T + guess[:2, 3]
    d = np.sort(np.linalg.norm(local.xy - w, axis=1))
    if d[0] > ONE_POLE_NEAR_M or (len(d) > 1 and d[1] < ONE_POLE_ALONE_M):
        return None
    return found


def _unposed(found: Identification, dim: int) -> Localised[Row]:
    return Localised(found, (), MapPoles.empty(dim))


def localise(
    xy: F64,
    z: F64,
    desc: F32,
    pole_map: PoleMap[Row],
    prior: PosePrior | None = None,
    recent: Callable[[], Sequence[TrackPoint]] | None = None,
    stamp: Stamp = Stamp(),
    max_range_m: float = 25.0,
    config: MatchConfig | None = None,
) -> Localised[Row]:
    """Identify a scan's detections (sensor-frame ``xy`` (N, 2), ``z`` (N,), descriptors ``desc`` (N, D),
    detected out to ``max_range_m``) against ``pole_map``: with ``prior`` among the poles near it; without,
    by the whole map, else by ``recent`` (the robot's last ``TRACK_SCANS`` scans of the session, asked
    for only when needed) and this scan's ``stamp``."""
    cfg = config or MatchConfig()
    dim = desc.shape[1] if desc.ndim == 2 else 0
    reach = max_range_m + cfg.max_gate_m
    if prior is not None:
        m = prior.matrix
        poles, rows = pole_map.near((m[0, 3], m[1, 3]), reach + 3.0 * prior.sigma_xy_m)
        ident = identify_with_prior(xy, z, desc, poles, m, prior.sigma_xy_m, prior.sigma_yaw_deg, cfg)
        return Localised(ident, rows, poles)
    mapped, pairs = pole_map.mapped()
    found = identify_without_prior(xy, z, desc, mapped, cfg, pairs)
    if found.pose is None:
        # no unique place in the whole map: where the robot's last scans of this session put it now
        predicted = None if recent is None else predicted_pose(recent(), stamp)
        if predicted is None:
            return _unposed(found, dim)
        guess, steps, moving = predicted.pose, predicted.steps, predicted.moving
        if not moving and not (predicted.right_after and steps <= UNKNOWN_MOTION_STEPS):
            return _unposed(found, dim)
        one_pole = moving and predicted.right_after and steps <= ONE_POLE_STEPS
        # a motion carried on over about as long as it was measured over predicts well; any other may be off
        steady = moving and predicted.right_after and abs(steps - 1.0) <= STEADY_STEPS
        aliases = TRACK_RADIUS_M if steady else TRACK_ALIASES_M
        local = pole_map.mapped_near((guess[0, 3], guess[1, 3]), reach + aliases)
        found = identify_without_prior(
            xy,
            z,
            desc,
            local,
            cfg.model_copy(
                update={
                    "min_inliers": 2 if predicted.right_after else TRACK_MIN_POLES,
                    "min_explained": min(cfg.min_explained, TRACK_EXPLAINED),
                }
            ),
            around=(guess, TRACK_RADIUS_M, min(TRACK_YAW_DEG + 5.0 * (steps - 1), 60.0)),
            aliases_m=aliases,
        )
        if found.pose is None:
            # one pole only where it is a quarter of the detections or more, as a tracked pose explains (an
            # XT32 turning a corner, its prediction 10 degrees or more off, matched one of nine, 1.4 m off)
            few = len(xy) * TRACK_EXPLAINED <= 1.0
            one = one_pole_fix(xy, z, desc, local, guess, cfg) if one_pole and few else None
            if one is None:
                return _unposed(found, dim)
            found = Identification(one.pose, "tracked", one.match, one.residual_m, one.inliers)
    # with the pose found, match again among everything near it (candidates included)
    pose = found.pose
    assert pose is not None
    poles, rows = pole_map.near((pose[0, 3], pose[1, 3]), reach)
    sure = FOUND_SIGMA
    again = hold_out(identify_with_prior(xy, z, desc, poles, pose, *sure, cfg), xy, z, poles, *sure, cfg)
    return Localised(
        Identification(again.pose, found.source, again.match, again.residual_m, again.inliers, found.margin),
        rows,
        poles,
    )
