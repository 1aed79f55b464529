"""Change detection from descriptor drift: the distance between an observation's descriptor and its pole's
accepted reference, judged against thresholds calibrated on poles known to be unchanged, for a target false
alarm rate. One observation beyond the threshold is noise (a parked car, a pedestrian); a change is proposed
only when drift persists over several observations.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy.stats import norm

from poleimage.errors import PoleImageError

logger = logging.getLogger(__name__)
F64 = npt.NDArray[np.float64]


class CalibrationError(PoleImageError):
    """Too few observations, or inconsistent inputs, to calibrate thresholds."""


class CalibrationConfig(BaseModel):
    """How thresholds are set and how long drift must persist."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    false_alarm_rate: float = Field(
        0.01, gt=0.0, lt=0.5, description="share of unchanged observations flagged"
    )
    range_edges_m: tuple[float, ...] = Field(
        (0.0, 5.0, 10.0, 20.0), description="thresholds per range band (drift grows with range)"
    )
    min_per_band: int = Field(50, ge=5, description="observations a band needs for a threshold of its own")
    min_observations: int = Field(50, ge=5, description="observations a calibration needs at all")
    per_pole_min: int = Field(20, ge=5, description="observations a pole needs for a threshold of its own")
    persist_k: int = Field(3, ge=1, description="a change needs k exceeding observations ...")
    persist_n: int = Field(4, ge=1, description="... among the pole's last n observations")

    @model_validator(mode="after")
    def _check(self) -> CalibrationConfig:
        if self.persist_k > self.persist_n:
            raise ValueError("persist_k must be <= persist_n")
        if list(self.range_edges_m) != sorted(self.range_edges_m) or len(self.range_edges_m) < 2:
            raise ValueError("range_edges_m must be increasing, at least two edges")
        return self


@dataclass(frozen=True)
class Thresholds:
    """Calibrated drift thresholds: one overall, one per range band where it had enough observations, one per
    pole where that pole had enough; ``threshold`` combines them."""

    overall: float
    false_alarm_rate: float
    observations: int
    range_edges_m: tuple[float, ...]
    by_range: tuple[float | None, ...]
    per_pole: dict[int, float] = field(default_factory=dict)

    def threshold(self, pole_id: int | None, range_m: float) -> float:
        """The band's threshold (the overall one where the band had too few observations), raised to the
        pole's own where that is higher: a pole whose drift runs high (a parking spot beside it) gets more
        room, but a few dozen observations never vouch for less than the band's (measured: the per-pole
        thresholds alone let 3.9 % of the next session's unchanged observations through, the bands 2.3 %)."""
        band = int(np.searchsorted(self.range_edges_m, range_m, side="right")) - 1
        value = self.overall
        if 0 <= band < len(self.by_range) and self.by_range[band] is not None:
            value = float(self.by_range[band])  # type: ignore[arg-type]
        if pole_id is not None and pole_id in self.per_pole:
            value = max(value, self.per_pole[pole_id])
        return value

    def to_json(self) -> dict[str, Any]:
        return {
            "overall": self.overall,
            "false_alarm_rate": self.false_alarm_rate,
            "observations": self.observations,
            "range_edges_m": list(self.range_edges_m),
            "by_range": list(self.by_range),
            "per_pole": {str(k): v for k, v in self.per_pole.items()},
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Thresholds:
        return cls(
            overall=float(d["overall"]),
            false_alarm_rate=float(d["false_alarm_rate"]),
            observations=int(d["observations"]),
            range_edges_m=tuple(float(v) for v in d["range_edges_m"]),
            by_range=tuple(None if v is None else float(v) for v in d["by_range"]),
            per_pole={int(k): float(v) for k, v in d.get("per_pole", {}).items()},
        )


def drift(descriptors: npt.ArrayLike, reference: npt.ArrayLike) -> F64:
    """L2 distance of each descriptor (M, D) from its reference ((M, D), or (D,) for all): (M,) float64."""
    a = np.asarray(descriptors, dtype=np.float64)
    b = np.asarray(reference, dtype=np.float64)
    out: F64 = np.linalg.norm(a - b, axis=-1)
    return out


def calibrate(
    drifts: npt.ArrayLike,
    ranges_m: npt.ArrayLike,
    pole_ids: npt.ArrayLike | None = None,
    config: CalibrationConfig | None = None,
) -> Thresholds:
    """Thresholds from the drift of observations of unchanged poles.

    drifts, ranges_m, pole_ids: (M,) each. Overall and per band: the (1 - rate) quantile. Per pole (with at
    least ``per_pole_min`` observations): its mean plus z * its standard deviation, z the normal quantile of
    (1 - rate), since a few dozen observations cannot give a 1 % quantile of their own.
    """
    cfg = config or CalibrationConfig()
    d = np.asarray(drifts, dtype=np.float64)
    r = np.asarray(ranges_m, dtype=np.float64)
    if d.shape != r.shape or d.ndim != 1:
        raise CalibrationError(f"drifts {d.shape} and ranges {r.shape} must be (M,) each")
    if not (np.isfinite(d).all() and np.isfinite(r).all()):
        raise CalibrationError("drifts and ranges must be finite")
    if len(d) < cfg.min_observations:
        raise CalibrationError(
            f"{len(d)} observations of unchanged poles; calibration needs at least {cfg.min_observations}"
        )
    q = 1.0 - cfg.false_alarm_rate
    edges = np.asarray(cfg.range_edges_m)
    band = np.searchsorted(edges, r, side="right") - 1
    by_range: list[float | None] = []
    for b in range(len(edges) - 1):
        sel = d[band == b]
        by_range.append(float(np.quantile(sel, q)) if len(sel) >= cfg.min_per_band else None)
    per_pole: dict[int, float] = {}
    if pole_ids is not None:
        ids = np.asarray(pole_ids, dtype=np.int64)
        if ids.shape != d.shape:
            raise CalibrationError(f"pole ids {ids.shape} must match drifts {d.shape}")
        z = float(norm.ppf(q))
        for pid in np.unique(ids):
            sel = d[ids == pid]
            if len(sel) >= cfg.per_pole_min:
                per_pole[int(pid)] = float(sel.mean() + z * sel.std(ddof=1))
    return Thresholds(
        float(np.quantile(d, q)), cfg.false_alarm_rate, len(d), cfg.range_edges_m, tuple(by_range), per_pole
    )


def persists(exceeds: Sequence[bool], k: int, n: int) -> bool:
    """True when at least k of the last n observations (oldest first) exceed their threshold."""
    if k < 1 or n < k:
        raise CalibrationError("persistence needs 1 <= k <= n")
    return sum(bool(e) for e in list(exceeds)[-n:]) >= k
