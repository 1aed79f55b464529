"""A pole's lean, read from the returns on its shaft: the signal of a pole tilted (a car's knock, frost
heave), which the evidence around a pole leaves out with the pole's own returns.

The shaft is fitted as a line x(z), y(z) by least squares over the returns near the detected axis from
``z_from_m`` to ``z_to_m`` above the base, the search widening with height so that a leaning shaft stays
inside it; returns more than ``trim_m`` off the first fit (a sign's plate, a bracket) are dropped and the
line fitted again. A pass's lean is the median of its scans' leans; a change is the angle between the
pass's and the reference's.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field

from poleimage.errors import PoleImageError

F64 = npt.NDArray[np.float64]
Lean = tuple[float, float]  # a shaft's direction as (dx/dz, dy/dz)


class LeanConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    z_from_m: float = Field(0.5, ge=0.0, description="the shaft is read from this height above its base")
    z_to_m: float = Field(3.5, gt=0.0, description="... up to this height")
    margin_m: float = Field(0.1, ge=0.0, description="returns this far beyond the shaft's radius count")
    widen: float = Field(0.2, ge=0.0, description="and the search widens by this per metre of height")
    trim_m: float = Field(0.08, gt=0.0, description="returns this far off the first fit are dropped")
    min_returns: int = Field(15, ge=3, description="fewer returns on the shaft: no lean")
    min_span_m: float = Field(1.5, gt=0.0, description="a shaft seen over less height: no lean")

    def reach_m(self, radius_m: float, z_m: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """How far from the detected axis a return at height ``z_m`` may lie on the shaft."""
        out: npt.NDArray[np.float64] = radius_m + self.margin_m + self.widen * np.maximum(z_m, 0.0)
        return out


def shaft_lean(rel: npt.ArrayLike, radius_m: float, config: LeanConfig | None = None) -> Lean | None:
    """The lean (dx/dz, dy/dz) of a pole's shaft from returns ``rel`` (N, 3) relative to its base (the
    detected axis at the ground), or None where too little of the shaft was seen."""
    cfg = config or LeanConfig()
    p = np.asarray(rel, np.float64).reshape(-1, 3)
    z = p[:, 2]
    reach = cfg.reach_m(radius_m, z)
    band = np.flatnonzero((z >= cfg.z_from_m) & (z <= cfg.z_to_m))
    p, reach = p[band], reach[band]
    on = p[:, 0] ** 2 + p[:, 1] ** 2 <= reach**2
    shaft = p[on]
    slope = np.zeros(2)
    for _ in range(2):
        if len(shaft) < cfg.min_returns or float(np.ptp(shaft[:, 2])) < cfg.min_span_m:
            return None
        # least squares of x and y on z, in closed form
        zc = shaft[:, 2] - shaft[:, 2].mean()
        xy = shaft[:, :2] - shaft[:, :2].mean(axis=0)
        slope = zc @ xy / (zc @ zc)
        off = np.hypot(*(xy - np.outer(zc, slope)).T)
        # the surface of a round shaft lies a radius off its axis: trim around the median residual
        keep = off <= np.median(off) + cfg.trim_m
        if keep.all():
            break
        shaft = shaft[keep]
    return float(slope[0]), float(slope[1])


def rotate_lean(lean: Lean, rotation: npt.ArrayLike) -> Lean:
    """A lean in another frame: ``rotation`` (3, 3) takes this frame's vectors to the other's (a pose's
    rotation: sensor to world)."""
    d = np.asarray(rotation, np.float64).reshape(3, 3) @ np.array([lean[0], lean[1], 1.0])
    if d[2] <= 0.0:
        raise PoleImageError("a lean rotated past the horizontal is no shaft's")
    return float(d[0] / d[2]), float(d[1] / d[2])


def lean_deg(lean: Lean) -> float:
    """The angle from the vertical of a lean (dx/dz, dy/dz), degrees."""
    return math.degrees(math.atan(math.hypot(*lean)))


def pass_lean(leans: Sequence[Lean | None]) -> Lean | None:
    """The median lean of a pass's scans (rotated into one frame by the caller); None without any."""
    got = np.array([v for v in leans if v is not None], np.float64).reshape(-1, 2)
    if not len(got):
        return None
    m = np.median(got, axis=0)
    return float(m[0]), float(m[1])


def lean_spread_deg(leans: Sequence[Lean | None]) -> float | None:
    """How far a set of leans scatters: the median angle of each from their median, degrees (None
    without any). A straight shaft read from a few scans scatters by under a degree, a tree's trunk more."""
    got = [v for v in leans if v is not None]
    centre = pass_lean(got)
    if centre is None:
        return None
    return float(np.median([lean_change_deg(centre, v) for v in got]))


def lean_change_deg(reference: Lean, current: Lean) -> float:
    """The angle between two shaft directions given as leans, degrees."""
    a = np.array([reference[0], reference[1], 1.0])
    b = np.array([current[0], current[1], 1.0])
    return math.degrees(math.atan2(float(np.linalg.norm(np.cross(a, b))), float(a @ b)))
