"""Was a mapped pole really absent from a scan, or just not detected? The returns along the line of sight to
where it should stand tell: returns at its place (it is there: the detector missed it), in front of it
(something hides it: nothing can be said), or only behind it (the sensor saw through its place: it is gone).
Only the last counts toward proposing its removal.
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
) -> list[Sight]:
    """For each target (P, 3): a pole's base x, y, z in the sensor frame, metres, what the scan's returns
    (N, >=3, sensor frame) within ``half_width_m`` of the line of sight to it, ``heights_m`` above its base,
    say: returns within ``depth_m`` of its place -> "present"; else returns in front -> "occluded"; else
    returns behind -> "seen_through"; else "unknown" (nothing to see, e.g. open sky)."""
    tg = np.asarray(targets, dtype=np.float64).reshape(-1, 3)
    if len(tg) == 0:
        return []
    pts = np.asarray(points, dtype=np.float64)[:, :3]
    # one cut by height for all targets first: a scan holds 10^5 returns, a line of sight a few hundred
    band = (pts[:, 2] >= tg[:, 2].min() + heights_m[0]) & (pts[:, 2] <= tg[:, 2].max() + heights_m[1])
    pts = pts[band]
    rng = np.hypot(pts[:, 0], pts[:, 1])
    azi = np.arctan2(pts[:, 1], pts[:, 0])
    out: list[Sight] = []
    for tx, ty, tz in tg:
        rho = float(np.hypot(tx, ty))
        if rho < 1e-6:
            out.append("unknown")
            continue
        dphi = (azi - np.arctan2(ty, tx) + np.pi) % (2 * np.pi) - np.pi
        ahead = np.abs(dphi) < np.pi / 2
        near = ahead & (np.abs(rng * np.sin(dphi)) <= half_width_m)
        near &= (pts[:, 2] - tz >= heights_m[0]) & (pts[:, 2] - tz <= heights_m[1])
        r = rng[near] * np.cos(dphi[near])  # distance along the line of sight
        if int((np.abs(r - rho) <= depth_m).sum()) >= min_returns:
            out.append("present")
        elif int((r < rho - depth_m).sum()) >= min_returns:
            out.append("occluded")
        elif int((r > rho + depth_m).sum()) >= min_returns:
            out.append("seen_through")
        else:
            out.append("unknown")
    return out
