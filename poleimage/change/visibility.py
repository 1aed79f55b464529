"""Was a mapped pole really absent from a scan, or just not detected? The returns along the line of sight to
where it should stand tell: returns at its place (it is there: the detector missed it), returns behind it
whose rays crossed its place at a pole's heights (the sensor saw through its place: it is gone), or only
returns in front of it (something hides it: nothing can be said). Only seeing through counts toward proposing
its removal.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import numpy.typing as npt

from poleimage.errors import PoleImageError

Sight = Literal["present", "occluded", "seen_through", "unknown"]
MIN_RANGE_M = 2.0  # returns nearer the sensor than this are the robot's own or too near to tell by
_SECTORS = 2048  # bearing sectors of the scan


def line_of_sight(
    points: npt.NDArray[np.floating],
    targets: npt.NDArray[np.floating],
    half_width_m: float = 0.3,
    depth_m: float = 0.4,
    heights_m: tuple[float, float] = (0.5, 2.5),
    min_returns: int = 3,
    tops_m: npt.ArrayLike | None = None,
) -> list[Sight]:
    """For each target (P, 3): a pole's base x, y, z in the sensor frame (the sensor at the origin), metres,
    what the scan's returns (N, >=3, sensor frame) within ``half_width_m`` of the line of sight to it say,
    in ``heights_m`` above its base: returns within ``depth_m`` of its place -> "present"; else returns
    behind it whose rays crossed its place at those heights -> "seen_through" (a ray over a parked car
    that lands on the wall behind saw the place empty, though the car's roof lies in front); else returns
    in front -> "occluded"; else "unknown" (nothing to see, e.g. open sky; or the target within
    ``MIN_RANGE_M``, whose returns are not read). ``tops_m`` (P,): how high above
    its base each pole is known to reach (the highest seen of it): rays that crossed its place above that
    passed over it, had it stood (a bollard), and count for nothing."""
    tg = np.asarray(targets, dtype=np.float64).reshape(-1, 3)
    if len(tg) == 0:
        return []
    tops = np.full(len(tg), np.inf) if tops_m is None else np.asarray(tops_m, np.float64).reshape(-1)
    if tops.shape != (len(tg),):
        raise PoleImageError(f"{len(tg)} targets but {tops.size} tops")
    pts = np.asarray(points)
    # the returns by bearing sector, so that each line of sight reads the few sectors about it: a scan holds
    # 10^5 returns, a line of sight a few thousand
    azi = np.arctan2(pts[:, 1], pts[:, 0])
    sector = ((azi + np.pi) * (_SECTORS / (2 * np.pi))).astype(np.int16) % _SECTORS
    order = np.argsort(sector, kind="stable")
    starts = np.searchsorted(sector[order], np.arange(_SECTORS + 1))
    # the strip's half-width seen from the nearest returns that count
    reach = int(np.ceil(np.arcsin(min(1.0, half_width_m / MIN_RANGE_M)) * _SECTORS / (2 * np.pi))) + 1
    out: list[Sight] = []
    for (tx, ty, tz), top in zip(tg, tops, strict=True):
        rho = float(np.hypot(tx, ty))
        if rho < MIN_RANGE_M:
            out.append("unknown")
            continue
        phi = float(np.arctan2(ty, tx))
        mid = int((phi + np.pi) * (_SECTORS / (2 * np.pi))) % _SECTORS
        rows = np.concatenate(
            [
                order[starts[k % _SECTORS] : starts[k % _SECTORS + 1]]
                for k in range(mid - reach, mid + reach + 1)
            ]
        )
        sub = np.asarray(pts[rows, :3], np.float64)
        rng = np.hypot(sub[:, 0], sub[:, 1])
        dphi = (azi[rows] - phi + np.pi) % (2 * np.pi) - np.pi
        near = (rng >= MIN_RANGE_M) & (np.abs(rng * np.sin(dphi)) <= half_width_m)
        sub, rng, dphi = sub[near], rng[near], dphi[near]
        r = rng * np.cos(dphi)  # distance along the line of sight
        z = sub[:, 2] - tz  # height above the target's base
        band = (z >= heights_m[0]) & (z <= heights_m[1])
        behind = r > rho + depth_m
        # the height above the base at which each ray behind crossed the target's distance
        crossed = np.where(behind, sub[:, 2] * rho / rng - tz, np.nan)
        through = behind & (crossed >= heights_m[0]) & (crossed <= min(heights_m[1], top))
        if int((band & (np.abs(r - rho) <= depth_m)).sum()) >= min_returns:
            out.append("present")
        elif int(through.sum()) >= min_returns:
            out.append("seen_through")
        elif int((band & (r < rho - depth_m)).sum()) >= min_returns:
            out.append("occluded")
        else:
            out.append("unknown")
    return out
