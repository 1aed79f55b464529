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

Sight = Literal["present", "occluded", "seen_through", "unknown"]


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
    in front -> "occluded"; else "unknown" (nothing to see, e.g. open sky). ``tops_m`` (P,): how high above
    its base each pole is known to reach (the highest seen of it): rays that crossed its place above that
    passed over it, had it stood (a bollard), and count for nothing."""
    tg = np.asarray(targets, dtype=np.float64).reshape(-1, 3)
    if len(tg) == 0:
        return []
    tops = np.full(len(tg), np.inf) if tops_m is None else np.asarray(tops_m, np.float64).reshape(-1)
    if tops.shape != (len(tg),):
        raise ValueError(f"{len(tg)} targets but {tops.size} tops")
    pts = np.asarray(points, dtype=np.float64)[:, :3]
    rng = np.hypot(pts[:, 0], pts[:, 1])
    azi = np.arctan2(pts[:, 1], pts[:, 0])
    out: list[Sight] = []
    for (tx, ty, tz), top in zip(tg, tops, strict=True):
        rho = float(np.hypot(tx, ty))
        if rho < 1e-6:
            out.append("unknown")
            continue
        dphi = (azi - np.arctan2(ty, tx) + np.pi) % (2 * np.pi) - np.pi
        near = (np.abs(dphi) < np.pi / 2) & (np.abs(rng * np.sin(dphi)) <= half_width_m)
        r = rng[near] * np.cos(dphi[near])  # distance along the line of sight
        z = pts[near, 2] - tz  # height above the target's base
        band = (z >= heights_m[0]) & (z <= heights_m[1])
        behind = r > rho + depth_m
        # the height above the base at which each ray behind crossed the target's distance
        crossed = np.where(behind, pts[near, 2] * rho / np.maximum(rng[near], 1e-6) - tz, np.nan)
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
