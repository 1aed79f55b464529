"""Where a scan was taken and which known pole each of its detections is: the service's one policy, over
any map that answers ``PoleMap``'s three questions (the service's database, or arrays in memory).

With a pose prior, the detections are matched among the poles near it (``identify_with_prior``). Without
one, the constellation of the scan's poles is looked up in the whole mapped map (``identify_without_prior``);
where no place is unique, the robot is tracked from its last posed scans of the session (the motion between
the last two carried on), and its detections matched within ``TRACK_RADIUS_M`` of the prediction with two
poles or more; one pole fixes the pose only right after a posed scan whose motion is known, and where no
other map pole stands near it. Once a pose is found, every detection is matched again among all the poles
near it, candidates included. No pose rather than a wrong one: every step that cannot tell answers none.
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
    identify_with_prior,
    identify_without_prior,
    pose_from_xyyaw,
)

F64 = npt.NDArray[np.float64]
F32 = npt.NDArray[np.float32]
Row = TypeVar("Row", covariant=True)

TRACK_SCANS = 12  # a robot is tracked from its posed scans among its last few of the session
TRACK_RADIUS_M = 10.0  # how far from the predicted pose the robot may be
TRACK_YAW_DEG = 30.0
ONE_POLE_NEAR_M = 1.5  # one pole fixes a pose when the prediction puts it this near a map pole
ONE_POLE_ALONE_M = 4.0  # ... and no other map pole stands this near it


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


def predicted_pose(recent: Sequence[F64 | None]) -> tuple[F64, int, bool] | None:
    """Where the robot is now by its last scans of the session, newest first (their poses, None where a
    scan was not posed), moving on as it moved between the last two posed ones: (pose, scans since the last
    posed one, whether a motion was known); None without a posed scan among them."""
    posed = [(k, p) for k, p in enumerate(recent) if p is not None]
    if not posed:
        return None
    k_last, last = posed[0]
    steps = k_last + 1  # scans from the last posed one to this one
    if len(posed) < 2:
        return last, steps, False
    k_prev, prev = posed[1]
    per_step = (k_prev - k_last) or 1
    delta = np.linalg.inv(prev) @ last  # the motion over per_step scans, in the robot's frame
    yaw = math.atan2(delta[1, 0], delta[0, 0]) * steps / per_step
    move = delta[:2, 3] * steps / per_step
    step = pose_from_xyyaw(float(move[0]), float(move[1]), 0.0, yaw)
    out: F64 = last @ step
    return out, steps, True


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
    recent: Callable[[], Sequence[F64 | None]] | None = None,
    max_range_m: float = 25.0,
    config: MatchConfig | None = None,
) -> Localised[Row]:
    """Identify a scan's detections (sensor-frame ``xy`` (N, 2), ``z`` (N,), descriptors ``desc`` (N, D),
    detected out to ``max_range_m``) against ``pole_map``: with ``prior`` among the poles near it; without,
    by the whole map, else by ``recent`` (the robot's last ``TRACK_SCANS`` scan poses of the session,
    newest first, asked for only when needed)."""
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
        predicted = None if recent is None else predicted_pose(recent())
        if predicted is None:
            return _unposed(found, dim)
        guess, steps, moving = predicted
        local = pole_map.mapped_near((guess[0, 3], guess[1, 3]), reach + TRACK_RADIUS_M)
        found = identify_without_prior(
            xy,
            z,
            desc,
            local,
            cfg.model_copy(update={"min_inliers": 2}),
            around=(guess, TRACK_RADIUS_M, min(TRACK_YAW_DEG + 5.0 * (steps - 1), 60.0)),
        )
        if found.pose is None:
            one = one_pole_fix(xy, z, desc, local, guess, cfg) if steps == 1 and moving else None
            if one is None:
                return _unposed(found, dim)
            found = Identification(one.pose, "tracked", one.match, one.residual_m, one.inliers)
    # with the pose found, match again among everything near it (candidates included)
    pose = found.pose
    assert pose is not None
    poles, rows = pole_map.near((pose[0, 3], pose[1, 3]), reach)
    again = identify_with_prior(xy, z, desc, poles, pose, 0.2, 0.5, cfg)
    return Localised(
        Identification(again.pose, found.source, again.match, again.residual_m, again.inliers), rows, poles
    )
